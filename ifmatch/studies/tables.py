"""The tables every study writes: one ``.csv`` (the numbers) and one ``.md`` (title, table, notes) per table."""

from __future__ import annotations

import csv
import io as _io
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..data.io import atomic_write_bytes

__all__ = ["format_cell", "write_table"]


def format_cell(x: Any, digits: int = 2) -> str:
    """A table cell: ``""`` for None, floats with ``digits`` decimals (``nan`` when not finite), else ``str``."""
    if x is None:
        return ""
    if isinstance(x, float):
        return "nan" if not np.isfinite(x) else f"{x:.{digits}f}"
    return str(x)


def write_table(out_dir: Path, stem: str, header: list[str], rows: list[list[Any]], title: str,
                notes: Sequence[str]) -> dict[str, Path]:
    """Write ``out_dir/<stem>.csv`` and ``out_dir/<stem>.md`` (atomically); returns their paths."""
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    csv_path = atomic_write_bytes(out_dir / f"{stem}.csv", buf.getvalue().encode())
    md = [f"# {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    md += ["| " + " | ".join(format_cell(c) for c in r) + " |" for r in rows]
    md += ["", "Notes:", ""] + [f"- {n}" for n in notes]
    md_path = atomic_write_bytes(out_dir / f"{stem}.md", ("\n".join(md) + "\n").encode())
    return {"csv": Path(csv_path), "md": Path(md_path)}
