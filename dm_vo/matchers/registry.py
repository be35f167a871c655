"""The matcher names ``create_matcher`` and ``choose_matcher`` accept, and where each implementation lives."""

from __future__ import annotations

# name -> "module:class" (imported only when built, so optional dependencies are needed only when asked for)
REGISTRY: dict[str, str] = {
    "deepmatcher": "dm_vo.matchers.deepmatcher:DeepMatcherMatcher",
    "sift": "dm_vo.matchers.sift:SiftMatcher",
    "orb": "dm_vo.matchers.orb:OrbMatcher",
    "xfeat": "dm_vo.matchers.xfeat:XFeatMatcher",
}


def available_matchers() -> list[str]:
    """Every name a matcher can be asked for by: the registry's and "auto" (``dm_vo.matchers.auto``)."""
    return sorted([*REGISTRY, "auto"])
