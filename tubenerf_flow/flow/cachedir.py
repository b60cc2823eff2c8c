"""Where this user's caches live: ``$TUBENERF_CACHE_DIR``, else ``$XDG_CACHE_HOME/tubenerf-flow``, else
``~/.cache/tubenerf-flow``. A cache only saves time: what is in it can be worked out again, so it may be
deleted at any moment. Imports nothing but the standard library: every layer may import it (README
"Imports go one way")."""

from __future__ import annotations

import os
from pathlib import Path


def user_cache_dir() -> Path:
    """The folder of this user's caches (it need not exist yet)."""
    base = os.environ.get("TUBENERF_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "tubenerf-flow")
    return Path(base)
