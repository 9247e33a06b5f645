"""Array helpers for the hot paths of reading, building and planning: what numpy does slowly.

``np.unique`` without ``return_inverse`` hashes in numpy >= 2.3; on this machine (numpy
2.4) that takes 5.7 s for 2,000,000 distinct int64 (``np.arange``) and 6.9 s for random
node-pair keys, against 0.07 s for a sort and a mask (same values, same order). A 1M-link
network meets it when its graph is built (``RoadNetwork`` node check, the trucks' CSR rows).
"""

from __future__ import annotations

import numpy as np

__all__ = ["unique", "dot"]


def dot(a: np.ndarray, b: np.ndarray) -> float:
    """``a'b`` of two vectors; long ones without BLAS: OpenBLAS's threads for a long ``a @ b``
    keep spinning after it and take the other core (``a @ b`` of 39,000 numbers measured 21 ms
    on a loaded machine, ``einsum`` 0.02 ms). Short ones (one thread in OpenBLAS) by ``@``:
    0.9 against 2.2 us for Sioux Falls' 76 edges."""
    if np.size(a) < 8192:
        return float(a @ b)
    return float(np.einsum("i,i->", a, b))


def unique(a) -> np.ndarray:
    """The sorted distinct values of ``a`` (flattened), as ``np.unique(a)``, by sorting."""
    s = np.sort(np.asarray(a).ravel())
    if s.size == 0:
        return s
    keep = np.empty(s.size, dtype=bool)
    keep[0] = True
    if s.dtype.kind == "f":  # NaNs sort last; np.unique keeps one
        np.not_equal(s[1:], s[:-1], out=keep[1:])
        nan = np.isnan(s)
        if nan.any():
            keep[np.flatnonzero(nan)[1:]] = False
    else:
        np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]
