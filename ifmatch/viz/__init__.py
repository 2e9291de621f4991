"""Figures (matplotlib) and off-screen renders (pyvista)."""
