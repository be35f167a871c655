"""Command-line applications and scripts of dm-vo (the ``dm-vo`` entry point is ``apps.cli:main``)."""
