"""The inlined arctan of the friction terms against the C library's (numpy's arctan calls it)."""
import numpy as np
from numba import njit

from model.equations import arctan


@njit(cache=False)
def _all(xs):
    out = np.empty_like(xs)
    for i in range(xs.size):
        out[i] = arctan(xs[i])
    return out


def test_arctan_is_within_one_ulp_of_the_c_librarys_everywhere():
    rng = np.random.default_rng(7)
    spread = np.sign(rng.uniform(-1, 1, 200_000)) * 10.0 ** rng.uniform(-8, 8, 200_000)
    friction = rng.uniform(-40.0, 40.0, 200_000)      # eps * speed in the paper's friction terms
    edges = np.array([0.66, np.nextafter(0.66, 1), 2.414213562373095, np.nextafter(2.414213562373095, 3), 1.0])
    for xs in (spread, friction, np.concatenate([edges, -edges])):
        ref = np.arctan(xs)
        assert np.max(np.abs(_all(xs) - ref) / np.spacing(np.abs(ref))) <= 1.0
    special = np.array([0.0, -0.0, np.inf, -np.inf, 1e300, -1e-300])
    np.testing.assert_array_equal(_all(special), np.arctan(special))
    assert np.isnan(_all(np.array([np.nan]))[0])
