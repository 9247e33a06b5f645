"""bimodal.lazy_paths: paths decomposed on first use (once), or refused."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from bimodal.decomposition import decompose_flows
from bimodal.errors import InputError
from bimodal.lazy_paths import Decompose, DeferredPathFlows

from conftest import small_scenario


def _paths():
    sc = small_scenario([(0, 1), (1, 2)], n_nodes=3, demand=[0, 1, 1], m=1, truck_usd_h=0.2, budget_usd_h=10,
                        drone_km=[0, 1, 1])
    return decompose_flows(sc.network, 0, np.array([2.0, 1.0]), np.array([0.0, 1.0, 1.0]))


def test_lazy_decomposes_once_on_first_use_even_from_threads():
    calls = []
    gate = threading.Event()

    def compute():
        calls.append(1)
        gate.wait(1.0)  # hold the other threads at the lock
        return _paths()

    d = DeferredPathFlows("lazy", compute)
    assert d.mode is Decompose.LAZY and d.available and not d.decomposed
    got = []
    threads = [threading.Thread(target=lambda: got.append(d.paths.n_paths)) for _ in range(4)]
    for t in threads:
        t.start()
    gate.set()
    for t in threads:
        t.join()
    assert calls == [1] and got == [2, 2, 2, 2] and d.decomposed
    np.testing.assert_array_equal(d.edge_flow_veh_h(), [2.0, 1.0])  # the PathFlows' methods too


def test_none_refuses_naming_the_parameter():
    d = DeferredPathFlows(Decompose.NONE, lambda: pytest.fail("NONE must not decompose"))
    assert not d.available and not d.decomposed
    with pytest.raises(InputError, match=r"decompose is 'none'") as err:
        d.flow_veh_h
    assert err.value.parameter == "decompose"
    with pytest.raises(ValueError):
        DeferredPathFlows("sometimes")
