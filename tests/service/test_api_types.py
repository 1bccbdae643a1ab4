"""The console's TypeScript types across the wire (docs/console.md, "Types across the wire").

- frontend/src/generated/api.ts is what openapi-typescript makes of the service's OpenAPI
  document now (``bash scripts/api_types.sh --check``: regenerated into a temporary directory
  and compared): a schema changed without regenerating fails here;
- the scan's state names come from one enum (octscan.states) into the document, the generated
  file and the Python client;
- the live service's answers and stream messages (REST, /ws/telemetry, /ws/frames, /ws/bscans,
  /ws/enable) fit the document's schemas, so the types say what really comes.

No network: openapi-typescript runs from frontend/node_modules (scripts/console.sh installs it).
"""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import jsonschema_rs
import pytest

from octscan import client as python_client
from octscan.service.openapi import document
from octscan.states import FINAL_STATES, ScanState

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "api_types.sh"
GENERATED = ROOT / "frontend" / "src" / "generated" / "api.ts"
POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


def _generate(check: bool, target: Path | None = None) -> subprocess.CompletedProcess[str]:
    if not (ROOT / "frontend" / "node_modules" / ".bin" / "openapi-typescript").exists():
        pytest.fail("openapi-typescript is not in frontend/node_modules: bash scripts/console.sh")
    env = {**os.environ, "PYTHON": sys.executable}
    if target is not None:
        env["API_TYPES_TARGET"] = str(target)
    args = ["bash", str(SCRIPT)] + (["--check"] if check else [])
    return subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)


def test_the_committed_types_are_the_ones_the_schemas_make():
    done = _generate(check=True)
    assert done.returncode == 0, done.stderr


def test_the_check_fails_on_types_that_drifted(tmp_path):
    # The committed file with one field of the telemetry gone: what a schema change without
    # regenerating looks like from the other side.
    drifted = tmp_path / "api.ts"
    text = GENERATED.read_text()
    assert "            why_still?: string | null;\n" in text
    drifted.write_text(text.replace("            why_still?: string | null;\n", "", 1))
    done = _generate(check=True, target=drifted)
    assert done.returncode == 1
    assert "differs from the service's schemas" in done.stderr and "why_still" in done.stderr


def test_the_state_names_have_one_source():
    schemas = document()["components"]["schemas"]
    assert schemas["ScanState"]["enum"] == [s.value for s in ScanState]
    finals = [s.value for s in ScanState if s in FINAL_STATES]
    assert schemas["FinalScanState"]["enum"] == finals
    assert list(python_client.FINAL_STATES) == finals
    text = GENERATED.read_text()
    states = [s.value for s in ScanState]
    assert f"scanStateValues: {_array_type('ScanState')} = {_ts(states)};" in text
    assert f"finalScanStateValues: {_array_type('FinalScanState')} = {_ts(finals)};" in text
    # The console spells no state list of its own: it imports them from the generated file.
    sources = ROOT / "frontend" / "src"
    for path in sources.glob("*.ts"):
        code = path.read_text()
        assert not re.search(r'\[\s*"done",\s*"aborted"', code), path.name
        assert not re.search(r'"starting",\s*"positioning"', code), path.name


def _ts(values: list[str]) -> str:
    return json.dumps(values, separators=(", ", ": "))


def _array_type(component: str) -> str:
    return f'ReadonlyArray<FlattenedDeepRequired<components>["schemas"]["{component}"]>'


def test_every_reference_of_the_document_resolves():
    doc = document()
    schemas = doc["components"]["schemas"]
    refs = set(re.findall(r'"\$ref": "#/components/schemas/([^"]+)"', json.dumps(doc)))
    assert refs and refs <= set(schemas), refs - set(schemas)


class Wire:
    """The document's schemas as validators: ``fits(name, value)`` raises on a mismatch."""

    def __init__(self) -> None:
        self.components = document()["components"]
        self.validators: dict[str, Any] = {}

    def fits(self, ref: str | dict[str, Any], value: Any) -> None:
        schema = {"$ref": f"#/components/schemas/{ref}"} if isinstance(ref, str) else ref
        key = json.dumps(schema, sort_keys=True)
        if key not in self.validators:
            self.validators[key] = jsonschema_rs.Draft202012Validator(
                {**schema, "components": self.components}
            )
        validator = self.validators[key]
        errors = [f"{e.instance_path}: {e.message}" for e in validator.iter_errors(value)]
        assert not errors, f"{ref}: {errors[:5]} in {json.dumps(value)[:600]}"

    def answer(self, path: str, method: str) -> dict[str, Any]:
        """The schema of the 200 answer of ``method path``."""
        operation = document()["paths"][path][method]
        return dict(operation["responses"]["200"]["content"]["application/json"]["schema"])


def _header(message: bytes) -> dict[str, Any]:
    (n,) = struct.unpack("<I", message[:4])
    return dict(json.loads(message[4 : 4 + n]))


def test_live_answers_and_stream_messages_fit_the_schemas(service, until):
    client = service["client"]
    wire = Wire()

    def get(path: str, method: str = "get", url: str | None = None, **kwargs: Any) -> Any:
        response = client.request(method.upper(), url or path, **kwargs)
        assert response.status_code == 200, (path, response.text)
        wire.fits(wire.answer(path, method), response.json())
        return response.json()

    status = get("/api/status")
    assert status["telemetry"]["mode"] == "idle"
    get("/api/whoami")
    get("/api/lease")
    get("/api/lease", "post", json={"takeover": False})
    get("/api/viewer")
    get("/api/events")
    streams = until(lambda: (s := get("/api/streams")) and "camera/frame" in s and s)
    assert streams["camera/frame"]["received"] > 0
    get("/api/path/check", "post", json={"image_points": POLYLINE})
    get("/api/path", "post", json={"image_points": POLYLINE})
    with client.websocket_connect("/ws/enable") as ws:
        ws.send_text("1")
        wire.fits("EnableReply", ws.receive_text())
    with client.websocket_connect("/ws/frames") as ws:
        wire.fits("FrameHeader", _header(ws.receive_bytes()))
    with client.websocket_connect("/ws/bscans") as ws:
        wire.fits("BScanHeader", _header(ws.receive_bytes()))

    scan = get("/api/scan/start", "post")
    modes: set[str] = set()
    with client.websocket_connect("/ws/telemetry") as ws:
        deadline = time.monotonic() + 60
        while "tracking" not in modes and time.monotonic() < deadline:
            message = json.loads(ws.receive_text())
            wire.fits("Telemetry", message)
            modes.add(message["mode"])
        assert "tracking" in modes, modes
        assert message["scan_id"] == scan["id"] and "t_x_mm" in message
    with client.websocket_connect("/ws/frames") as ws:
        header = until(lambda: (h := _header(ws.receive_bytes()))["overlay"]
                       and h["overlay"]["k"] is not None and h)  # fmt: skip
        wire.fits("FrameHeader", header)
    get("/api/scans/{scan_id}", url=f"/api/scans/{scan['id']}")
    get("/api/scans")
    stopped = get("/api/estop", "post")
    assert stopped["scan"] is None or stopped["scan"]["id"] == scan["id"]
    service["wait"](client, scan["id"], files=False)
    status = until(lambda: (s := get("/api/status"))["telemetry"]["mode"] == "idle" and s)
    assert status["telemetry"]["scan_state"] in {s.value for s in FINAL_STATES}
    get("/api/estop/reset", "post")
    get("/api/fault/ack", "post")
