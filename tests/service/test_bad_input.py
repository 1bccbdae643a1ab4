"""Bad input to the API: a clear 4xx that names the problem, nothing crashes, no state lost.

The cases of issue 7: paths empty, of one point, of 100 000 points, outside the frame, with
NaN or duplicates; malformed and deeply nested JSON; unknown fields; oversized bodies.
"""

from __future__ import annotations

import json
import time
from typing import Any

import pytest

POLYLINE = [[200.0, 300.0], [320.0, 200.0], [450.0, 280.0]]


@pytest.fixture(scope="module", autouse=True)
def a_path_is_set(service: dict[str, Any]) -> None:
    assert service["client"].post("/api/path", json={"image_points": POLYLINE}).status_code == 200


def _post_raw(client: Any, path: str, body: bytes) -> Any:
    return client.post(path, content=body, headers={"content-type": "application/json"})


@pytest.mark.parametrize(("body", "word"), [
    ({"image_points": []}, "empty"),
    ({"image_points": [[900.0, 100.0]]}, "outside"),
    ({"image_points": [[-1.0, 100.0], [20.0, 30.0]]}, "outside"),
    ({"image_points": [[1.0]]}, "image_points"),
    ({"image_points": [["a", "b"]]}, "image_points"),
    ({"image_points": POLYLINE, "colour": "red"}, "colour"),
    ({"image_points": POLYLINE, "options": {"gain": 2}}, "gain"),
    ({"image_points": POLYLINE, "visibility_rect_px": [1, 2, 3]}, "visibility_rect_px"),
])  # fmt: skip
def test_bad_paths_get_422_naming_the_problem_and_keep_the_path_set(service, body, word):
    client = service["client"]
    r = client.post("/api/path", json=body)
    assert r.status_code == 422, r.text
    assert word in r.text
    assert client.get("/api/path").json()["drawn_px"][0] == POLYLINE[0]  # unchanged


@pytest.mark.parametrize("raw", [
    b'{"image_points": [[NaN, 100.0], [20.0, 30.0]]}',
    b'{"image_points": [[Infinity, 100.0], [20.0, 30.0]]}',
    b'{"image_points": [[100.0, 100.0]',
    b"\xff\xfe not json",
    b"[" * 100_000 + b"]" * 100_000,
    b'{"image_points": ' + b"[" * 5000 + b"]" * 5000 + b"}",
])  # fmt: skip
def test_malformed_non_finite_and_deeply_nested_json_are_refused(service, raw):
    client = service["client"]
    r = _post_raw(client, "/api/path", raw)
    assert 400 <= r.status_code < 500, (r.status_code, r.text[:200])
    assert client.get("/api/status").status_code == 200  # the service goes on


def test_a_path_of_100000_points_is_refused_by_its_length(service):
    client = service["client"]
    points = [[100.0 + (i % 400), 100.0 + (i % 300)] for i in range(100_000)]
    body = json.dumps({"image_points": points}).encode()
    assert len(body) < service["config"].service.max_body_bytes  # reaches the validation
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        r = _post_raw(client, "/api/path", body)
        times.append(time.perf_counter() - t0)
        assert r.status_code == 422 and "20000" in r.text
    # Refused by its length before any point is validated; how fast is a benchmark's matter
    # (through this in-process client: about 150 ms, 38 of them parsing the 1.6 MB of JSON).
    print(f"\n100000-point path refused in {sorted(times)[2] * 1e3:.0f} ms (median of 5)")


def test_one_point_and_duplicate_points_are_handled_clearly(service):
    client = service["client"]
    one = client.post("/api/path", json={"image_points": [[320.0, 240.0]]})
    assert one.status_code in (200, 422), one.text
    if one.status_code == 422:
        assert "point" in one.json()["detail"]
    dup = client.post("/api/path", json={"image_points": [POLYLINE[0], POLYLINE[0], *POLYLINE]})
    assert dup.status_code in (200, 422), dup.text
    if dup.status_code == 200:  # duplicates add nothing to the resampled path
        plain = client.post("/api/path", json={"image_points": POLYLINE}).json()
        assert dup.json()["points"] == plain["points"]
    same = client.post("/api/path", json={"image_points": [POLYLINE[0]] * 5})
    assert same.status_code in (200, 422), same.text
    client.post("/api/path", json={"image_points": POLYLINE})
