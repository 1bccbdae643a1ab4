"""Fixtures of the security tests: the service on a real-time twin (tests/twin_service.py)."""

from twin_service import scan_end, service, twin_service, until  # noqa: F401  (fixtures)
