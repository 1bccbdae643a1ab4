"""The scans: summaries, metrics, files (recording, report, along-path image); the 3D view.

Where the 3D view (viser) is served is here too: ``GET /api/viewer``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response
from fastapi.responses import FileResponse

from octscan.service.answers import ViewerUrl
from octscan.service.deps import RuntimeDep, Viewer
from octscan.service.routes import _Route, _summary, answers
from octscan.service.schemas import ScanSummary
from octscan.service.web import WebRuntime

router = APIRouter(route_class=_Route)

FILES_WAIT_S = 30.0
"""How long a download of an ended scan's file waits for the recording to be closed."""


def _file(runtime: WebRuntime, scan_id: str, *parts: str) -> Path:
    # An ended scan's recording is closed and its files written just after its end is said:
    # wait for that (a moment) rather than serve half a file.
    scan = runtime.wait_files(scan_id, FILES_WAIT_S)
    if scan is None:
        raise HTTPException(503, f"scan {scan_id}'s files are still being written")
    path = scan.directory.joinpath(*parts)
    if not path.is_file():
        raise HTTPException(404, f"scan {scan_id} has no {'/'.join(parts)} (yet)")
    return path


@router.get("/api/scans", response_model=list[ScanSummary])
def scans(runtime: RuntimeDep, _: Viewer) -> list[ScanSummary]:
    return [_summary(s) for s in runtime.scans()]


@router.get("/api/scans/{scan_id}", response_model=ScanSummary)
def scan(runtime: RuntimeDep, scan_id: str, _: Viewer) -> ScanSummary:
    return _summary(runtime.scan(scan_id))


@router.get("/api/scans/{scan_id}/metrics")
def metrics(runtime: RuntimeDep, scan_id: str, _: Viewer) -> dict[str, Any]:
    s = runtime.scan(scan_id)
    if s.metrics is None:
        raise HTTPException(409, f"scan {scan_id} has no metrics yet (state {s.state.value})")
    return s.metrics


@router.get("/api/scans/{scan_id}/recording")
def recording(runtime: RuntimeDep, scan_id: str, _: Viewer) -> FileResponse:
    return FileResponse(_file(runtime, scan_id, "scan.mcap"),
                        media_type="application/octet-stream",
                        filename=f"octscan-{scan_id}.mcap")  # fmt: skip


@router.get("/api/scans/{scan_id}/along_path.png")
def along_path(runtime: RuntimeDep, scan_id: str, _: Viewer, raw: bool = False) -> Response:
    """The along-path OCT image of the scan so far (flattened: depth below the surface).

    204 while the scan has no tracking B-scan yet (the console polls it as the scan goes). An
    ended scan's is its report's figure; ``raw=true`` asks for the flattened image itself, as
    the running scan's. Its scale comes in headers: ``x-s-start-mm`` (the first column's arc
    length along the path), ``x-spacing-mm`` (one column), ``x-depth-pixel-mm`` (one row).
    """
    found = runtime.along_path_png(scan_id, raw=raw)
    if found is None:
        return Response(status_code=204, headers={"cache-control": "no-store"})
    png, scale = found
    headers = {"cache-control": "no-store"}
    headers |= {"x-" + key.replace("_", "-"): repr(value) for key, value in scale.items()}
    return Response(png, media_type="image/png", headers=headers)


@router.get("/api/scans/{scan_id}/report")
def report(runtime: RuntimeDep, scan_id: str, _: Viewer) -> dict[str, Any]:
    return dict(json.loads(_file(runtime, scan_id, "report", "report.json").read_text()))


@router.get("/api/scans/{scan_id}/report/{name}")
def report_file(runtime: RuntimeDep, scan_id: str, name: str, _: Viewer) -> FileResponse:
    if "/" in name or name.startswith("."):
        raise HTTPException(404, "no such report file")
    return FileResponse(_file(runtime, scan_id, "report", name))


@router.get("/api/viewer", **answers(ViewerUrl))
def viewer_url_of(request: Request, _: Viewer) -> dict[str, str | None]:
    """Where the 3D view (viser) is served, or null without one.

    ``/viewer/`` of this service, behind its token and Origin checks
    (:mod:`octscan.service.viewer_proxy`).
    """
    if not request.app.state.viser_upstream:
        return {"url": None}
    return {"url": f"{str(request.base_url).rstrip('/')}/viewer/"}
