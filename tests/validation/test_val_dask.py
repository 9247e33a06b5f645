"""Seeds on Dask (an in-process cluster): the same records as local workers, stored in the cache."""

from __future__ import annotations


import pytest

from bimodal.validation import validate
from val_scenarios import stable

pytestmark = [pytest.mark.sumo, pytest.mark.slow]

SHORT = dict(warmup_min=1.0, measure_min=3.0, drain_max_min=3.0)


def test_dask_equals_local(tmp_path):
    distributed = pytest.importorskip("distributed")
    local = validate("example", gammas=[0.5], drones=True, seeds=2, workers=1, cache_dir=tmp_path / "a",
                     progress=False, **SHORT)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as lc, \
            distributed.Client(lc) as client:
        remote = validate("example", gammas=[0.5], drones=True, seeds=2, scheduler=client, cache_dir=tmp_path / "b",
                          progress=False, **SHORT)
    assert remote.n_simulated == 2
    assert stable(remote.document) == stable(local.document)
    assert len(list((tmp_path / "b").glob("validation/*/seed-*.json"))) == 2
