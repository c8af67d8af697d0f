"""Bad input against a real ``stewart serve``: 422 (or 413, 404) with a message a person can act
on, never a 500, and nothing stored or sent."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import pytest
from api_harness import ServerProcess, server_fixture

pytestmark = pytest.mark.integration

server = server_fixture("inputs")

CIRCLE = {"type": "circle", "radius": 1.0, "duration_s": 20.0}
ARBITRARY = {"name": "arbitrary", "n": 50}


def post(server: ServerProcess, path: str, body: Any = None, **kwargs: Any) -> Any:
    with server.client(timeout=60) as c:
        if body is not None:
            kwargs["json"] = body
        return c.post(path, **kwargs)


def refused(response: Any, *words: str, status: int = 422) -> str:
    assert response.status_code == status, response.text
    detail: str = response.json()["detail"]
    assert isinstance(detail, str) and detail
    for word in words:
        assert word in detail, detail
    return detail


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ('{"poses": [{"z": NaN}]}', ("poses[0].z", "finite")),
        ('{"poses": [{"z": Infinity}]}', ("poses[0].z", "finite")),
        ('{"poses": [{"z": 1e300}]}', ("poses[0].z", "less than or equal")),
        ('{"poses": [{"z": 20, "rol_deg": 3}]}', ("poses[0].rol_deg", "unknown field")),
        ('{"poses": []}', ("poses", "at least 1")),
        ('{"poses": [{"z": "high"}]}', ("poses[0].z",)),
        ('{"poses": [{"x": 1}]}', ("poses[0].z", "required")),
        ('{"poses": [', ("not valid JSON",)),
        ("[]", ("body",)),
    ],
)
def test_inverse_kinematics_refuses_bad_poses(
    server: ServerProcess, text: str, words: tuple[str, ...]
) -> None:
    response = post(
        server,
        "/api/kinematics/inverse",
        content=text,
        headers={"Content-Type": "application/json"},
    )
    refused(response, *words)


def test_too_many_poses_and_wrong_shapes(server: ServerProcess) -> None:
    refused(post(server, "/api/kinematics/inverse", {"poses": [{"z": 20}] * 10_001}), "at most")
    refused(post(server, "/api/kinematics/forward", {"lengths": [[23] * 5]}), "lengths[0]")
    refused(post(server, "/api/kinematics/forward", {"lengths": [[23] * 5 + [-1]]}), "greater")
    refused(post(server, "/api/kinematics/forward", {"lengths": 23}), "lengths")


def test_a_form_body_is_told_to_send_json(server: ServerProcess) -> None:
    response = post(server, "/api/kinematics/inverse", data={"poses": "x"})
    refused(response, "Content-Type: application/json")


def test_kinematics_answers_what_it_can(server: ServerProcess) -> None:
    inverse = post(server, "/api/kinematics/inverse", {"poses": [{"z": 20}, {"z": 40}]}).json()
    assert inverse["within_limits"] == [True, False]
    assert inverse["violations"][0]["message"].startswith("leg 1 reaches")
    forward = post(
        server, "/api/kinematics/forward", {"lengths": [inverse["lengths"][0], [1.0] * 6]}
    ).json()
    assert forward["converged"] == [True, False]
    assert forward["poses"][0]["z"] == pytest.approx(20.0)
    assert forward["poses"][1] is None


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ({"path": {"type": "figure8"}, "planner": ARBITRARY}, ("path.type", "circle", "spiral")),
        ({"path": CIRCLE, "planner": {"name": "magic"}}, ("planner.name", "straight_line")),
        ({"path": CIRCLE}, ("needs a planner", "arbitrary")),
        ({"path": {**CIRCLE, "radius": -1}, "planner": ARBITRARY}, ("radius", "> 0")),
        ({"path": {**CIRCLE, "radius": "big"}, "planner": ARBITRARY}, ("radius", "number")),
        ({"path": {**CIRCLE, "speed": 3}, "planner": ARBITRARY}, ("unknown field", "speed")),
        ({"path": CIRCLE, "planner": {**ARBITRARY, "n": 10**6}}, ("planner.n", "20000")),
        ({"path": CIRCLE, "planner": {**ARBITRARY, "rho": -1}}, ("rho",)),
        ({"path": {**CIRCLE, "duration_s": 1e5}, "planner": ARBITRARY}, ("duration", "3600")),
        ({"case": "ellipse"}, ("case",)),
        ({"case": "circle", "path": CIRCLE}, ("exactly one",)),
        ({}, ("exactly one",)),
        ({"path": CIRCLE, "planner": {"name": "arbitrary", "n": [1, 2]}}, ("planner.n",)),
        ({"path": CIRCLE, "planner": ARBITRARY, "name": "x" * 500}, ("name", "at most")),
    ],
)
def test_plan_requests_refused_with_the_field(
    server: ServerProcess, body: dict[str, Any], words: tuple[str, ...]
) -> None:
    refused(post(server, "/api/plans", body), *words)


def test_non_finite_values_inside_a_path_are_refused(server: ServerProcess) -> None:
    for value in ("NaN", "Infinity", "-Infinity"):
        text = '{"path": {"type": "circle", "radius": %s}, "planner": {"name": "arbitrary"}}'
        response = post(
            server,
            "/api/plans",
            content=text % value,
            headers={"Content-Type": "application/json"},
        )
        refused(response, "radius", "finite")


def test_an_infeasible_path_names_leg_limit_value_and_time(server: ServerProcess) -> None:
    response = post(
        server, "/api/plans", {"path": {**CIRCLE, "radius": 30.0}, "planner": ARBITRARY}
    )
    detail = refused(response, "leg")
    info = response.json()["info"]
    assert set(info) == {"leg", "limit", "value", "bound", "time"}
    assert 1 <= info["leg"] <= 6 and math.isfinite(info["value"]) and info["time"] >= 0
    assert f"leg {info['leg']}" in detail


def test_oversized_bodies_are_refused_before_reading(server: ServerProcess) -> None:
    big = b'{"poses": [' + b'{"z": 20},' * 500_000 + b'{"z": 20}]}'
    response = post(
        server, "/api/kinematics/inverse", content=big, headers={"Content-Type": "application/json"}
    )
    refused(response, "too large", status=413)

    def chunks() -> Iterator[bytes]:
        yield b'{"poses": ['
        for _ in range(500):
            yield b'{"z": 20},' * 1000
        yield b'{"z": 20}]}'

    response = post(
        server,
        "/api/kinematics/inverse",
        content=chunks(),
        headers={"Content-Type": "application/json"},
    )
    refused(response, "too large", status=413)


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ({"geometry": {"base_radius": -1}}, ("geometry.base_radius", "> 0")),
        ({"geometry": {"base_radius": "wide"}}, ("geometry.base_radius", "number")),
        ({"indexer": {"steps_per_rev": 2.5}}, ("indexer.steps_per_rev", "integer")),
        ({"serial": {"baud": 1234}}, ("serial.baud", "9600")),
        ({"serial": {"parity": "odd"}}, ("unknown field", "parity")),
        ({"geometry": {"home_pose": [0, 0, 20]}}, ("home_pose", "6 numbers")),
        ({"motors": {}}, ("motors", "unknown field")),
    ],
)
def test_configuration_is_validated_like_the_file(
    server: ServerProcess, body: dict[str, Any], words: tuple[str, ...]
) -> None:
    with server.client() as c:
        before = c.get("/api/config").json()
        refused(c.put("/api/config", json=body), *words)
        assert c.get("/api/config").json() == before


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("POST", "/api/plans/999/execute"),
        ("GET", "/api/plans/999"),
        ("GET", "/api/plans/999/commands"),
        ("GET", "/api/runs/999"),
        ("GET", "/api/runs/999/samples.csv"),
    ],
)
def test_missing_plans_and_runs_are_404(server: ServerProcess, method: str, path: str) -> None:
    with server.client() as c:
        refused(c.request(method, path), "999", status=404)


@pytest.mark.parametrize(
    ("path", "words"),
    [
        ("/api/plans?limit=0", ("limit", "greater")),
        ("/api/runs?limit=many", ("limit", "integer")),
        ("/api/runs/0", ("run_id",)),
        ("/api/plans/99999999999999999999999", ("plan_id",)),
        ("/api/log?kind=everything", ("kind",)),
    ],
)
def test_bad_queries_and_ids(server: ServerProcess, path: str, words: tuple[str, ...]) -> None:
    with server.client() as c:
        refused(c.get(path), *words)


def test_home_mode_is_checked(server: ServerProcess) -> None:
    refused(post(server, "/api/home", {"mode": "guess"}), "mode")


def test_nothing_was_stored_or_sent(server: ServerProcess) -> None:
    """Runs last in this module: every refusal above left no plan, run or action behind."""
    with server.client() as c:
        assert c.get("/api/plans").json() == []
        assert c.get("/api/runs").json() == []
        actions = [line["text"] for line in c.get("/api/log", params={"kind": "action"}).json()]
    assert actions == []
