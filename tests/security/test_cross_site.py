"""A page on another port of the same host cannot act with the operator's cookie (CSRF).

What a browser sends for ``fetch(url, {method: "POST", mode: "no-cors", credentials:
"include"})`` from ``http://127.0.0.1:19050``: the cookie, ``Origin: http://127.0.0.1:19050``,
``Sec-Fetch-Site: same-site``, and at most a "simple" content type. The console itself sends its
own Origin, ``Sec-Fetch-Site: same-origin`` and ``X-Octscan-Request``.
"""

from __future__ import annotations

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from octscan.service.deps import TOKEN_COOKIE
from octscan.service.same_origin import SameOrigin, refusal

OWN = "http://127.0.0.1:8000"
OTHER_PORT = "http://127.0.0.1:19050"
ALLOWED = {OWN, "http://localhost:8000"}


@pytest.mark.parametrize(
    "headers",
    [
        # no-cors fetch, bodiless, from another port
        {"origin": OTHER_PORT, "sec-fetch-site": "same-site", "cookie": f"{TOKEN_COOKIE}=x"},
        # a form post from another port
        {"origin": OTHER_PORT, "content-type": "application/x-www-form-urlencoded"},
        # text/plain, the third simple content type, with a JSON-looking body
        {"origin": OTHER_PORT, "content-type": "text/plain"},
        # another site altogether, even with the console's header (CORS would stop the browser)
        {"origin": "http://evil.example", "x-octscan-request": "1"},
        # a browser that withheld the Origin but says where the request came from
        {"sec-fetch-site": "cross-site", "content-type": "application/json"},
        {"sec-fetch-site": "same-site", "x-octscan-request": "1"},
        # the cookie alone, no JSON body, no header (an old browser, a plain form)
        {"cookie": f"{TOKEN_COOKIE}=x"},
        {"cookie": f"a=b; {TOKEN_COOKIE}=x", "content-type": "multipart/form-data; boundary=x"},
        {"origin": "null", "cookie": f"{TOKEN_COOKIE}=x"},  # a sandboxed iframe, a file:// page
    ],
)
def test_forged_requests_are_refused(headers):
    assert refusal(headers, ALLOWED) is not None


@pytest.mark.parametrize(
    "headers",
    [
        # the console: same origin, its header, with or without a JSON body
        {"origin": OWN, "sec-fetch-site": "same-origin", "x-octscan-request": "1"},
        {"origin": OWN + "/", "content-type": "application/json; charset=utf-8"},
        {"origin": "http://localhost:8000", "x-octscan-request": "1"},
        # a script: a bearer token, no Origin, no cookie (CLI, octscan.client, curl)
        {"authorization": "Bearer abc"},
        {"authorization": "Bearer abc", "content-type": "application/x-www-form-urlencoded"},
        # typed into the address bar or a bookmark (no site), JSON body
        {"sec-fetch-site": "none", "content-type": "application/json"},
        # no credentials at all: the route answers 401 and names the missing token
        {"content-type": "application/x-www-form-urlencoded"},
        {"cookie": "someone_else=1"},
    ],
)
def test_the_console_and_scripts_pass(headers):
    assert refusal(headers, ALLOWED) is None


def test_a_refused_request_never_reaches_the_route():
    calls: list[str] = []
    inner = FastAPI()

    @inner.post("/api/estop/reset")
    def reset() -> dict[str, bool]:
        calls.append("reset")
        return {"reset": True}

    @inner.get("/api/status")
    def status() -> dict[str, bool]:
        return {"ok": True}

    client = TestClient(SameOrigin(inner, ALLOWED))
    r = client.post("/api/estop/reset", headers={"origin": OTHER_PORT,
                                                 "sec-fetch-site": "same-site"})  # fmt: skip
    assert r.status_code == 403 and "Origin" in r.json()["detail"]
    r = client.post("/api/estop/reset", content=b"a=1",
                    headers={"content-type": "application/x-www-form-urlencoded",
                             "cookie": f"{TOKEN_COOKIE}=x"})  # fmt: skip
    assert r.status_code == 403 and "X-Octscan-Request" in r.json()["detail"]
    assert calls == []
    # Reads are not state-changing: a GET from anywhere gets the route's own answer (401
    # without a token in the service).
    assert client.get("/api/status", headers={"origin": OTHER_PORT}).status_code == 200
    r = client.post("/api/estop/reset", headers={"origin": OWN, "x-octscan-request": "1"})
    assert r.status_code == 200 and calls == ["reset"]


def test_a_long_origin_is_not_echoed_whole():
    why = refusal({"origin": "http://" + "a" * 100_000}, ALLOWED)
    assert why is not None and len(why) < 300
