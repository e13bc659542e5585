"""Test-session settings.

The library chooses no matplotlib backend (a notebook keeps its own); the tests draw
off-screen unless the caller chose a backend (CI sets MPLBACKEND=Agg as well)."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
