"""``python -m ifmatch.bench BENCH ... --compare REF``: this code's bench and REF's, side by side in one run.

REF is a folder holding an ifmatch checkout (its ``ifmatch/`` package is used) or a git ref of the repository
this code runs from (its ``ifmatch/`` folder is exported with ``git archive`` into a temporary folder). Each
run is its own process, ``python -m ifmatch.bench BENCH ...`` with the same options but ``--compare``, started
in the side's folder with ``PYTHONPATH`` pointing there, so that each side imports its own package (the child
reports which ``ifmatch/__init__.py`` it imported). The two sides alternate, the order swapped at every repeat
(new old, old new, new old, ...), so that a load that drifts during the run, or a first-run warm-up, hits
both alike. Both share this process's caches (``IFMATCH_CACHE_DIR``, ``ANNY_CACHE_DIR``, ``WARP_CACHE_PATH``).

The last line is one JSON object: the bench's main figure (:data:`FIGURES`, first entry) for each side
(``new`` / ``old``: the median over its runs, and every run), ``ratio`` = new / old (below 1: the new code is
faster), ``ratio_of_pairs`` (the median of the per-repeat ratios), the same for the other figures both sides
report, and each run's full record.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

from ..cli import positive_int
from ..errors import IfmatchError, InputError
from ..eval.machine import machine_info
from ..paths import PACKAGE_DIR, cache_dir
from .measure import loadavg

__all__ = ["FIGURES", "add_compare_arguments", "child_argv", "resolve_ref", "compare"]

#: Figures compared per bench; the first is the main one (``ratio``).
FIGURES: dict[str, tuple[str, ...]] = {
    "infer": ("seconds_per_shape", "cpu_seconds_per_shape", "init_seconds", "stage1_seconds", "stage2_seconds",
              "map_seconds", "geodesic_seconds_per_pair", "peak_rss_gb"),
    "train": ("seconds_per_step", "cpu_seconds_per_step", "gflops", "flop_ratio", "peak_rss_gb"),
    "preprocess": ("seconds_per_shape", "cpu_seconds_per_shape", "sdf_seconds", "bodies_per_second"),
}
_PACKAGE_LINE = "ifmatch package: "
# The child: report which package it imported, then run `python -m ifmatch.bench` with the given arguments.
_CHILD = ("import runpy, sys, ifmatch; "
          f"print({_PACKAGE_LINE!r} + ifmatch.__file__, flush=True); "
          "sys.argv[0] = 'ifmatch.bench'; "
          "runpy.run_module('ifmatch.bench', run_name='__main__', alter_sys=True)")


def add_compare_arguments(p: argparse.ArgumentParser) -> None:
    """``--compare REF`` and ``--compare-repeats N``."""
    p.add_argument("--compare", metavar="REF", default=None,
                   help="also run REF's code (a git ref of this repository, or a folder holding an ifmatch "
                        "checkout), interleaved, and print both figures and their ratio new/old")
    p.add_argument("--compare-repeats", metavar="N", type=positive_int, default=2,
                   help="with --compare: runs of each side (default 2)")


def child_argv(argv: Sequence[str]) -> list[str]:
    """``argv`` without ``--compare REF`` and ``--compare-repeats N`` (any spelling argparse accepts)."""
    out: list[str] = []
    skip = False
    for a in argv:
        if skip:
            skip = False
            continue
        name = a.split("=", 1)[0]
        if name == "--compare" or (len(name) > len("--compare") and "--compare-repeats".startswith(name)):
            skip = "=" not in a
            continue
        out.append(a)
    return out


def _git(repo: Path, *args: str) -> str | None:
    """``git -C repo ARGS`` stdout (stripped), or None when git fails or is missing."""
    try:
        r = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)
    except OSError:
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def _commit_of(root: Path) -> str | None:
    """The commit a checkout is at, ``+dirty`` when tracked files differ from it; None outside git."""
    sha = _git(root, "rev-parse", "HEAD")
    if sha is None:
        return None
    return sha + ("+dirty" if _git(root, "status", "--porcelain", "--untracked-files=no") else "")


def resolve_ref(ref: str, tmp: Path) -> dict[str, Any]:
    """The folder whose ``ifmatch/`` package is REF's code.

    A folder is used as it is (it must hold ``ifmatch/__init__.py``); anything else is a git ref of the
    repository this package runs from, whose ``ifmatch/`` folder is exported into ``tmp``.

    Returns
    -------
    dict: ``ref`` (as given), ``root`` (str, the folder), ``source`` (``"folder"`` or ``"git"``), ``commit``
    """
    p = Path(ref).expanduser()
    if p.is_dir():
        root = p.resolve()
        if not (root / "ifmatch" / "__init__.py").is_file():
            raise InputError(f"--compare {ref}: a folder, but not an ifmatch checkout (no ifmatch/__init__.py)")
        return {"ref": ref, "root": str(root), "source": "folder", "commit": _commit_of(root)}
    repo = PACKAGE_DIR.parent
    sha = _git(repo, "rev-parse", "--verify", "--quiet", f"{ref}^{{commit}}")
    if not sha:
        raise InputError(f"--compare {ref}: neither a folder nor a commit of the git repository {repo}")
    try:
        tar = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", sha, "ifmatch"],
                             capture_output=True, check=True).stdout
    except subprocess.CalledProcessError as exc:
        msg = exc.stderr.decode(errors="replace").strip().splitlines()
        raise InputError(f"--compare {ref}: git archive failed ({msg[-1] if msg else exc.returncode})") from None
    root = Path(tmp) / f"ref-{sha[:12]}"
    root.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(tar)) as tf:
        if hasattr(tarfile, "data_filter"):  # Python >= 3.11.4 / 3.12: refuse links and paths out of root
            tf.extractall(root, filter="data")
        else:
            tf.extractall(root)
    if not (root / "ifmatch" / "__init__.py").is_file():
        raise InputError(f"--compare {ref}: commit {sha[:12]} has no ifmatch package")
    return {"ref": ref, "root": str(root), "source": "git", "commit": sha}


def _child_env(root: str) -> dict[str, str]:
    """This environment with ``root`` first on PYTHONPATH (other ifmatch checkouts dropped from it) and the
    caches pinned to this process's folders."""
    env = dict(os.environ)
    keep = [p for p in env.get("PYTHONPATH", "").split(os.pathsep)
            if p and not (Path(p) / "ifmatch" / "__init__.py").is_file()]
    env["PYTHONPATH"] = os.pathsep.join([root, *keep])
    env["IFMATCH_CACHE_DIR"] = str(cache_dir())
    return env


def _run_side(side: str, root: str, bench: str, argv: Sequence[str], label: str) -> dict[str, Any]:
    """One run of ``python -m ifmatch.bench BENCH ARGV`` in ``root``; its output is echoed with ``label``."""
    t0 = time.perf_counter()
    lines: list[str] = []
    with tempfile.TemporaryFile(mode="w+") as err:
        proc = subprocess.Popen([sys.executable, "-c", _CHILD, bench, *argv], cwd=root, env=_child_env(root),
                                stdout=subprocess.PIPE, stderr=err, text=True)
        try:
            for line in proc.stdout:
                lines.append(line.rstrip("\n"))
                if not line.startswith("{"):
                    print(f"[{label}] {line.rstrip()}", flush=True)
            code = proc.wait()
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        if code != 0:
            err.seek(0)
            tail = [t for t in err.read().strip().splitlines() if t.strip()]
            raise IfmatchError(f"--compare: the {side} side's bench ({root}) failed with exit status {code}: "
                               f"{tail[-1] if tail else 'no message'}")
    package = next((ln[len(_PACKAGE_LINE):] for ln in lines if ln.startswith(_PACKAGE_LINE)), None)
    try:
        record = json.loads(next(ln for ln in reversed(lines) if ln.strip()))
    except (StopIteration, json.JSONDecodeError):
        raise IfmatchError(f"--compare: the {side} side's bench ({root}) printed no JSON record last") from None
    return {"package": package, "record": record, "wall_seconds": time.perf_counter() - t0}


def _ratio(a: float | None, b: float | None) -> float | None:
    return float(a) / float(b) if a is not None and b not in (None, 0) else None


def _figures(bench: str, runs: dict[str, list[dict]]) -> dict[str, dict[str, Any]]:
    """For each figure of ``bench`` that every run reports: each side's runs and median, and new / old."""
    out = {}
    for k in FIGURES.get(bench, ()):
        vals = {s: [r.get(k) for r in runs[s]] for s in ("new", "old")}
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for vs in vals.values() for v in vs):
            continue
        med = {s: float(statistics.median(vs)) for s, vs in vals.items()}
        pairs = [_ratio(a, b) for a, b in zip(vals["new"], vals["old"])]
        out[k] = {"new": med["new"], "old": med["old"], "new_runs": vals["new"], "old_runs": vals["old"],
                  "ratio": _ratio(med["new"], med["old"]),
                  "ratio_of_pairs": float(statistics.median(pairs)) if None not in pairs else None}
    return out


def compare(bench: str, ref: str, argv: Sequence[str], *, repeats: int = 2) -> dict[str, Any]:
    """Run ``bench`` with ``argv`` (``--compare`` options dropped) for this code and for REF, interleaved.

    Returns the comparison record (see the module docstring); prints each run's output as it comes and a
    summary line of the main figure.
    """
    if bench not in FIGURES:
        raise InputError(f"--compare: no figures to compare for bench {bench!r}")
    args = child_argv(argv)
    if args[:1] == [bench]:
        args = args[1:]
    new_root = str(PACKAGE_DIR.parent)
    sides = {"new": {"ref": "this checkout", "root": new_root, "source": "folder",
                     "commit": _commit_of(PACKAGE_DIR.parent)}}
    load_before = loadavg()
    with tempfile.TemporaryDirectory(prefix="ifmatch-compare-") as tmp:
        sides["old"] = resolve_ref(ref, Path(tmp))
        order = [s for i in range(int(repeats)) for s in (("new", "old") if i % 2 == 0 else ("old", "new"))]
        results: dict[str, list[dict]] = {"new": [], "old": []}
        for i, s in enumerate(order):
            label = f"{s} {len(results[s]) + 1}/{repeats}"
            print(f"--- run {i + 1}/{len(order)}: {s} code ({sides[s]['ref']}, {sides[s]['root']})", flush=True)
            results[s].append(_run_side(s, sides[s]["root"], bench, args, label))
    for s in ("new", "old"):
        sides[s]["packages"] = sorted({r["package"] for r in results[s] if r["package"]})
        sides[s]["wall_seconds"] = [round(r["wall_seconds"], 2) for r in results[s]]
    records = {s: [r["record"] for r in results[s]] for s in ("new", "old")}
    figures = _figures(bench, records)
    main = FIGURES[bench][0]
    if main not in figures:
        raise IfmatchError(f"--compare: a run of {bench} did not report {main}")
    f = figures[main]
    print(f"{main}: new {f['new']:.4g} (runs {', '.join(f'{v:.4g}' for v in f['new_runs'])}), old {f['old']:.4g} "
          f"(runs {', '.join(f'{v:.4g}' for v in f['old_runs'])}); ratio new/old {f['ratio']:.3f}", flush=True)
    return {
        "benchmark": bench, "compare": True, "figure": main, "new": {**sides["new"], "value": f["new"]},
        "old": {**sides["old"], "value": f["old"]}, "ratio": f["ratio"], "ratio_of_pairs": f["ratio_of_pairs"],
        "figures": figures, "order": order, "repeats": int(repeats), "argv": [bench, *args], "records": records,
        "machine": machine_info(), "loadavg_before": load_before, "loadavg": loadavg(),
    }
