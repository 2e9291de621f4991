"""rng.py: the one seed -> generator helper of the data modules."""

import numpy as np
import pytest

from ifmatch.data.rng import as_generator, check_seed
from ifmatch.errors import InputError


def test_generators_pass_through_and_seeds_are_reproducible():
    g = np.random.default_rng(5)
    assert as_generator(g) is g
    assert as_generator(7).random() == np.random.default_rng(7).random()
    assert as_generator(np.int64(7)).random() == np.random.default_rng(7).random()
    assert check_seed(np.uint8(3)) == 3 and type(check_seed(np.uint8(3))) is int


@pytest.mark.parametrize("bad", [None, -1, True, 1.0, "3", [1]])
def test_everything_else_is_a_one_line_error(bad):
    with pytest.raises(InputError) as ei:
        as_generator(bad)
    assert "\n" not in str(ei.value) and "non-negative integer" in str(ei.value)


def test_every_data_module_uses_it():
    from ifmatch.data import corrupt, depth_scan, humans, poses, rng, sampling

    for mod in (corrupt, depth_scan, humans, poses, sampling):
        assert mod.as_generator is rng.as_generator, mod.__name__
    assert not hasattr(corrupt, "_as_rng")
