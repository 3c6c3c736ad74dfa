"""One stream's pipeline without I/O: what it runs with (settings.py)."""
