"""The ``ifmatch train`` and ``ifmatch match`` commands: the command-line layer over :mod:`ifmatch.train` and
:mod:`ifmatch.match`.

The method modules never import ``ifmatch.viz`` (``tests/test_layout.py``); what the commands add on top of
them lives here: the loss figure of a training run (:func:`write_loss_figure`, passed to
:func:`ifmatch.train.train` as ``on_finish``) and the colour-transfer picture of ``match --render``. Both
import matplotlib / pyvista only when they draw.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import replace
from pathlib import Path

from . import train as training
from .checkpoint import parse_device, read_checkpoint
from .config import (FAST_OVERRIDES, LOSS_WEIGHTS, ORIENT_AXES, REFINE_OVERRIDES, ZOOMOUT_OVERRIDES,
                     apply_overrides, flag_overrides, get_preset, loss_preset)
from .cli import nonnegative_int, positive_int
from .data.io import check_out_not_input, load_shape, save_map
from .match import Matcher, describe_fit, fit_warning


def write_loss_figure(out_dir: Path) -> None:
    """``out_dir/loss_curves.png`` from ``out_dir/log.jsonl``: the unweighted terms and the weighted total."""
    out_dir = Path(out_dir)
    path = out_dir / "log.jsonl"
    if not path.exists():
        return
    rows = training.read_log(path)
    if not rows:
        return
    # a Figure of its own (Agg canvas), never pyplot: switching the global backend would make every later
    # figure of a notebook that trains vanish
    from matplotlib.figure import Figure

    from .viz.plots import BOOKKEEPING, plot_loss_curves

    # switched-off terms are exactly 0 and have no place on a log axis; the total goes on its own panel
    terms = [k for k in rows[-1] if k not in BOOKKEEPING and k != "total"
             and any(isinstance(r.get(k), (int, float)) and r.get(k) > 0 for r in rows)]
    fig = Figure(figsize=(11, 4))
    ax_terms, ax_total = fig.subplots(1, 2)
    if terms:
        plot_loss_curves(rows, ax=ax_terms, terms=terms, title="unweighted terms")
    plot_loss_curves(rows, ax=ax_total, terms=["total"], title="weighted total (Eq. 8)")
    fig.savefig(out_dir / "loss_curves.png", dpi=110, bbox_inches="tight")


def add_cli(sub) -> None:
    """Register ``train`` and ``match`` (``ifmatch.cli``)."""
    _add_train(sub)
    _add_match(sub)


# ----------------------------------------------------------------------------------------------------------
def _add_train(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train latents and both hypernetworks from a humans folder",
        description="Train the model (paper Eq. 8). Checkpoints OUT/last.pt atomically; --resume continues. "
        "Run under torchrun for several processes/GPUs.",
    )
    p.add_argument("--preset", default="cpu", help="quick | cpu | paper (default: cpu)")
    p.add_argument("--data", required=True, type=Path, help="folder written by `ifmatch data humans`")
    p.add_argument("--out", required=True, type=Path, help="run folder (checkpoints, logs, figures)")
    p.add_argument("--loss-weights", default=None, choices=sorted(LOSS_WEIGHTS),
                   help="replace the preset's whole loss section by a named weight set (config.LOSS_WEIGHTS): "
                   "paper (the presets' default) or upstream (the public code's); --set applies after it")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set loss.sdr=0 (repeatable; strict)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--overwrite", action="store_true",
                   help="start from step 0 even if OUT/last.pt exists (without it, or --resume, that is an error)")
    p.add_argument("--limit", type=positive_int, default=None, help="use only the first N training shapes (>= 1)")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--workers", type=int, default=2, help="preprocessing processes")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cli_train)


def _cli_train(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cfg = get_preset(args.preset)
    if args.loss_weights:
        cfg = replace(cfg, loss=loss_preset(args.loss_weights))
    cfg = apply_overrides(cfg, args.overrides)
    training.check_out_dir(args.out, resume=args.resume, overwrite=args.overwrite)  # before minutes of preprocessing
    parse_device(args.device)  # before minutes of preprocessing too
    if args.resume and (args.out / "last.pt").exists():  # an old-format or damaged last.pt: one line, also before
        read_checkpoint(args.out / "last.pt")
    data = training.load_training_set(args.data, cfg, limit=args.limit, workers=args.workers,
                                      progress=not args.no_progress)
    summary = training.train(cfg, data, args.out, resume=args.resume, overwrite=args.overwrite,
                             progress=not args.no_progress, device=args.device, on_finish=write_loss_figure)
    if summary["rank"] == 0:
        print(json.dumps({k: v for k, v in summary.items() if k != "last"} | {"total": summary["last"].get("total")}))
    return 0


# ----------------------------------------------------------------------------------------------------------
def _add_match(sub) -> None:
    p = sub.add_parser(
        "match",
        help="dense map between two shapes (meshes or point clouds)",
        description="Fit both shapes with a trained model and write, for each source vertex/point in file "
        "order, the 0-based index of the matched target vertex/point (-1 for flagged outliers). Each fit runs "
        "its step budget (the same input and seed give the same map); --set infer.time_budget_s=S caps it.",
    )
    p.add_argument("source", type=Path, help="source mesh or point cloud (.ply .off .obj .stl .xyz .pts .npy)")
    p.add_argument("target", type=Path, help="target mesh or point cloud")
    p.add_argument("--out", required=True, type=Path, help="map file to write (one index per line)")
    p.add_argument("--checkpoint", type=Path, default=None, help="model checkpoint (default: the shipped model)")
    p.add_argument("--flag-outliers", action="store_true", help="write -1 for source points flagged as outliers")
    p.add_argument("--render", type=Path, default=None, help="write a colour-transfer picture (PNG)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override an inference setting, e.g. --set infer.rotation_search=true")
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--up", choices=ORIENT_AXES, default=None,
                   help="the inputs' up axis, e.g. --up z or --up=-z (default: decided per shape by the model)")
    p.add_argument("--yaw", type=float, default=None, metavar="DEG",
                   help="the inputs' facing about their up axis, degrees (default: decided per shape)")
    p.add_argument("--canonical", action="store_true",
                   help="the inputs are already in the canonical frame (Y up, facing +Z): no orientation search")
    p.add_argument("--fast", action="store_true",
                   help="about half the fitting time at the held-out accuracy within noise: "
                   + " ".join(FAST_OVERRIDES) + " (--set applies after it)")
    p.add_argument("--refine", action="store_true",
                   help="the field refinement after the latent fit (not in the paper): better maps of poses and "
                   "bodies training never saw, 3-5 s more per shape: " + " ".join(REFINE_OVERRIDES))
    p.add_argument("--zoomout", action="store_true",
                   help="refine the map by ZoomOut (spectral upsampling; not in the paper): complete meshes only, "
                   "a point cloud or a partial mesh keeps the template map: " + " ".join(ZOOMOUT_OVERRIDES))
    p.set_defaults(func=_cli_match)


def orient_overrides(up: str | None, yaw: float | None, canonical: bool) -> list[str]:
    """The ``infer.orient*`` overrides of ``--up`` / ``--yaw`` / ``--canonical``."""
    out = ["infer.orient=canonical"] if canonical else []
    if up is not None:
        out.append(f"infer.orient_up={up}")
    if yaw is not None:
        out.append(f"infer.orient_yaw={float(yaw)}")
    return out


def _cli_match(args: argparse.Namespace) -> int:
    t_all = time.perf_counter()
    check_out_not_input(args.out, args.source, args.target)  # before the fits: never write over an input
    if args.render:
        check_out_not_input(args.render, args.source, args.target, args.out, option="--render")
    src = load_shape(args.source)
    tgt = load_shape(args.target)
    flags = flag_overrides(args.fast, args.refine, args.zoomout)
    matcher = Matcher(args.checkpoint,
                      overrides=flags + list(args.overrides) + orient_overrides(args.up, args.yaw, args.canonical))
    res, t = matcher.match(src, tgt, seed=args.seed)
    for who, shape in (("source", src), ("target", tgt)):
        fit = matcher.fit(shape, seed=args.seed)  # cached: the fit the map came from
        print(describe_fit(who, fit))
        warn = fit_warning(who, fit)
        if warn:
            print(warn, file=sys.stderr)
    p2p = res.with_outliers_marked() if args.flag_outliers else res.p2p_src_to_tgt
    save_map(args.out, p2p)
    for who in ("source", "target"):
        st = t[f"stages_{who}"]
        stages = ", ".join(f"{k} {v:.2f} s" for k, v in st.items())
        print(f"fit {who}: {stages} (total {t['fit_' + who]:.2f} s, {t['starts_' + who]} starts)")
    if t.get("map_refine") == "zoomout":
        print(f"map refined by ZoomOut: spectra {t['spectra']:.2f} s, ZoomOut {t['zoomout']:.2f} s")
    elif "map_refine" in t:
        print(f"note: --zoomout skipped ({t['map_refine'].split(': ', 1)[-1]}): the map is the template map",
              file=sys.stderr)
    print(f"map: {t['map']:.3f} s; wrote {args.out} ({len(p2p)} lines"
          + (f", {int(res.outlier.sum())} flagged outliers)" if args.flag_outliers else ")"))
    if args.render:
        from .viz.render import render_pair_colour_transfer  # pyvista: only when a picture is asked for

        render_pair_colour_transfer(src.vertices, src.faces, tgt.vertices, tgt.faces, p2p, path=args.render)
        print(f"wrote {args.render}")
    print(f"total {time.perf_counter() - t_all:.2f} s")
    return 0
