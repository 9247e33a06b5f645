"""The files the page offers for the current plan: the bytes :meth:`Plan.write` and
:func:`~bimodal.plotting.plot_plan` would write, made in memory."""

from __future__ import annotations

import csv
import io
import json

from ..results import Plan

__all__ = ["DOWNLOADS", "download_bytes", "download_name"]

#: name in the URL -> (suffix of the file name, MIME type)
DOWNLOADS = {
    "plan.json": (".json", "application/json"),
    "edges.csv": ("_edges.csv", "text/csv; charset=utf-8"),
    "plan.png": (".png", "image/png"),
}


def download_name(p: Plan, kind: str) -> str:
    return p.default_stem() + DOWNLOADS[kind][0]


def _csv(rows: list[dict]) -> bytes:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue().encode("utf-8")


def download_bytes(p: Plan, kind: str) -> bytes:
    """``plan.json``: the plan document (as ``Plan.write`` writes it, readable by ``Plan.read``);
    ``edges.csv``: the edge table (``<stem>_edges.csv``); ``plan.png``: ``plot_plan``'s figure."""
    if kind == "plan.json":
        return (json.dumps(p.to_document(), indent=1) + "\n").encode("utf-8")
    if kind == "edges.csv":
        return _csv(p.edge_table())
    if kind == "plan.png":
        from ..plotting import plot_plan

        fig = plot_plan(p).figure
        buf = io.BytesIO()
        fig.savefig(buf, format="png", bbox_inches="tight")
        return buf.getvalue()
    raise KeyError(kind)
