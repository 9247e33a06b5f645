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
