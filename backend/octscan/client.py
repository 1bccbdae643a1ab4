"""The Python client of the octscan service's REST API: scripted scans.

    from octscan.client import OctscanClient
    api = OctscanClient("http://127.0.0.1:8000")
    api.set_path(image_points=[[200, 300], [320, 200], [450, 280]])
    scan = api.start()
    api.wait(scan["id"])
    print(api.metrics(scan["id"]))          # the same keys as `octscan sim run`

Every method returns the service's JSON; an answer of 4xx/5xx raises :class:`ApiError` with the
service's message, a service that cannot be reached :class:`ApiError` with status 0.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any

import httpx

from octscan.errors import OctscanError
from octscan.states import FINAL_STATE_ORDER

FINAL_STATES: tuple[str, ...] = tuple(state.value for state in FINAL_STATE_ORDER)
"""A scan's final states (``stalled``: the path not done, the robot fine; home is the way back):
:data:`octscan.states.FINAL_STATES`, as the strings the service answers."""
HOME_FINAL_STATES = ("done", "stopped")
DEFAULT_URL = "http://127.0.0.1:8000"


class ApiError(OctscanError):
    """The service refused a request (``status_code`` its HTTP status) or was not reachable (0)."""

    def __init__(self, status_code: int, detail: str) -> None:
        super().__init__(detail)
        self.status_code = status_code
        self.detail = detail


class OctscanClient:
    """One service, over HTTP."""

    def __init__(
        self, base_url: str = DEFAULT_URL, timeout_s: float = 10.0, token: str | None = None
    ) -> None:
        """A client of the service at ``base_url``.

        ``token``: the bearer token; default ``$OCTSCAN_TOKEN`` or the one ``octscan demo``
        stored for this user (``~/.config/octscan/token``).
        """
        from octscan.service.access import find_token

        self.base_url = base_url.rstrip("/")
        self.token = find_token(token)
        headers = {} if self.token is None else {"authorization": f"Bearer {self.token}"}
        self._http = httpx.Client(base_url=self.base_url, timeout=timeout_s, headers=headers)

    def _unreachable(self, exc: Exception) -> ApiError:
        return ApiError(0, f"cannot reach the octscan service at {self.base_url}: {exc}")

    def _call(self, method: str, path: str, **kwargs: Any) -> Any:
        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise self._unreachable(exc) from exc
        if response.status_code >= 400:
            try:
                detail = response.json().get("detail", response.text)
            except ValueError:
                detail = response.text
            if not isinstance(detail, str):  # FastAPI's validation errors: a list of problems
                detail = "; ".join(
                    f"{'.'.join(str(p) for p in d.get('loc', []))}: {d.get('msg')}" for d in detail
                )
            raise ApiError(response.status_code, f"{method} {path}: {detail}")
        return response.json()

    def status(self) -> dict[str, Any]:
        return dict(self._call("GET", "/api/status"))

    def set_path(
        self,
        image_points: list[list[float]] | None = None,
        preset: str | None = None,
        visibility_rect_px: list[float] | None = None,
    ) -> dict[str, Any]:
        body: dict[str, Any] = {}
        if image_points is not None:
            body["image_points"] = image_points
        if preset is not None:
            body["preset"] = preset
        if visibility_rect_px is not None:
            body["visibility_rect_px"] = visibility_rect_px
        return dict(self._call("POST", "/api/path", json=body))

    def check_path(self) -> dict[str, Any]:
        """The path check of the path set (``POST /api/path/check``).

        Which stretches the model reaches, within ``service.path_check_budget_s``.
        """
        return dict(self._call("POST", "/api/path/check"))

    def start(self) -> dict[str, Any]:
        return dict(self._call("POST", "/api/scan/start"))

    def pause(self) -> dict[str, Any]:
        return dict(self._call("POST", "/api/scan/pause"))

    def resume(self) -> dict[str, Any]:
        return dict(self._call("POST", "/api/scan/resume"))

    def abort(self) -> dict[str, Any]:
        return dict(self._call("POST", "/api/scan/abort"))

    def home(self) -> dict[str, Any]:
        """Start the motion home (``POST /api/home``, needs the control lease); its state."""
        return dict(self._call("POST", "/api/home"))

    def home_state(self) -> dict[str, Any]:
        """The last motion home: ``state`` moving, ``done`` or ``stopped`` (``GET /api/home``)."""
        return dict(self._call("GET", "/api/home"))

    def wait_home(
        self,
        timeout_s: float | None = None,
        poll_s: float = 0.2,
        on_progress: Callable[[dict[str, Any]], None] | None = None,
    ) -> dict[str, Any]:
        """Block until the motion home is done or stopped; returns its state.

        ``on_progress`` is called with the state at each poll.
        """
        return _poll_until_final(
            self.home_state, HOME_FINAL_STATES, "home", timeout_s, poll_s, on_progress
        )

    def take_control(self, takeover: bool = False) -> dict[str, Any]:
        """Take the control lease (needed for path, start, resume, abort)."""
        return dict(self._call("POST", "/api/lease", json={"takeover": takeover}))

    def release_control(self) -> dict[str, Any]:
        return dict(self._call("DELETE", "/api/lease"))

    def estop(self, reason: str = "E-stop from a script") -> dict[str, Any]:
        return dict(self._call("POST", "/api/estop", json={"reason": reason}))

    def estop_reset(self) -> dict[str, Any]:
        """Release the E-stop (needs the control lease)."""
        return dict(self._call("POST", "/api/estop/reset"))

    def acknowledge_faults(self) -> dict[str, Any]:
        """Acknowledge latched faults, the service's and the bridge's (needs the control lease).

        Returns ``{"cleared": [codes]}``.
        """
        return dict(self._call("POST", "/api/fault/ack"))

    def streams(self) -> dict[str, Any]:
        """Each bridge stream's rate, age and counts as the service sees them."""
        return dict(self._call("GET", "/api/streams"))

    def scans(self) -> list[dict[str, Any]]:
        return list(self._call("GET", "/api/scans"))

    def scan(self, scan_id: str) -> dict[str, Any]:
        return dict(self._call("GET", f"/api/scans/{scan_id}"))

    def metrics(self, scan_id: str) -> dict[str, Any]:
        return dict(self._call("GET", f"/api/scans/{scan_id}/metrics"))

    def report(self, scan_id: str) -> dict[str, Any]:
        return dict(self._call("GET", f"/api/scans/{scan_id}/report"))

    def download_recording(self, scan_id: str, path: Path) -> Path:
        """Save the scan's MCAP recording to ``path``."""
        try:
            with self._http.stream("GET", f"/api/scans/{scan_id}/recording") as r:
                if r.status_code >= 400:
                    r.read()
                    raise ApiError(r.status_code, f"recording of {scan_id}: {r.text}")
                with Path(path).open("wb") as f:
                    for chunk in r.iter_bytes():
                        f.write(chunk)
        except httpx.HTTPError as exc:
            raise self._unreachable(exc) from exc
        return Path(path)

    def wait_for_bridge(self, timeout_s: float = 30.0) -> dict[str, Any]:
        """Block until the service sees its robot bridge; returns the status."""
        deadline = time.monotonic() + timeout_s
        while True:
            status = self.status()
            if status["bridge"]["alive"] and (status.get("telemetry") or {}).get("q") is not None:
                return status
            if time.monotonic() > deadline:
                raise ApiError(503, f"the service sees no robot bridge after {timeout_s:g} s")
            time.sleep(0.1)

    def wait(
        self,
        scan_id: str,
        timeout_s: float | None = None,
        poll_s: float = 0.2,
        on_progress: Callable[[dict[str, Any]], None] | None = None,
    ) -> dict:
        """Block until the scan is done, aborted, in fault or stalled; returns its summary.

        ``on_progress`` is called with the summary at each poll while the scan runs.
        """
        return _poll_until_final(
            lambda: self.scan(scan_id), FINAL_STATES, f"scan {scan_id}", timeout_s, poll_s,
            on_progress,
        )  # fmt: skip

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> OctscanClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _poll_until_final(
    fetch: Callable[[], dict[str, Any]],
    final_states: Collection[str],
    what: str,
    timeout_s: float | None,
    poll_s: float,
    on_progress: Callable[[dict[str, Any]], None] | None,
) -> dict[str, Any]:
    """Poll ``fetch`` until its ``state`` is final; 408 after ``timeout_s`` (None: never)."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while True:
        answer = fetch()
        if answer["state"] in final_states:
            return answer
        if on_progress is not None:
            on_progress(answer)
        if deadline is not None and time.monotonic() > deadline:
            raise ApiError(408, f"{what} still {answer['state']} after {timeout_s} s")
        time.sleep(poll_s)
