"""Reproduce the paper: Tables III and IV, its qualitative claims, and its figures.

:func:`reproduce` is ``bimodal reproduce [--out DIR]``. It is three separate steps:

1. :func:`run_studies` (:mod:`.studies`) solves the paper's two studies (SPEC section 7)
   with a latency model (by default the package's own SUMO calibration): the example
   network (Table III) and Sioux Falls (Table IV) under both edge-length readings, each
   over a gamma sweep that contains the tables' gammas 0, 1/2 and 1, without and with
   drones.
2. :func:`compare_tables` puts every table cell next to the paper's value and
   :func:`evaluate_claims` decides each of the paper's qualitative claims from the plans'
   metrics and tables alone (:mod:`.claims`; pure functions: a test can feed them
   doctored plans).
3. :func:`write_reproduction` (:mod:`.documents`) writes ``reproduction.json``,
   ``table3.csv``, ``table4.csv`` (and ``table4_length_column.csv``), ``report.md`` and the
   figures (:mod:`.figures`) into a staging folder next to DIR that then replaces DIR
   (:func:`bimodal.fileio.atomic_directory`), so that a failed run leaves DIR as it was.

:mod:`.pipeline` runs the three in order.
"""

from __future__ import annotations

from .claims import MONOTONE_RTOL, Claim, TableCell, compare_tables, evaluate_claims, failure_detail
from .documents import Reproduction, readme_section, summary_text, write_docs, write_reproduction
from .figures import FIGURE_SIZES_PX
from .pipeline import reproduce
from .studies import (
    PAPER_TABLE_III,
    PAPER_TABLE_IV,
    STUDIES,
    TABLE_GAMMAS,
    Study,
    StudyResult,
    run_studies,
    sweep_gammas,
)

__all__ = [
    "PAPER_TABLE_III",
    "PAPER_TABLE_IV",
    "TABLE_GAMMAS",
    "MONOTONE_RTOL",
    "STUDIES",
    "Study",
    "StudyResult",
    "TableCell",
    "Claim",
    "Reproduction",
    "run_studies",
    "compare_tables",
    "evaluate_claims",
    "write_reproduction",
    "reproduce",
    "FIGURE_SIZES_PX",
    "readme_section",
    "failure_detail",
    "write_docs",
    "sweep_gammas",
    "summary_text",
]
