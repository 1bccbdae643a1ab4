"""The service container's health check: ``GET /healthz`` answers without a token, no data.

The check in ``docker/service.Dockerfile`` once asked ``/api/status``, which needs a token since
access control landed: it got 401 and the container never turned healthy. Here the Dockerfile's
own ``HEALTHCHECK`` command runs against ``octscan serve`` (its port put in), and fails against
a port where nothing listens.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from octscan.processes import free_loopback_port, stop_process

DOCKERFILE = Path(__file__).resolve().parents[2] / "docker" / "service.Dockerfile"


def healthcheck_command(port: int) -> list[str]:
    """The Dockerfile's HEALTHCHECK CMD (exec form), its port 8000 replaced by ``port``."""
    text = DOCKERFILE.read_text()
    match = re.search(r"^HEALTHCHECK[^\n]*\\\n\s*CMD (\[.*\])$", text, re.MULTILINE)
    assert match, "docker/service.Dockerfile has no HEALTHCHECK ... CMD [...]"
    argv = [arg.replace("127.0.0.1:8000", f"127.0.0.1:{port}") for arg in json.loads(match[1])]
    assert argv[0] == "python" and any(f":{port}/" in a for a in argv), argv
    return [sys.executable, *argv[1:]]


def get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


@pytest.fixture(scope="module")
def serve(tmp_path_factory: pytest.TempPathFactory):
    """``octscan serve`` with no robot (liveness needs none), its own user's config folder."""
    tmp = tmp_path_factory.mktemp("health")
    port = free_loopback_port()
    env = os.environ | {"XDG_CONFIG_HOME": str(tmp / "config")}
    env.pop("OCTSCAN_TOKEN", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "octscan", "serve", "--port", str(port),
         "--set", "service.viser_port=0",
         "--set", f"service.recordings_dir={json.dumps(str(tmp / 'scans'))}",
         "--set", f"bridge.endpoint={json.dumps(f'tls/127.0.0.1:{free_loopback_port()}')}",
         "--set", f"controller.endpoint={json.dumps(f'tls/127.0.0.1:{free_loopback_port()}')}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    try:
        while True:
            if proc.poll() is not None:
                pytest.fail(f"octscan serve exited: {proc.stderr.read() if proc.stderr else ''}")
            try:
                if get(f"{url}/healthz")[0] == 200:
                    break
            except OSError:
                pass  # not listening yet
            assert time.monotonic() < deadline, "octscan serve never answered /healthz"
            time.sleep(0.2)
        yield port, url
    finally:
        stop_process(proc)
        if proc.stderr is not None:
            proc.stderr.close()


def test_healthz_answers_without_a_token_and_says_nothing_else(serve) -> None:
    _, url = serve
    status, body = get(f"{url}/healthz")
    assert status == 200 and json.loads(body) == {"status": "ok"}
    # The status itself still needs a token.
    assert get(f"{url}/api/status")[0] == 401


def test_the_dockerfiles_health_check_passes_against_serve_and_fails_without_it(serve) -> None:
    port, _ = serve
    ok = subprocess.run(healthcheck_command(port), capture_output=True, text=True, timeout=30)
    assert ok.returncode == 0, ok.stderr
    nobody = subprocess.run(healthcheck_command(free_loopback_port()), capture_output=True,
                            text=True, timeout=30)  # fmt: skip
    assert nobody.returncode != 0
