"""The map between two shapes through their deformed templates (paper §3.6, last step), and the outlier flag.

For each source point x: its nearest point on the source's deformed template (template index j), the same
template point j on the target's deformed template, then the nearest target point:

    p2p_src_to_tgt[x] = NN_target( D_tgt(t_j) ),   j = NN_{D_src(T)}(x)

With ``infer.map_refine="zoomout"`` (``--zoomout``; not in the paper) a mesh-to-mesh map is then refined by
ZoomOut (:func:`ifmatch.spectral.zoomout_map`); the confidence and the outlier flag stay the template map's.

The command line (``ifmatch match``) is in :mod:`ifmatch.commands`.

Works for mesh-mesh, mesh-cloud and cloud-cloud pairs (only the points are used). A per-point confidence
comes from how well the fitted source explains x: the distance from x to its nearest deformed-template point
(relative to the shape's size). Points farther than ``outlier_threshold`` (default 0.04 of the source's
normalisation scale, i.e. of the unit-sphere radius) are flagged as outliers: the fitted template does not
explain them (clutter, outliers). None of the paper's baselines separates clutter; this goes beyond them.
"""

from __future__ import annotations

import hashlib
import time
from collections import OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .checkpoint import apply_inference_overrides, default_checkpoint, load_model, template_of
from .data.io import Shape
from .errors import InputError
from .infer import Fitter, inference_config
from .spectral import Spectrum, boundary_ratio, shape_spectrum, zoomout_map


@dataclass
class MatchResult:
    """p2p_src_to_tgt : (n_src,) int64, for each source point an index into the target points.
    confidence : (n_src,) float in (0, 1]. outlier : (n_src,) bool. distance : (n_src,) float, source point to
    its deformed template, in units of the source's normalisation scale."""

    p2p_src_to_tgt: np.ndarray
    confidence: np.ndarray
    outlier: np.ndarray
    distance: np.ndarray

    def with_outliers_marked(self) -> np.ndarray:
        """The map with -1 for flagged outliers."""
        out = self.p2p_src_to_tgt.copy()
        out[self.outlier] = -1
        return out


def map_through_templates(src_points: np.ndarray, src_template: np.ndarray, tgt_template: np.ndarray,
                          tgt_points: np.ndarray, *, src_scale: float = 1.0,
                          outlier_threshold: float = 0.04) -> MatchResult:
    """The map from two deformed templates (same template indexing), each in its shape's frame.

    Parameters
    ----------
    src_points : (n, 3) source points; src_template : (T, 3) template deformed onto the source;
    tgt_template : (T, 3) template deformed onto the target; tgt_points : (m, 3) target points.
    src_scale : the source's normalisation scale (distances are divided by it for confidence / outliers).
    """
    if src_template.shape != tgt_template.shape:
        raise InputError("the two deformed templates must have the same points")
    d, j = cKDTree(src_template).query(src_points, k=1, workers=-1)
    _, p2p = cKDTree(tgt_points).query(tgt_template[j], k=1, workers=-1)
    dist = d / max(src_scale, 1e-12)
    # floored at the smallest positive float: exp underflows to 0 beyond ~27 thresholds, and the
    # confidence is documented (and used) as a value in (0, 1]
    conf = np.maximum(np.exp(-(dist / max(outlier_threshold, 1e-12)) ** 2), np.finfo(np.float64).tiny)
    return MatchResult(p2p_src_to_tgt=p2p.astype(np.int64), confidence=conf, outlier=dist > outlier_threshold,
                       distance=dist)


def match_fits(src: Shape, tgt: Shape, fit_src, fit_tgt, *, outlier_threshold: float = 0.04) -> MatchResult:
    """The map from two :class:`~ifmatch.infer.FitResult` (computed once per shape, reusable across pairs)."""
    return map_through_templates(np.asarray(src.vertices), fit_src.template_deformed, fit_tgt.template_deformed,
                                 np.asarray(tgt.vertices), src_scale=fit_src.normalisation.scale,
                                 outlier_threshold=outlier_threshold)


# ----------------------------------------------------------------------------------------------------------
# the shipped model and a ready matcher
# ----------------------------------------------------------------------------------------------------------
class Matcher:
    """Fits shapes with a checkpoint and maps pairs; fits are cached per shape.

    ``Matcher(checkpoint).match(src, tgt)`` returns a :class:`MatchResult`; ``matcher(src, tgt)`` returns just
    the map, with the same signature as the baselines in :mod:`ifmatch.eval.baselines`.
    """

    def __init__(self, checkpoint: Path | None = None, *, overrides: list[str] | None = None,
                 cache_dir: Path | None = None, dense_subdiv: int | None = None):
        self.checkpoint = Path(checkpoint) if checkpoint else default_checkpoint()
        model, cfg, state = load_model(self.checkpoint)
        # a step budget, a wall-clock cap only if asked for; overrides that act at test time only
        cfg = apply_inference_overrides(inference_config(cfg), overrides or [])
        self.cfg = cfg
        template = template_of(state)
        self.template = template
        n_sub = cfg.infer.dense_template_subdiv if dense_subdiv is None else dense_subdiv
        dense = dense_template_points(template["vertices"], template["faces"], n_sub)
        ck = f"{self.checkpoint.resolve()}:{self.checkpoint.stat().st_size}:{self.checkpoint.stat().st_mtime_ns}"
        self.fitter = Fitter(model, cfg, template, dense_template=dense, checkpoint_id=ck, cache_dir=cache_dir)
        self._spectra: OrderedDict[str, Spectrum] = OrderedDict()  # infer.map_refine="zoomout", by geometry

    #: spectra kept for later pairs (a benchmark meets each shape in several pairs); each is about
    #: n_vertices x zoomout_k_final floats (6k vertices x 120: 6 MB)
    SPECTRA_KEPT = 16

    def spectrum(self, shape: Shape) -> Spectrum:
        """The shape's spectrum for ZoomOut (``infer.zoomout_k_final`` eigenpairs), kept for later pairs."""
        inf = self.cfg.infer
        h = hashlib.sha1(np.ascontiguousarray(shape.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(shape.faces, dtype=np.int64).tobytes())
        key = f"{h.hexdigest()}:{inf.zoomout_k_final}:{inf.zoomout_samples}"
        if key in self._spectra:
            self._spectra.move_to_end(key)
            return self._spectra[key]
        sp = shape_spectrum(shape, inf.zoomout_k_final, samples=inf.zoomout_samples)
        self._spectra[key] = sp
        while len(self._spectra) > self.SPECTRA_KEPT:
            self._spectra.popitem(last=False)
        return sp

    def refine_map(self, src: Shape, tgt: Shape, res: MatchResult, t: dict) -> MatchResult:
        """``infer.map_refine``: the ZoomOut refinement of a mesh-to-mesh map (timings into ``t``), or ``res``
        as it is (no refinement asked for; a point cloud or a mesh with a long open boundary on either side:
        ``t["map_refine"]`` says so)."""
        inf = self.cfg.infer
        if inf.map_refine == "none":
            return res
        if src.is_cloud or tgt.is_cloud:
            t["map_refine"] = "skipped: ZoomOut needs two meshes"
            return res
        for who, shape in (("source", src), ("target", tgt)):
            b = boundary_ratio(shape)
            if b > inf.zoomout_max_boundary:
                t["map_refine"] = (f"skipped: the {who} has an open boundary {b:.2f} x sqrt(area) long (a partial "
                                   f"shape?), over infer.zoomout_max_boundary={inf.zoomout_max_boundary:g}")
                return res
        t0 = time.perf_counter()
        spectra = (self.spectrum(src), self.spectrum(tgt))
        t["spectra"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        p2p = zoomout_map(src, tgt, res.p2p_src_to_tgt, k_init=inf.zoomout_k_init, k_final=inf.zoomout_k_final,
                          samples=inf.zoomout_samples, spectra=spectra)
        t["zoomout"] = time.perf_counter() - t0
        t["map_refine"] = "zoomout"
        return replace(res, p2p_src_to_tgt=p2p)

    def fit(self, shape: Shape, seed: int = 0):
        return self.fitter.fit(shape, seed=seed)

    def match(self, src: Shape, tgt: Shape, *, seed: int = 0) -> tuple[MatchResult, dict]:
        t = {}
        t0 = time.perf_counter()
        fs = self.fit(src, seed=seed)
        t["fit_source"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        ft = self.fit(tgt, seed=seed)
        t["fit_target"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = match_fits(src, tgt, fs, ft, outlier_threshold=self.cfg.infer.outlier_threshold)
        t["map"] = time.perf_counter() - t0
        res = self.refine_map(src, tgt, res, t)
        t["stages_source"] = fs.timings
        t["stages_target"] = ft.timings
        t["starts_source"], t["starts_target"] = fs.n_starts, ft.n_starts
        t["quality_source"], t["quality_target"] = row_quality(fs), row_quality(ft)  # benchmark row columns
        return res, t

    def __call__(self, src: Shape, tgt: Shape, **kw) -> np.ndarray:
        return self.match(src, tgt, **kw)[0].p2p_src_to_tgt


def row_quality(fit) -> dict:
    """A fit's quality figure and chosen frame as flat fields (the benchmark rows' ``quality_*`` columns)."""
    o = fit.orientation or {}
    extra = {k: o[k] for k in ("how", "up_axis", "tilt_deg", "yaw_deg", "unit") if k in o}
    fc = o.get("facing_check")
    if fc:
        extra["facing_kept"] = fc["kept"]
        # every checked frame's figures (search, turned, survivor1, ...): any rule can be replayed
        for i, side in enumerate(fc.get("labels", ("search", "turned"))):
            for name, key in (("chamfer", "file_scores"), ("unexplained", "unexplained")):
                if key in fc and i < len(fc[key]):
                    extra[f"facing_{name}_{side}"] = fc[key][i]
            if i < len(fc.get("rotations", ())):  # each checked frame (file -> canonical), row-major
                extra[f"facing_rotation_{side}"] = " ".join(f"{x:.6f}" for x in np.ravel(fc["rotations"][i]))
    return {**fit.quality, **extra, "rotation": " ".join(f"{x:.6f}" for x in np.asarray(fit.rotation).ravel())}


def describe_fit(who: str, fit) -> str:
    """One line on what was decided for a shape and how well it fitted (``ifmatch match`` prints it)."""
    o, q = fit.orientation or {}, fit.quality or {}
    if not o:
        return f"{who}: (no orientation record: a fit cached by an older version)"
    off = ", ".join(f"{c:.4g}" for c in o["offset"])
    how = {"search": "decided", "given": "given", "canonical": "taken as is (--canonical)"}.get(o["how"], o["how"])
    line = (f"{who}: frame {how}: up {o['up_axis']} (tilt {o['tilt_deg']:.0f} deg), yaw {o['yaw_deg']:.0f} deg, "
            f"{o['unit']} (height {o['height']:.4g}), offset ({off})")
    fc = o.get("facing_check")
    if fc:
        labels = list(fc.get("labels", ("search", "turned")))
        names = {"search": "searched", "turned": "turned"}
        if labels == ["search", "turned"]:
            line += "; facing checked by a second full fit turned 180 deg: kept the "
        else:
            line += f"; facing checked by {len(labels) - 1} more full fits ({', '.join(labels[1:])}): kept the "
        line += f"{names.get(fc['kept'], fc['kept'])} {'facing' if fc['kept'] in names else 'frame'}"
        rule = fc.get("rule")
        figs = fc.get("unexplained", ()) if rule == "unexplained" else fc.get("file_scores", ())
        if rule in ("unexplained", "chamfer") and len(figs) == len(labels):
            parts = [(f"{100 * float(x):.1f}%" if rule == "unexplained" else f"{float(x):.4g}") + f" {names.get(n, n)}"
                     for x, n in zip(figs, labels)]
            what = "points unexplained" if rule == "unexplained" else "final Chamfer in file units"
            line += f" ({what}: {', '.join(parts)})"
    if q:
        line += (f"; fit quality: chamfer {q['chamfer_rel']:.4f} of the radius, {100 * q['unexplained']:.1f}% of "
                 f"points unexplained" + (f", orientation margin {q['margin']:.2f}" if np.isfinite(q["margin"]) else ""))
        if "refined_score" in q:  # infer.refine_steps: the figure above is the latent's own fit's
            line += (f" (the latent's fit; the field refinement took its Chamfer, unit-sphere units, from "
                     f"{q['latent_score']:.3g} to {q['refined_score']:.3g})")
    return line


def fit_warning(who: str, fit) -> str | None:
    """The one-line warning of a poor fit (:func:`ifmatch.orient.is_poor`), or None."""
    q = fit.quality or {}
    if not q.get("poor"):
        return None
    return (f"warning: {who} fits poorly (chamfer {q['chamfer_rel']:.3f} of the radius, "
            f"{100 * q['unexplained']:.0f}% of its points unexplained): do not trust its map; check its up axis "
            f"and facing (--up/--yaw) or whether it is a human body at all")


def dense_template_points(vertices: np.ndarray, faces: np.ndarray, n_subdiv: int) -> np.ndarray:
    """The template's vertices after ``n_subdiv`` midpoint subdivisions (a denser template for the map)."""
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    if n_subdiv <= 0:
        return v
    import trimesh

    for _ in range(n_subdiv):
        v, f = trimesh.remesh.subdivide(v, f)
    return v
