"""``python -m ifmatch.bench infer``: fitting one full-size body, the map, and the geodesic evaluation of a pair."""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..cli import positive_int, preset_name
from ..config import apply_overrides, get_preset
from ..data.humans import make_humans
from ..data.io import load_mesh
from ..data.sampling import preprocess_mesh
from ..eval.geodesics import GeodesicDistances
from ..eval.metrics import geodesic_error
from ..infer import Fitter
from ..match import Matcher, dense_template_points, map_through_templates
from ..model import IFMatchModel
from ..paths import ASSETS_DIR
from ..threads import configure_threads
from .measure import loadavg, peak_rss_gb

__all__ = ["INFER_TARGET_S", "GEODESIC_TARGET_S", "add_infer_arguments", "bench_infer"]

INFER_TARGET_S = 20.0  # seconds per 13k-vertex shape on 2 cores
GEODESIC_TARGET_S = 2.0  # seconds per evaluated pair once the target's distances exist
INFER_SETTINGS = ("init", "n_restarts", "race_steps", "stage1_steps", "stage2_steps", "patience", "n_points",
                  "max_target_points", "stage2_target_points", "retrieval_points", "rotation_search",
                  "dense_template_subdiv")


def add_infer_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``python -m ifmatch.bench infer``."""
    p.add_argument("--preset", default="cpu", type=preset_name,
                   help="preset of a fresh model and of the infer settings (default cpu)")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="trained checkpoint (default: ifmatch/assets/model_cpu.pt if present, else a fresh model)")
    p.add_argument("--threads", type=positive_int, default=None, 
                   help="torch threads (default: IFMATCH_THREADS, else 1; docs/threads.md)")
    p.add_argument("--geodesic-sources", type=positive_int, default=None,
                   help="solve only this many distance rows and extrapolate the one-off setup time "
                        "(default: every row the 13k-vertex map needs, i.e. the real cost)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="inference override, e.g. --set infer.stage2_steps=100 (repeatable); the fit runs in the body's "
                        "own frame (infer.orient=canonical) unless --set infer.orient=search")


def _fresh_fitter(cfg, work: Path) -> Fitter:
    """A :class:`ifmatch.infer.Fitter` around a freshly initialised model of ``cfg`` (untrained: the fit's
    cost per step is that of a trained model; only where early stopping ends may differ) and the template of
    ``cfg.data.topology`` (mean body from :func:`ifmatch.data.humans.make_humans`, preprocessed with the preset's
    sizes), with the preset's dense template for the map."""
    make_humans(work / "tpl", n_train=1, n_test=0, seed=0, topology=cfg.data.topology, progress=False)
    t = load_mesh(work / "tpl" / "template.ply")
    template = preprocess_mesh(t.vertices, t.faces, n_surface=cfg.data.n_surface_pre,
                               n_volume=cfg.data.n_volume_pre, seed=0)
    torch.manual_seed(0)
    model = IFMatchModel(cfg.model, cfg.data.n_train)
    dense = dense_template_points(template["vertices"], template["faces"], cfg.infer.dense_template_subdiv)
    return Fitter(model, cfg, template, dense_template=dense)


def _setup(args: argparse.Namespace, work: Path, rec: dict[str, Any]):
    """The fitter (checkpoint or fresh model), its config and the body to fit; fills ``rec``'s model fields."""
    tiny = bool(args.tiny)
    preset = "quick" if tiny and args.preset == "cpu" else args.preset
    ckpt = args.checkpoint
    if ckpt is None and not tiny and (ASSETS_DIR / "model_cpu.pt").exists():
        ckpt = ASSETS_DIR / "model_cpu.pt"
    t0 = time.perf_counter()
    # the body is generated upright in the model's frame: time the fit itself, not the orientation search (and
    # its facing check, ~3x a fit), unless asked for with --set infer.orient=search
    overrides = list(args.overrides)
    if not any(o.replace(" ", "").startswith("infer.orient=") for o in overrides):
        overrides = ["infer.orient=canonical"] + overrides
    if ckpt is not None:
        fitter = Matcher(ckpt, overrides=overrides).fitter
        cfg = fitter.cfg
        rec["model"] = f"checkpoint {ckpt}"
    else:
        cfg = apply_overrides(get_preset(preset), overrides)
        fitter = _fresh_fitter(cfg, work)
        rec["model"] = (f"freshly initialised {cfg.name}-preset model (untrained; per-step cost as trained, "
                        "early stopping may end at other steps)")
    configure_threads(args.threads)  # the package's policy (docs/threads.md); --threads overrides it
    rec["orient"] = cfg.infer.orient
    rec["model_setup_seconds"] = time.perf_counter() - t0
    topology = "notoes_collapse10pc" if tiny else "anny-noeyes-notongue"
    if ckpt is None and cfg.data.topology == topology:  # the template's folder already holds such a body
        body_dir = work / "tpl"
    else:
        body_dir = work / "body"
        make_humans(body_dir, n_train=1, n_test=0, seed=1, topology=topology, progress=False)
    # A trained model fits a posed body; a fresh model's near-identity deformation does not, and its
    # k-d tree queries (Chamfer, retrieval) between far-apart point sets cost several times those of a
    # converged fit. So a fresh model fits the mean rest-pose body (make_humans' template.ply, the same
    # topology and vertex count), which its undeformed template already matches, as a trained fit would.
    body = load_mesh(body_dir / ("meshes/tr_reg_000.ply" if ckpt is not None else "template.ply"))
    rec["body"] = "posed body tr_reg_000 (seed 1)" if ckpt is not None else "mean rest-pose body (template.ply)"
    rec.update(preset=cfg.name, topology=topology, body_vertices=int(len(body.vertices)),
               body_faces=int(len(body.faces)), template_vertices=int(len(fitter.t_vertices)),
               dense_template_points=int(len(fitter.dense)))
    return fitter, cfg, body


def _time_fit(fitter: Fitter, body, I, rec: dict[str, Any]):
    """Fit ``body`` once (no cache) and record the fit's wall and CPU time and its stages; returns the fit."""
    print(f"fitting a {len(body.vertices)}-vertex body ({rec['model']}) ...", flush=True)
    c0, t0 = time.process_time(), time.perf_counter()
    fit = fitter.fit(body, seed=0, use_cache=False)
    rec["seconds_per_shape"] = time.perf_counter() - t0
    rec["cpu_seconds_per_shape"] = time.process_time() - c0
    tm = fit.timings
    rec["init_seconds"] = float(tm.get("init", 0.0))
    rec["stage1_seconds"] = float(tm.get("stage1", 0.0))
    rec["stage2_seconds"] = float(tm.get("stage2", 0.0))
    n1, n2 = len(fit.history.get("stage1", [])), len(fit.history.get("stage2", []))
    rec["stage1_steps_run"], rec["stage2_steps_run"] = n1, n2
    # what a fit that never stops early would cost (stage 1 includes the one-off input sampling: a bound)
    if n1 and n2:
        rec["seconds_per_shape_all_steps"] = (rec["init_seconds"] + rec["stage1_seconds"] * I.stage1_steps / n1
                                              + rec["stage2_seconds"] * I.stage2_steps / n2)
    rec["target_seconds_per_shape"] = INFER_TARGET_S
    print(f"fit: {rec['seconds_per_shape']:.2f} s (init {rec['init_seconds']:.2f}, stage 1 {rec['stage1_seconds']:.2f}"
          f" s / {n1} steps, stage 2 {rec['stage2_seconds']:.2f} s / {n2} steps)", flush=True)
    return fit


def _time_geodesics(body, p2p: np.ndarray, sources: int | None, tiny: bool, rec: dict[str, Any]) -> None:
    """The one-off distance rows of a map of all the body's vertices (ground truth: identity), then the geodesic
    error of another map on the same target; fills ``rec``'s ``geodesic_*`` fields."""
    v = np.asarray(body.vertices)
    n = len(v)
    gt = np.arange(n)
    G = GeodesicDistances(v, body.faces)
    S = n if sources is None else max(1, min(int(sources), n))
    if tiny and sources is None:
        S = min(n, 200)
    print(f"geodesics: solving {S} of {n} distance rows ...", flush=True)
    t0 = time.perf_counter()
    if S == n:
        geodesic_error(p2p, gt, G)  # solves every row the map needs, once
        gt_eval = gt
    else:
        G.distances_from(gt[:S])
        gt_eval = gt[np.arange(n) % S]  # a map of all n sources whose ground truth lies in the solved rows
    setup = time.perf_counter() - t0
    rec["geodesic_rows_solved"] = int(G.n_solves)
    rec["geodesic_setup_extrapolated"] = bool(S < n)
    rec["geodesic_setup_seconds"] = setup * (n / S)
    rng = np.random.default_rng(0)
    pred = rng.integers(0, n, n)  # another method's map on the same target
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        err = geodesic_error(pred, gt_eval, G)
        times.append(time.perf_counter() - t0)
    rec["geodesic_seconds_per_pair"] = float(statistics.median(times))
    rec["geodesic_pair_points"] = int(err.valid.sum())
    rec["target_geodesic_seconds_per_pair"] = GEODESIC_TARGET_S


def bench_infer(args: argparse.Namespace) -> dict[str, Any]:
    """Fit one 13k-vertex anny body, map it, and evaluate a 13k-vertex map by geodesic error.

    - body: one ``anny-noeyes-notongue`` body from :func:`ifmatch.data.humans.make_humans` (``--tiny``: the coarse
      ``notoes_collapse10pc`` topology and the quick preset);
    - model: ``--checkpoint``, else ``ifmatch/assets/model_cpu.pt`` if it exists (through
      :class:`ifmatch.match.Matcher`), else a fresh model of the preset (``model`` says which);
    - ``stage1_seconds`` / ``stage2_seconds``: :meth:`ifmatch.infer.Fitter.fit`'s own timings (stage 1
      includes sampling the input mesh and its exact SDF), ``seconds_per_shape`` the wall time of the whole
      fit (retrieval init included); ``map_seconds``: :func:`ifmatch.match.map_through_templates` for a
      13k x 13k pair (the body's fit on both sides: same sizes as two different bodies);
    - ``geodesic_setup_seconds``: the one-off distance rows of the target that a map of all its vertices
      needs (one heat solve per ground-truth vertex); ``geodesic_seconds_per_pair``: then
      :func:`ifmatch.eval.metrics.geodesic_error` of another 13k-vertex map on that target.
    """
    tiny = bool(args.tiny)
    load_before = loadavg()
    rec: dict[str, Any] = {"benchmark": "infer", "tiny": tiny}
    with tempfile.TemporaryDirectory(prefix="ifmatch-bench-") as tmp:
        fitter, cfg, body = _setup(args, Path(tmp), rec)
    I = cfg.infer
    rec["infer_settings"] = {k: getattr(I, k) for k in INFER_SETTINGS}
    fit = _time_fit(fitter, body, I, rec)

    v = np.asarray(body.vertices)
    t0 = time.perf_counter()
    res = map_through_templates(v, fit.template_deformed, fit.template_deformed, v,
                                src_scale=fit.normalisation.scale, outlier_threshold=I.outlier_threshold)
    rec["map_seconds"] = time.perf_counter() - t0

    _time_geodesics(body, res.p2p_src_to_tgt, args.geodesic_sources, tiny, rec)
    if not tiny:
        rec["meets_targets"] = bool(rec["seconds_per_shape"] <= INFER_TARGET_S
                                    and rec["geodesic_seconds_per_pair"] <= GEODESIC_TARGET_S)
    rec["peak_rss_gb"] = peak_rss_gb()
    rec["loadavg_before"], rec["loadavg"] = load_before, loadavg()
    return rec
