"""schemathesis against the service's own OpenAPI spec, on the live twin.

Generated requests, valid and not, for every operation: no 5xx (not_a_server_error), no
operation that answers without its token (ignored_auth), invalid data refused
(negative_data_rejection).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import ignored_auth, negative_data_rejection

from octscan.service.access import Role
from octscan.service.app import create_app
from twin_service import local_client

EXAMPLES_PER_OPERATION = 40


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory, twin_service: Any) -> Iterator[dict[str, Any]]:
    # schemathesis calls the app as Host "testserver": a name the app is told to trust here
    # (the Host check itself: tests/security/test_web_doors.py).
    hosts = 'service.allowed_hosts=["127.0.0.1", "localhost", "testserver"]'
    with twin_service(tmp_path_factory.mktemp("scans"), hosts) as (client, runtime, config):
        # An admin holding the lease may call everything; the checks then try without it.
        token = client.tokens.add("schemathesis", Role.ADMIN)
        app = create_app(client.web, tokens=client.tokens)
        headers = {"Authorization": f"Bearer {token}"}
        lease = local_client(app, headers=headers).post("/api/lease", json={"takeover": True})
        assert lease.status_code == 200
        yield {"app": app, "headers": headers}


def test_the_api_has_no_server_error_and_no_ignored_auth(live: dict[str, Any]) -> None:
    schema = schemathesis.openapi.from_asgi("/openapi.json", live["app"])
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) > 20
    for operation in operations:

        @given(case=operation.as_strategy())
        @settings(max_examples=EXAMPLES_PER_OPERATION, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))  # fmt: skip
        def run(case: Any) -> None:
            case.call_and_validate(
                headers=live["headers"],
                checks=[not_a_server_error, ignored_auth, negative_data_rejection],
            )

        run()
