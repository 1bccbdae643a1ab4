"""The service's OpenAPI document, with what FastAPI leaves out: the streams' messages.

FastAPI documents the REST routes; the WebSocket streams (``/ws/telemetry``, ``/ws/frames``,
``/ws/bscans``, ``/ws/enable``) are no route of its document, so their messages
(:data:`~octscan.service.answers.STREAM_MESSAGES`) and the scan's final states
(:data:`octscan.states.FINAL_STATES`, as ``FinalScanState``) are added to its components here.
The console's TypeScript types are generated from this document
(``bash scripts/api_types.sh``: frontend/src/generated/api.ts).

``python -m octscan.service.openapi`` prints the document without starting a service.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from fastapi import FastAPI
from fastapi_offline import FastAPIOffline
from pydantic import TypeAdapter

from octscan.service import viewer_proxy
from octscan.service.answers import STREAM_MESSAGES
from octscan.service.headers import DOCS_ASSETS
from octscan.service.routes import _Route, auth, control, scans, streams
from octscan.service.schemas import API_VERSION
from octscan.states import FINAL_STATE_ORDER

REF_TEMPLATE = "#/components/schemas/{model}"


def extra_components() -> dict[str, Any]:
    """The schemas the routes do not bring: the streams' messages and ``FinalScanState``."""
    out: dict[str, Any] = {}
    for name, message in STREAM_MESSAGES.items():
        schema = TypeAdapter(message).json_schema(ref_template=REF_TEMPLATE, mode="validation")
        out.update(schema.pop("$defs", {}))
        schema["title"] = name
        out[name] = schema
    out["FinalScanState"] = {
        "title": "FinalScanState",
        "type": "string",
        "enum": [state.value for state in FINAL_STATE_ORDER],
        "description": "A scan's final states: it ends in one of them and stays there "
        "(octscan.states.FINAL_STATES).",
    }
    return out


def install(app: FastAPI) -> None:
    """Make ``app.openapi()`` (and ``/openapi.json``) the document with :func:`extra_components`."""
    plain = app.openapi

    def openapi() -> dict[str, Any]:
        document = plain()
        schemas = document.setdefault("components", {}).setdefault("schemas", {})
        if "FinalScanState" not in schemas:
            for name, schema in extra_components().items():
                schemas.setdefault(name, schema)
        return document

    app.openapi = openapi  # type: ignore[method-assign]


def api_app() -> FastAPI:
    """The routes alone, with their OpenAPI document (:func:`install`).

    :func:`octscan.service.app.create_app` builds the service on it; :func:`document` is its
    document.
    """
    # /docs and /redoc with their scripts served here, not from a public CDN (fastapi-offline).
    app = FastAPIOffline(title="octscan", version=API_VERSION, static_url=DOCS_ASSETS)
    app.router.route_class = _Route
    for router in (auth.router, control.router, scans.router, streams.router, viewer_proxy.router):
        app.include_router(router)
    install(app)
    return app


def document() -> dict[str, Any]:
    """The service's OpenAPI document, from its routes alone (no runtime, no server)."""
    return api_app().openapi()


def main() -> int:
    json.dump(document(), sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
