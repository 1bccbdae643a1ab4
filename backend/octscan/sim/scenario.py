"""Deprecated home of :func:`build_scenario`: import it from :mod:`octscan.scan.scenario`.

Kept for one release so that users' scripts keep working; nothing in octscan imports it.
"""

from octscan.scan.scenario import Scenario as Scenario
from octscan.scan.scenario import build_scenario as build_scenario
