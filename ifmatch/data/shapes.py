"""Body-shape (phenotype) families for the anny bodies of :mod:`ifmatch.data.humans`.

anny's body shape is six phenotype values in [0, 1] (``gender``, ``age``, ``muscle``, ``weight``,
``height``, ``proportions``; 0 = female ... 1 = male for gender). Three families, matching the pose families
of :mod:`ifmatch.data.pose_templates`:

``classic``
    ifmatch 0.1: anny's WHO-calibrated prior (``SimpleShapeDistribution``) with a morphological age uniform
    in 18-75 years. Kept byte for byte.
``wide``
    The default training family: half the bodies from the same prior with ages 18-80, half with every
    phenotype uniform over its whole [0, 1] range (gender too; the age phenotype from a morphological age
    uniform in 18-80), so that the extremes of weight, muscle, height and proportions are sampled, not only
    the prior's bulk. Bodies in the held-out block grown by :data:`HELD_OUT_MARGIN` are redrawn.
``open_world``
    The open-world benchmark's shapes: weight and muscle inside the held-out block :data:`HELD_OUT_SHAPE`
    (heavy and muscular bodies), the other phenotypes uniform (age 18-80). The ``wide`` family never comes
    within :data:`HELD_OUT_MARGIN` of this block, so these shapes are held out by construction.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np
import torch

from ifmatch.data.rng import as_generator
from ifmatch.errors import InputError

__all__ = [
    "ADULT_AGE_RANGE",
    "WIDE_AGE_RANGE",
    "HELD_OUT_SHAPE",
    "HELD_OUT_MARGIN",
    "SHAPE_FAMILIES",
    "in_held_out_shape",
    "sample_phenotypes",
    "sample_shapes",
]

ADULT_AGE_RANGE = (18.0, 75.0)  # morphological age (years) of the classic adult prior
WIDE_AGE_RANGE = (18.0, 80.0)  # of the wide and open-world families
WIDE_UNIFORM_FRACTION = 0.5  # share of wide bodies with every phenotype uniform in [0, 1]
# The held-out block of phenotype space (the open-world shapes); the wide family keeps HELD_OUT_MARGIN away.
HELD_OUT_SHAPE: dict[str, tuple[float, float]] = {"weight": (0.65, 0.90), "muscle": (0.65, 0.90)}
HELD_OUT_MARGIN = 0.05


def in_held_out_shape(phenotypes: Mapping[str, Any], margin: float = 0.0) -> np.ndarray:
    """Whether bodies lie in the held-out block (grown by ``margin`` on every side).

    Parameters
    ----------
    phenotypes : label -> (n,) values (or scalars)
    margin : widening of every interval of :data:`HELD_OUT_SHAPE`

    Returns
    -------
    (n,) bool
    """
    inside = None
    for label, (lo, hi) in HELD_OUT_SHAPE.items():
        v = np.asarray(phenotypes[label], dtype=np.float64)
        ok = (v >= lo - margin) & (v <= hi + margin)
        inside = ok if inside is None else inside & ok
    return np.atleast_1d(inside)


def _distribution(model: Any, age_range: tuple[float, float]) -> Any:
    from anny.shape_distribution import SimpleShapeDistribution

    lo, hi = (torch.tensor(a, dtype=model.dtype) for a in age_range)
    return SimpleShapeDistribution(model, morphological_age_distribution=torch.distributions.Uniform(lo, hi))


def _as_columns(model: Any, ph: Mapping[str, torch.Tensor]) -> np.ndarray:
    return np.stack([ph[k].detach().double().cpu().numpy() for k in model.phenotype_labels], axis=1)


def _prior(model: Any, n: int, rng: np.random.Generator, age_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """``n`` draws of anny's prior: (n, 6) phenotypes (model order, clipped to [0, 1]) and (n,) ages."""
    dist = _distribution(model, age_range)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(rng.integers(0, 2**63 - 1)))
        age, ph = dist.sample(n)
    return np.clip(_as_columns(model, ph), 0.0, 1.0), age.detach().double().cpu().numpy()


def _uniform(model: Any, n: int, rng: np.random.Generator, fixed: Mapping[str, tuple[float, float]] | None = None,
             ) -> tuple[np.ndarray, np.ndarray]:
    """``n`` bodies with every phenotype uniform in [0, 1] (or in ``fixed[label]``), age from 18-80 years."""
    mapping = _distribution(model, WIDE_AGE_RANGE).morphological_age_mapping
    years = rng.uniform(*WIDE_AGE_RANGE, size=n)
    cols = []
    for label in model.phenotype_labels:
        if label == "age":
            with torch.no_grad():
                a = mapping.morphological_to_anny_age(torch.as_tensor(years, dtype=model.dtype))
            cols.append(a.double().numpy())
        else:
            lo, hi = (fixed or {}).get(label, (0.0, 1.0))
            cols.append(rng.uniform(lo, hi, size=n))
    return np.clip(np.stack(cols, axis=1), 0.0, 1.0), years


def sample_phenotypes(model: Any, n: int, rng: np.random.Generator | int) -> tuple[np.ndarray, np.ndarray]:
    """Classic adult phenotypes from anny's calibrated prior (morphological age 18-75).

    Parameters
    ----------
    model : anny model
    n : number of bodies
    rng : generator or seed (a torch seed is drawn from it; torch's global RNG state is left untouched)

    Returns
    -------
    phenotypes : (n, 6) float64, columns in ``model.phenotype_labels`` order, values in [0, 1]
    morphological_age : (n,) float64 years
    """
    return _prior(model, n, as_generator(rng), ADULT_AGE_RANGE)


def _wide(model: Any, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    phs, ages, have = [], [], 0
    for _ in range(100):
        uniform = rng.random(n) < WIDE_UNIFORM_FRACTION
        ph_p, age_p = _prior(model, n, rng, WIDE_AGE_RANGE)
        ph_u, age_u = _uniform(model, n, rng)
        ph = np.where(uniform[:, None], ph_u, ph_p)
        age = np.where(uniform, age_u, age_p)
        keep = ~in_held_out_shape(dict(zip(model.phenotype_labels, ph.T)), HELD_OUT_MARGIN)
        phs.append(ph[keep])
        ages.append(age[keep])
        have += int(keep.sum())
        if have >= n:
            return np.concatenate(phs)[:n], np.concatenate(ages)[:n]
    raise InputError("wide shape family: could not draw bodies outside the held-out block")  # pragma: no cover


def _open_world(model: Any, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return _uniform(model, n, rng, fixed=HELD_OUT_SHAPE)


SHAPE_FAMILIES: dict[str, Callable[[Any, int, np.random.Generator], tuple[np.ndarray, np.ndarray]]] = {
    "classic": lambda model, n, rng: _prior(model, n, rng, ADULT_AGE_RANGE),
    "wide": _wide,
    "open_world": _open_world,
}

SHAPE_FAMILY_NOTES: dict[str, str] = {
    "classic": "anny SimpleShapeDistribution (WHO-calibrated), morphological age uniform 18-75",
    "wide": f"{WIDE_UNIFORM_FRACTION:g} anny SimpleShapeDistribution with age 18-80, "
            f"{1 - WIDE_UNIFORM_FRACTION:g} every phenotype uniform in [0, 1] (age 18-80 years); "
            f"held-out block {HELD_OUT_SHAPE} grown by {HELD_OUT_MARGIN} excluded",
    "open_world": f"weight and muscle uniform in the held-out block {HELD_OUT_SHAPE}, the other phenotypes "
                  "uniform in [0, 1], morphological age uniform 18-80",
}


def sample_shapes(model: Any, n: int, rng: np.random.Generator | int, family: str = "classic",
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``n`` phenotypes of a shape family: ((n, 6) in ``model.phenotype_labels`` order, (n,) ages in years)."""
    if family not in SHAPE_FAMILIES:
        raise InputError(f"unknown shape family {family!r}; choose from {', '.join(SHAPE_FAMILIES)}")
    return SHAPE_FAMILIES[family](model, int(n), as_generator(rng))
