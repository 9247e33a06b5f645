"""bimodal._arrays.unique: np.unique's values and order, by sorting."""

from __future__ import annotations

import numpy as np
import pytest

from bimodal._arrays import unique


@pytest.mark.parametrize("seed", range(5))
def test_unique_is_np_unique(seed):
    rng = np.random.default_rng(seed)
    for a in (rng.integers(-50, 50, 1000), rng.integers(0, 2**62, 500), rng.random(300).round(1),
              np.where(rng.random(200) < 0.2, np.nan, rng.integers(0, 5, 200).astype(float)),
              rng.integers(0, 9, (20, 30)), np.zeros(0, dtype=np.int64), np.array(["b", "a", "b"])):
        got, want = unique(a), np.unique(a)
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)


def test_dot_is_the_inner_product_as_a_float():
    from bimodal._arrays import dot

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=39_000), rng.normal(size=39_000)
    got = dot(a, b)
    assert type(got) is float and got == pytest.approx(float(a @ b), rel=1e-12, abs=1e-9)
    assert dot(np.zeros(0), np.zeros(0)) == 0.0
    assert dot(np.array([1.0, 2.0]), np.array([3.0, 4.0])) == 11.0
