"""Structure of the teaching notebooks: ordered names, the template, python3 kernel, no stored outputs.

nbval (``make test-notebooks``) executes them; this test checks what a student relies on before running.
"""

import json
import re
from pathlib import Path

import pytest

NB_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NB_DIR.glob("*.ipynb"))
NAME = re.compile(r"(\d{2})_[a-z0-9_]+\.ipynb")


def _load(path):
    return json.loads(path.read_text())


def test_names_are_zero_padded_and_contiguous():
    if not NOTEBOOKS:
        pytest.skip("no notebooks yet")
    numbers = []
    for nb in NOTEBOOKS:
        m = NAME.fullmatch(nb.name)
        assert m, f"{nb.name}: expected NN_lowercase_name.ipynb"
        numbers.append(int(m.group(1)))
    assert numbers == list(range(len(numbers))), f"notebook numbers must run 00, 01, ...: {numbers}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_template_kernel_and_outputs(path):
    nb = _load(path)
    ks = nb.get("metadata", {}).get("kernelspec", {})
    assert ks.get("name") == "python3", f"{path.name}: kernelspec must be python3"
    cells = nb["cells"]
    first = "".join(cells[0]["source"])
    assert cells[0]["cell_type"] == "markdown" and first.lstrip().startswith("# "), f"{path.name}: title cell"
    md = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "markdown")
    for heading in ("Learning goals", "Runtime", "Summary"):
        assert heading.lower() in md.lower(), f"{path.name}: missing '{heading}'"
    code = [("".join(c["source"]), c) for c in cells if c["cell_type"] == "code"]
    assert code, f"{path.name}: no code"
    assert any("banner()" in src for src, _ in code), f"{path.name}: print ifmatch.mode.banner() at the top"
    assert any(re.search(r"^\s*(from|import) ifmatch", src, re.M) for src, _ in code), f"{path.name}: import the library"
    assert any(re.search(r"^\s*assert ", src, re.M) for src, _ in code), f"{path.name}: end key steps with asserts"
    for src, cell in code:
        if "# NBVAL_CHECK_OUTPUT" in src:
            continue
        assert not cell.get("outputs"), f"{path.name}: stored outputs in a cell nbval does not check:\n{src[:80]}"
        for banned in ("!pip", "!wget", ".cuda()", "input("):
            assert banned not in src, f"{path.name}: '{banned}' in a notebook"
    # prose: at least a third as much as code
    n_md = sum(len("".join(c["source"])) for c in cells if c["cell_type"] == "markdown")
    n_code = sum(len(src) for src, _ in code)
    assert n_md >= n_code / 3, f"{path.name}: too little prose ({n_md} chars vs {n_code} of code)"
