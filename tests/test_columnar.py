"""bimodal.columnar: Parquet tables from numpy columns, read back bit for bit."""

from __future__ import annotations

import builtins

import numpy as np
import pytest

from bimodal import columnar
from bimodal.errors import InputError


def test_columns_and_list_columns_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    x = rng.random(1000) * 1e3
    x[::7] = 0.0
    indptr = np.array([0, 2, 3, 7])
    values = np.array([5, 9, 1, 4, 4, 0, 2**40])
    p = columnar.write_table(tmp_path / "t.parquet", {
        "x": x, "flag": x > 500, "name": np.array(["a", "bb"] * 500), "n": np.arange(1000),
    })
    q = columnar.write_table(tmp_path / "l.parquet", {"k": np.arange(3), "lst": columnar.list_column(indptr, values)})
    t = columnar.read_table(p, ("x", "flag", "n"))
    assert t["x"].tobytes() == x.tobytes()  # every bit
    np.testing.assert_array_equal(t["flag"], x > 500)
    np.testing.assert_array_equal(t["n"], np.arange(1000))
    ip, v = columnar.read_table(q, ("lst",))["lst"]
    np.testing.assert_array_equal(ip, indptr)
    np.testing.assert_array_equal(v, values)


def test_a_file_that_is_not_parquet_or_lacks_a_column_is_named(tmp_path):
    bad = tmp_path / "bad.parquet"
    bad.write_text("not parquet")
    with pytest.raises(InputError, match=r"bad\.parquet: cannot read the plan's Parquet table"):
        columnar.read_table(bad, ("x",))
    good = columnar.write_table(tmp_path / "g.parquet", {"x": np.zeros(3)})
    with pytest.raises(InputError, match=r"g\.parquet: cannot read"):
        columnar.read_table(good, ("y",))


def test_without_pyarrow_the_extra_is_named(monkeypatch):
    real = builtins.__import__

    def no_pyarrow(name, *args, **kwargs):
        if name.startswith("pyarrow"):
            raise ImportError("No module named 'pyarrow'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    with pytest.raises(InputError, match=r"pip install 'bimodal\[parquet\]'") as err:
        columnar.require_pyarrow()
    assert err.value.parameter == "format"
