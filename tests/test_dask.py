"""The Dask client of the runners' ``scheduler`` parameter (bimodal._dask)."""

from __future__ import annotations

import sys

import pytest

from bimodal._dask import client_for, connect
from bimodal.errors import InputError

distributed = pytest.importorskip("distributed")


def test_without_dask_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import fails
    with pytest.raises(InputError, match=r"^scheduler: needs Dask: pip install 'bimodal\[dask\]'") as err:
        connect("tcp://127.0.0.1:1")
    assert err.value.parameter == "scheduler"


def test_an_address_that_cannot_be_a_scheduler_is_one_line():
    with pytest.raises(InputError, match=r"^scheduler: cannot connect to Dask at 'nope://x'") as err:
        connect("nope://x")
    assert err.value.parameter == "scheduler"


def test_a_users_client_is_left_open_and_ours_is_closed():
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster) as users:
            with client_for(users) as c:
                assert c is users
            assert users.status == "running"
        with client_for(cluster.scheduler_address) as ours:
            assert ours.submit(sum, [1, 2]).result() == 3
        assert ours.status == "closed"
