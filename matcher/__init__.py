"""DeepMatcher: a detector-free transformer matcher (Xie et al.), network, inference API and checkpoints.

    from matcher import load_model
    model = load_model("deepmatcher-cpu", weights="default", device="cpu")
    out = model.match(image0, image1)   # kpts0 [K,2], kpts1 [K,2] (original pixels), confidence [K]

This package knows nothing of dm_vo.
"""

from matcher.errors import MatcherError

__all__ = ["load_model", "load_preset", "MatcherConfig", "MatcherError", "DeepMatcher"]


def __getattr__(name: str):
    # Lazy so `import matcher` (e.g. for MatcherError in the CLI) does not import torch.
    if name == "load_model":
        from matcher.api import load_model

        return load_model
    if name in ("load_preset", "MatcherConfig"):
        from matcher import config

        return getattr(config, name)
    if name == "DeepMatcher":
        from matcher.model import DeepMatcher

        return DeepMatcher
    raise AttributeError(f"module 'matcher' has no attribute {name!r}")
