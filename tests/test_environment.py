"""The conda route and the pip route install the same pins; the pins are exact."""

import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def _requirements() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "requirements.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([A-Za-z0-9_.+\-]+)", line)
        assert m, f"requirements.txt line is not an exact pin: {line!r}"
        pins[m.group(1).lower().replace("_", "-")] = m.group(2)
    return pins


def test_requirements_are_exact_pins_and_torch_is_cpu_pinned():
    pins = _requirements()
    assert pins["torch"] == "2.13.0"
    for name in ["numpy", "scipy", "trimesh", "pyvista", "jupyterlab", "nbval", "matplotlib", "ipywidgets", "anny"]:
        assert name in pins, name


def test_environment_yml_agrees_with_requirements():
    env = yaml.safe_load((ROOT / "environment.yml").read_text())
    deps = env["dependencies"]
    py = [d for d in deps if isinstance(d, str) and d.startswith("python")]
    assert py == ["python=3.11"]
    pip_sections = [d["pip"] for d in deps if isinstance(d, dict) and "pip" in d]
    assert len(pip_sections) == 1
    pip = pip_sections[0]
    # Either it includes requirements.txt verbatim, or it lists exactly the same pins.
    if "-r requirements.txt" in pip:
        listed = [p for p in pip if p not in ("-r requirements.txt", "-e .")]
        assert listed == [], f"environment.yml pins packages outside requirements.txt: {listed}"
    else:
        listed = {p.split("==")[0].lower(): p.split("==")[1] for p in pip if "==" in p}
        assert listed == _requirements()


def test_pyproject_torch_pin_matches_requirements():
    text = (ROOT / "pyproject.toml").read_text()
    assert '"torch==2.13.0"' in text
