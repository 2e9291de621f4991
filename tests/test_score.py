"""One method on one pair: what a method may return (maps, outlier masks, timings, extra per-pair fields)."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import trimesh

from ifmatch.data.io import Shape
from ifmatch.errors import InputError
from ifmatch.eval.score import call_method, outlier_flag_counts, precision_recall, row_extras

M = trimesh.creation.icosphere(1)
SRC = Shape(vertices=np.asarray(M.vertices), faces=np.asarray(M.faces), normals=None, name="s")


@dataclass
class Quality:
    chamfer: float
    outliers: float


class Result:
    def __init__(self, p2p, **kw):
        self.p2p_src_to_tgt = p2p
        self.__dict__.update(kw)


def test_row_extras_flatten_numbers_mappings_and_dataclasses():
    r = Result(None, quality_source=Quality(0.1, 0.2), quality_target=np.array([0.3]),
               extras={"steps": np.int64(5), "tag": "a", "error_x100": 1.0, "array": np.zeros(3), "sub": {"x": 1}})
    assert row_extras(r) == {"quality_source_chamfer": 0.1, "quality_source_outliers": 0.2, "quality_target": 0.3,
                             "steps": 5, "tag": "a", "extra_error_x100": 1.0, "sub_x": 1}
    assert row_extras(Result(None)) == {}
    assert row_extras(Result(None), {"quality_source": 0.5, "map": 1.0}) == {"quality_source": 0.5}


def test_call_method_unpacks_results_and_timings():
    ident = np.arange(SRC.n_vertices)
    p2p, outlier, t, extras = call_method(lambda s, t: ident, SRC, SRC)
    assert (p2p == ident).all() and outlier is None and t is None and extras == {}

    class Matcher:
        def match(self, s, t):
            return Result(ident, outlier=np.zeros(len(ident), bool), quality_target=0.1), {"map": 1.0,
                                                                                          "quality_source": 0.2}

    p2p, outlier, t, extras = call_method(Matcher(), SRC, SRC)
    assert outlier.dtype == bool and t == {"map": 1.0} and extras == {"quality_source": 0.2, "quality_target": 0.1}
    for bad in (ident[:-1], ident.astype(float), ident + 1, np.full_like(ident, -2)):
        with pytest.raises(InputError):
            call_method(lambda s, t, b=bad: b, SRC, SRC)


def test_outlier_counts_and_precision_recall():
    c = outlier_flag_counts(np.array([1, 1, 0, 0], bool), np.array([-1, 3, -1, 2]))
    assert c == {"tp": 1, "fp": 1, "fn": 1, "tn": 1} and precision_recall(c) == (0.5, 0.5)
    assert all(np.isnan(precision_recall({"tp": 0, "fp": 0, "fn": 0, "tn": 4})))


def test_eval_points_score_the_fixed_vertex_subset_only():
    from ifmatch.eval.geodesics import GeodesicDistances
    from ifmatch.eval.plan import Item, Job, Truth
    from ifmatch.eval.score import eval_vertex_subset, score_pair

    n = SRC.n_vertices
    sub = eval_vertex_subset("tgt", n, 20)
    assert len(sub) == 20 == len(np.unique(sub)) and (eval_vertex_subset("tgt", n, 20) == sub).all()
    assert not (eval_vertex_subset("other", n, 20) == sub).all() and eval_vertex_subset("tgt", n, n) is None
    rng = np.random.default_rng(0)
    p2p = np.where(rng.random(n) < 0.5, np.arange(n), rng.integers(0, n, n))  # half right, half random
    geo = GeodesicDistances(SRC.vertices, SRC.faces, method="exact")
    job = Job(variant="v", k=0, src=Item("v", "s", Path("s.ply")), tgt=None, target="tgt", mode="p2w")
    truth = Truth(src_gt=np.arange(n))
    full, _ = score_pair("m", lambda s, t: p2p, job, SRC, SRC, SRC, truth, lambda: geo)
    part, _ = score_pair("m", lambda s, t: p2p, job, SRC, SRC, SRC, truth, lambda: geo, eval_points=20)
    d = np.array([geo.pair_distances(p2p[[i]], np.array([i]))[0] for i in sub]) / np.sqrt(geo.area)
    assert part["n_evaluated"] == 20 and part["coverage"] == 1.0 and full["n_evaluated"] == n
    assert part["error_x100"] == pytest.approx(100 * d.mean()) and part["error_x100"] != full["error_x100"]
