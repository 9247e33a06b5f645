"""bimodal: congestion-aware truck and drone parcel delivery planning."""

from __future__ import annotations

__version__ = "0.1.0"
