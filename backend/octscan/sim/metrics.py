"""Deprecated home of :func:`scan_metrics`: import it from :mod:`octscan.scan.metrics`.

Kept for one release so that users' scripts keep working; nothing in octscan imports it.
"""

from octscan.scan.metrics import scan_metrics as scan_metrics
