"""The files the page offers for the current plan: the bytes :meth:`Plan.write` and
:func:`~bimodal.plotting.plot_plan` would write, made in memory."""

from __future__ import annotations

import io
import json

from ..results import Plan

__all__ = ["DOWNLOADS", "download_bytes", "download_name", "geojson_available"]

#: name in the URL -> (suffix of the file name, MIME type)
DOWNLOADS = {
    "plan.json": (".json", "application/json"),
    "edges.csv": ("_edges.csv", "text/csv; charset=utf-8"),
    "plan.png": (".png", "image/png"),
    "plan.geojson": (".geojson", "application/geo+json"),
}


def download_name(p: Plan, kind: str) -> str:
    return p.default_stem() + DOWNLOADS[kind][0]


def geojson_available(sc) -> bool:
    """Whether plans of this scenario have a GeoJSON (:mod:`bimodal.geojson`: lon/lat
    coordinates, or planar ones with an EPSG code)."""
    try:
        from ..geojson import lonlat_of
    except ImportError:  # pragma: no cover - an install without the GeoJSON writer
        return False
    try:
        got = lonlat_of(sc)
    except ImportError:  # pyproj missing for an EPSG transform
        return False
    return got is not None and got[1] != "planar, not WGS 84"


def download_bytes(p: Plan, kind: str) -> bytes:
    """``plan.json``: the plan document (as ``Plan.write`` writes it, readable by ``Plan.read``);
    ``edges.csv``: the edge table (``<stem>_edges.csv``); ``plan.png``: ``plot_plan``'s figure;
    ``plan.geojson``: the plan as ``bimodal solve --out`` writes its GeoJSON (KeyError where
    the network cannot be placed on the earth)."""
    if kind == "plan.json":
        return p.document_text().encode("utf-8")
    if kind == "edges.csv":
        return p.edges_csv_text().encode("utf-8")
    if kind == "plan.png":
        from ..plotting import plot_plan

        fig = plot_plan(p).figure
        buf = io.BytesIO()
        fig.savefig(buf, format="png", bbox_inches="tight")
        return buf.getvalue()
    if kind == "plan.geojson":
        from ..geojson import plan_feature_collection

        doc = plan_feature_collection(p)
        if doc is None:
            raise KeyError(kind)
        return (json.dumps(doc, allow_nan=False, separators=(",", ":")) + "\n").encode("utf-8")
    raise KeyError(kind)
