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


TWINS = sorted(NB_DIR.glob("*.py"))


def test_every_notebook_has_its_twin():
    assert TWINS, "no jupytext twins"
    assert [p.stem for p in TWINS] == [p.stem for p in NOTEBOOKS], "each NN_name.ipynb pairs with NN_name.py"


@pytest.mark.parametrize("py", TWINS, ids=[p.name for p in TWINS])
def test_twin_matches_notebook(py):
    # the .py is what people edit; `jupytext --update --to ipynb notebooks/NN_x.py` regenerates the .ipynb
    import jupytext
    import nbformat

    text = jupytext.read(py)
    nb = nbformat.read(py.with_suffix(".ipynb"), as_version=4)
    a = [(c.cell_type, c.source) for c in text.cells]
    b = [(c.cell_type, c.source) for c in nb.cells]
    for i, (ca, cb) in enumerate(zip(a, b)):
        assert ca == cb, (f"{py.name} and its .ipynb differ at cell {i}: run `jupytext --update --to ipynb "
                          f"notebooks/{py.name}`\n.py:    {ca[1][:120]!r}\n.ipynb: {cb[1][:120]!r}")
    assert len(a) == len(b), f"{py.name}: {len(a)} cells, its .ipynb {len(b)}: run jupytext --update --to ipynb"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_first_cell_states_modes_and_full_runtime(path):
    first = "".join(_load(path)["cells"][0]["source"])
    assert "## Runtime" in first, f"{path.name}: the Runtime section belongs in the first cell"
    runtime = first.split("## Runtime", 1)[1].split("\n## ", 1)[0]
    full = [ln for ln in runtime.split("\n* ") if ln.startswith("**full**")]
    assert full and "IFMATCH_MODE=full" in full[0], f"{path.name}: say that full mode is opt-in (IFMATCH_MODE=full)"
    assert re.search(r"\d\s*(s|min|minutes|h|hours)\b", full[0]), f"{path.name}: give full mode's runtime"
    assert re.search(r"\*\*quick\*\* \(the default", runtime), f"{path.name}: say that quick mode is the default"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_no_markdown_hidden_in_code_and_threads_configured(path):
    code = ["".join(c["source"]) for c in _load(path)["cells"] if c["cell_type"] == "code"]
    for src in code:
        # a section heading as a comment in a code cell: a lost `# %% [markdown]` marker in the .py twin
        assert not re.search(r"^# #{1,4} \S", src, re.M), f"{path.name}: markdown heading inside a code cell"
    assert any("configure_threads()" in src for src in code), f"{path.name}: call configure_threads() at the top"
    assert not any("set_num_threads" in src for src in code), f"{path.name}: threads come from configure_threads"
