"""``--matcher auto``: DeepMatcher where it is fast and validated for VO, SIFT elsewhere.

DeepMatcher is chosen only when both hold:
- the hardware runs it fast: a CUDA GPU, or a CPU with bf16 matrix units (AMX or AVX512-BF16, as torch reports
  them) on which a bf16 matmul is also *measured* faster than fp32 (``matcher.api.bf16_faster_on_cpu``; without
  them it costs ~15 s per 640x480 pair in fp32);
- the shipped weights are listed in ``VO_VALIDATED_WEIGHTS``: docs/vo.md ("Automatic matcher choice") shows them
  at least as accurate as SIFT in VO on the shared sequences (bundled sample, TUM fr2 desk, synthetic 640x480).

Everything else gets SIFT. The validation check comes first and reads only the weights manifest, so ``auto``
costs no torch import where it keeps SIFT for that reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dm_vo.errors import DmVoError

AUTO = "auto"

# sha256 of shipped DeepMatcher weights that docs/vo.md shows at least as accurate as SIFT in VO. Add a file's
# hash here only with those measurements in the docs. deepmatcher-cpu-v4 (1a808356...) is not: it is ahead on the
# bundled sample but behind SIFT on TUM fr2 desk, and the synthetic 640x480 sequence is not re-measured (docs/vo.md).
VO_VALIDATED_WEIGHTS: frozenset[str] = frozenset()


@dataclass(frozen=True)
class MatcherChoice:
    """The matcher a run uses, why, and the options the choice implies (e.g. ``device: cuda``)."""

    name: str
    reason: str
    requested: str
    options: dict = field(default_factory=dict)

    def line(self) -> str:
        """One line for the user: what was chosen and why."""
        how = "auto: " if self.requested == AUTO else ""
        return f"matcher: {self.name} ({how}{self.reason})"

    def to_json(self) -> dict:
        return {"requested": self.requested, "matcher": self.name, "reason": self.reason, "options": dict(self.options)}


def cpu_bf16_units() -> list[str]:
    """The bf16 matrix units torch detects on this CPU: "AMX", "AVX512-BF16" (empty when none)."""
    import torch

    units = []
    for name, probe in (("AMX", "_is_amx_tile_supported"), ("AVX512-BF16", "_is_avx512_bf16_supported")):
        fn = getattr(torch.cpu, probe, None)
        try:
            if fn is not None and fn():
                units.append(name)
        except RuntimeError:
            pass
    return units


def deepmatcher_hardware() -> tuple[bool, str, dict]:
    """(fast enough, why, adapter options): a CUDA GPU, or a CPU with bf16 units measured faster than fp32."""
    import torch

    if torch.cuda.is_available():
        return True, f"CUDA GPU {torch.cuda.get_device_name(0)}", {"device": "cuda"}
    units = cpu_bf16_units()
    if not units:
        return False, "this CPU has no bf16 matrix units (AMX / AVX512-BF16) and no GPU", {}
    from matcher.api import bf16_faster_on_cpu

    if not bf16_faster_on_cpu():
        return False, f"this CPU reports {'/'.join(units)} but bf16 matmul was not measured faster than fp32", {}
    return True, f"CPU with {'/'.join(units)} (bf16 matmul measured faster than fp32)", {}


def deepmatcher_validated() -> tuple[bool, str]:
    """(validated, why): whether the shipped default weights are in ``VO_VALIDATED_WEIGHTS``."""
    from matcher.errors import MatcherError
    from matcher.weights import default_preset, read_manifest

    try:
        preset = default_preset()
        entry = read_manifest().get(preset)
    except MatcherError as e:
        return False, str(e)
    if not isinstance(entry, dict) or "sha256" not in entry:
        return False, f"no DeepMatcher weights are shipped for '{preset}'"
    name = entry.get("file", preset)
    if entry["sha256"] in VO_VALIDATED_WEIGHTS:
        return True, f"weights {name} validated for VO (docs/vo.md)"
    return False, (f"DeepMatcher weights {name} are not yet as accurate as SIFT in VO (docs/vo.md, 'Automatic "
                   "matcher choice'); --matcher deepmatcher uses them anyway")


def choose_matcher(requested: str | None) -> MatcherChoice:
    """Resolve ``requested`` (None or "auto": the automatic choice; any other name is kept as asked)."""
    requested = requested or AUTO
    if requested != AUTO:
        from dm_vo.matchers.registry import REGISTRY, available_matchers

        if requested not in REGISTRY:
            raise DmVoError(f"unknown matcher '{requested}'; choose one of {', '.join(available_matchers())}")
        return MatcherChoice(requested, "asked for", requested)
    ok, why = deepmatcher_validated()
    if not ok:
        return MatcherChoice("sift", why, AUTO)
    fast, hw, options = deepmatcher_hardware()
    if not fast:
        return MatcherChoice("sift", f"{hw}; DeepMatcher would be slow", AUTO)
    return MatcherChoice("deepmatcher", f"{hw}; {why}", AUTO, options)
