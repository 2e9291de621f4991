"""Where caches and shipped assets live.

The project keeps its caches in a project folder (``<repo>/.cache``) when run from a checkout, so tests and
CI never write into the home folder; ``IFMATCH_CACHE_DIR`` overrides it. anny's and warp's caches are put
under it too (``ANNY_CACHE_DIR``, ``WARP_CACHE_PATH``) unless the user set them.
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
ASSETS_DIR = PACKAGE_DIR / "assets"


def project_root() -> Path | None:
    """The checkout this package runs from, or None when installed elsewhere."""
    root = PACKAGE_DIR.parent
    return root if (root / "pyproject.toml").exists() else None


def cache_dir() -> Path:
    """The project's cache folder (created on demand)."""
    env = os.environ.get("IFMATCH_CACHE_DIR")
    if env:
        p = Path(env)
    elif project_root() is not None:
        p = project_root() / ".cache"
    else:
        p = Path.home() / ".cache" / "ifmatch"
    p.mkdir(parents=True, exist_ok=True)
    return p


def setup_anny_cache() -> Path:
    """Point anny and warp at the project cache unless the user chose otherwise; returns anny's folder."""
    anny_dir = Path(os.environ.setdefault("ANNY_CACHE_DIR", str(cache_dir() / "anny")))
    os.environ.setdefault("WARP_CACHE_PATH", str(cache_dir() / "warp"))
    anny_dir.mkdir(parents=True, exist_ok=True)
    return anny_dir
