"""Schemathesis against the running console's OpenAPI schema: no 5xx, every response as documented.

Runs against a real ``stewart serve`` (worker and time-scaled emulator behind it), so the
generated requests reach the real state machine, planners and store. One test per operation
(the list is read from the app's schema at collection), a few examples each to keep the suite
fast. The websocket is not in the schema: test_api_runs.py covers it.
"""

from __future__ import annotations

from typing import Any

import pytest
import schemathesis
from api_harness import TOKEN, ServerProcess, server_fixture
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from server.app import create_app
from server.config import ConsoleConfig
from server.console import Console
from server.planning import CorePlanning
from server.store import Store

pytestmark = pytest.mark.integration

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
]
EXAMPLES = 20


def _operations() -> list[tuple[str, str]]:
    """Every operation of the schema, read from an app that is built but never started."""
    console = Console(ConsoleConfig(), Store(":memory:"), None, CorePlanning())
    paths = create_app(console, TOKEN).openapi()["paths"]
    return sorted((method.upper(), path) for path, item in paths.items() for method in item)


server = server_fixture("schema")


@pytest.fixture(scope="module")
def api_schema(server: ServerProcess) -> Any:
    return schemathesis.openapi.from_url(f"{server.base_url}/api/openapi.json")


@pytest.mark.parametrize(("method", "path"), _operations(), ids=lambda v: str(v))
def test_operation_answers_as_documented(api_schema: Any, method: str, path: str) -> None:
    operation = api_schema[path][method]
    # Valid data, data the schema forbids, and the schema's own examples (real plans).
    strategies = [
        operation.as_strategy(GenerationMode.POSITIVE),
        operation.as_strategy(GenerationMode.NEGATIVE),
        *api_schema.get_strategies_from_examples(operation),
    ]

    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
    )
    @given(case=st.one_of(strategies))
    def check(case: Any) -> None:
        case.call_and_validate(
            headers={"Authorization": f"Bearer {TOKEN}"}, checks=CHECKS, timeout=30
        )

    check()
