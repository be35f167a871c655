"""Errors of the matcher package (it knows nothing of dm-vo; the CLI prints these as one line)."""


class MatcherError(Exception):
    """Bad input to the matcher: a wrong checkpoint, an unknown preset, an unusable image."""
