"""The notes the code, the notebooks and the README cite are in the repository (``docs/``), cited by path."""

import json
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEXT = (".py", ".md", ".sh", ".toml", ".txt", ".yml", ".cfg", "Makefile", ".ipynb")
# the lead's background notes lived outside the repository; their content is in docs/ now
FORBIDDEN = ("/work/", "shared/notes", "shared/paper", ".tex`", ".tex)", "ifmatch_eccv2022")
REF = re.compile(r"(?<![\w./-])((?:[\w-]+/)*[\w-]+\.md)\b")


def _tracked_text_files():
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    files = [ROOT / f for f in out.splitlines() if f.endswith(TEXT) and not f.startswith("docs/results/")]
    return [f for f in files if f.is_file() and f.name != Path(__file__).name]


FILES = _tracked_text_files()


def test_the_cited_notes_exist():
    for name in ("method_notes.md", "calibration.md", "toolchain.md", "threads.md"):
        assert (ROOT / "docs" / name).is_file(), name


def _text(path: Path) -> str:
    """What a reader reads: a notebook's cell sources (outputs of an executed copy may print machine paths)."""
    if path.suffix == ".ipynb":
        return "\n".join("".join(c["source"]) for c in json.loads(path.read_text())["cells"])
    return path.read_text(errors="replace")


@pytest.mark.parametrize("path", FILES, ids=[str(p.relative_to(ROOT)) for p in FILES])
def test_citations_point_into_the_repository(path):
    text = _text(path)
    for bad in FORBIDDEN:
        assert bad not in text, f"{path.relative_to(ROOT)} cites something outside the repository: {bad!r}"
    for ref in REF.findall(text):
        if ref.startswith("docs/"):
            assert (ROOT / ref).is_file(), f"{path.relative_to(ROOT)} cites {ref}, which does not exist"
        elif "/" not in ref:
            assert not (ROOT / "docs" / ref).is_file(), f"{path.relative_to(ROOT)}: cite docs/{ref} by its path"
            assert ref not in ("method.md", "anny.md", "style.md"), f"{path.relative_to(ROOT)} cites {ref}"
