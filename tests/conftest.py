"""Test-wide settings: quick mode, project-local caches, headless rendering, one torch thread per worker."""

import os

os.environ.setdefault("IFMATCH_MODE", "quick")
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

from ifmatch.paths import setup_anny_cache  # noqa: E402
from ifmatch.threads import configure_threads  # noqa: E402

setup_anny_cache()
configure_threads()  # the package's policy (one torch thread unless IFMATCH_THREADS says otherwise)
