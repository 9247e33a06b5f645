"""The exception hierarchy: exit codes, parameter and values, and errors that survive pickling."""

from __future__ import annotations

import pickle

import pytest

from bimodal import errors as E
from bimodal.paths import PathLimitError


@pytest.mark.parametrize("cls, code", [(E.BimodalError, 1), (E.InputError, 2), (E.LatencyModelError, 2),
                                       (E.DataError, 3), (E.InfeasibleError, 4), (E.SolverError, 5),
                                       (E.SumoError, 6), (E.CalibrationCacheError, 7)])
def test_exit_codes_and_fields(cls, code):
    err = cls("budget_usd_h is 1, expected more", parameter="budget_usd_h", needed=5.0)
    assert err.exit_code == code and isinstance(err, E.BimodalError)
    assert err.parameter == "budget_usd_h" and err.values == {"needed": 5.0}
    assert str(err) == "budget_usd_h is 1, expected more"


@pytest.mark.parametrize("err", [
    E.InputError("cache_dir: /x is a file", parameter="cache_dir", value="/x"),
    E.InfeasibleError("infeasible", parameter="hubs", nodes=[2, 3]),
    E.SolverError("failed"),
    PathLimitError(10, 5, 3, 8),
])
def test_errors_survive_pickling_with_their_fields(err):
    """Pool workers send errors back pickled: the CLI still needs parameter and values."""
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is type(err) and str(back) == str(err)
    assert back.parameter == err.parameter and back.values == err.values
    assert back.__dict__ == err.__dict__


def test_input_errors_are_value_errors():
    assert issubclass(E.InputError, ValueError) and not issubclass(E.InfeasibleError, ValueError)
