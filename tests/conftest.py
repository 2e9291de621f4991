"""Test-wide settings: quick mode, project-local caches, headless rendering, one torch thread per worker."""

import os

os.environ.setdefault("IFMATCH_MODE", "quick")
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

from ifmatch.paths import setup_anny_cache  # noqa: E402

setup_anny_cache()
