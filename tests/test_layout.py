"""The package layout: the method modules at the top of the package never import the infrastructure that is
built on them (``ifmatch.studies``, ``ifmatch.eval``, ``ifmatch.viz``), at module level or inside a function.

Checked on the source with ``ast`` (nothing is imported), so a lazy import in a function counts too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import ifmatch

PACKAGE = Path(ifmatch.__file__).parent
METHOD_MODULES = ("nets", "model", "losses", "sdr", "train", "infer", "match", "config", "checkpoint", "spectral")
FORBIDDEN = ("ifmatch.studies", "ifmatch.eval", "ifmatch.viz")


def imported_modules(source: str, package: str = "ifmatch") -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``source`` (a module directly inside ``package``),
    relative imports resolved, ``from X import name`` counted as ``X.name`` too, and string arguments of
    ``importlib.import_module(...)`` / ``__import__(...)`` calls."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - (node.level - 1)])
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant) \
                    and isinstance(node.args[0].value, str):
                out.append((node.lineno, node.args[0].value))
    return out


def forbidden_imports(source: str) -> list[tuple[int, str]]:
    return [(line, m) for line, m in imported_modules(source)
            if any(m == f or m.startswith(f + ".") for f in FORBIDDEN)]


@pytest.mark.parametrize("name", METHOD_MODULES)
def test_method_modules_do_not_import_studies_eval_or_viz(name):
    path = PACKAGE / f"{name}.py"
    if not path.exists():
        assert name == "checkpoint", f"method module {name}.py is missing"
        pytest.skip("ifmatch/checkpoint.py does not exist (yet)")
    bad = forbidden_imports(path.read_text())
    assert not bad, f"ifmatch/{name}.py imports {', '.join(f'{m} (line {line})' for line, m in bad)}"


@pytest.mark.parametrize("line", [
    "from .viz.plots import plot_loss_curves",
    "from .viz import plots",
    "from . import viz",
    "from . import eval as evaluation",
    "import ifmatch.studies.bench",
    "from ifmatch.eval.metrics import geodesic_error",
    "from ifmatch import studies",
    "importlib.import_module('ifmatch.viz.render')",
])
def test_the_check_sees_every_form_of_import(line):
    # the same check on a function body with one such import (a lazy import counts)
    source = "import os\n\n\ndef f():\n    " + line + "\n"
    bad = forbidden_imports(source)
    assert bad and all(line_no == 5 for line_no, _ in bad), bad
    assert not forbidden_imports("from . import losses, sdr\nfrom .data.io import Shape\nimport evaluate\n")
