"""The service's routers, one per concern, each included by ``create_app`` (app.py).

- :mod:`.auth`: login, logout, whoami, the control lease;
- :mod:`.control`: status, config, E-stop, faults, streams, events, the path, the scan's
  start, pause, resume and abort;
- :mod:`.scans`: the scans and their files (recording, report, along-path image), the 3D
  viewer's URL;
- :mod:`.streams`: the WebSockets (``/ws/enable``, ``/ws/telemetry``, ``/ws/frames``,
  ``/ws/bscans``).

Every router's routes are :class:`_Route` instances (their JSON bodies parsed with the garbage
collector paused); this package holds it so that the routers need not import the app.
"""

from __future__ import annotations

import gc
import json
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import Request, Response
from fastapi.routing import APIRoute

from octscan.service.schemas import ScanSummary
from octscan.service.web import ScanInfo


class _Request(Request):
    """A request whose JSON body is parsed with the garbage collector paused.

    A large body (a path of 100 000 points: 200 000 small objects) would otherwise trigger full
    collections over the service's whole heap while it is parsed: 300 ms and more on the
    running service, against 17 ms without (bench/bench_bad_input.py). Parsing makes no cycles,
    so nothing is left for the collector to find.
    """

    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            enabled = gc.isenabled()
            gc.disable()
            try:
                self._json = json.loads(body)
            finally:
                if enabled:
                    gc.enable()
        return self._json


class _Route(APIRoute):
    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route_handler(request: Request) -> Response:
            return await handler(_Request(request.scope, request.receive))

        return route_handler


def answers(model: Any) -> dict[str, Any]:
    """A route's keywords documenting its 200 answer as ``model`` without re-validating it.

    For the handlers that pass on a dict as the controller made it: the OpenAPI document (and
    the console's types generated from it) say what it holds, the JSON stays as it was
    (tests/service/test_api_types.py checks live answers against ``model``).
    """
    return {"response_model": None,
            "responses": {200: {"model": model, "description": "Successful Response"}}}  # fmt: skip


def _summary(scan: ScanInfo) -> ScanSummary:
    return ScanSummary(**scan.summary())
