"""The report's study cases (SPEC §8) as our simulation measures them, and the adaptive planner.

The figures are pinned as measured (SPEC §9 path error: 3-D distance to the desired path; the
x–y figure is the path error in the plane of the report's figures, where its table was read).
A change that moves them must explain why.
"""

from __future__ import annotations

from typing import Any

import pytest

from stewart_core import PlatformGeometry
from stewart_core.cases import CASES, Evaluation, evaluate
from stewart_core.indexer import IndexerConfig
from stewart_core.line import LineModel

GEOMETRY = PlatformGeometry()
INDEXER = IndexerConfig()


def _evaluate(case: str, planner: Any, baud: int) -> Evaluation:
    return evaluate(
        CASES[case].path,
        GEOMETRY,
        INDEXER,
        planner,
        line=LineModel(baud),
        plane_errors=True,
    )


@pytest.fixture(scope="module")
def runs() -> dict[tuple[str, str, int], Evaluation]:
    out = {}
    for case, baud in (("triangle", 9600), ("circle", 9600), ("circle", 38400), ("spiral", 9600)):
        out[(case, "report", baud)] = _evaluate(case, CASES[case].planner, baud)
    for case, baud in (("triangle", 9600), ("circle", 9600), ("circle", 38400), ("spiral", 9600)):
        out[(case, "adaptive", baud)] = _evaluate(case, "adaptive", baud)
    return out


# (case, baud): path error avg, max; x–y avg, max — as measured, in inches.
PINNED = {
    ("triangle", 9600): (0.1340, 0.3491, 8.34e-3, 22.5e-3),
    ("circle", 38400): (4.11e-4, 2.58e-3, 4.06e-4, 2.57e-3),
    ("circle", 9600): (4.07e-4, 2.58e-3, 4.02e-4, 2.57e-3),
    ("spiral", 9600): (0.1654, 0.7397, 0.1285, 0.5142),
}


@pytest.mark.parametrize(("case", "baud"), list(PINNED))
def test_report_algorithms_as_measured(
    runs: dict[tuple[str, str, int], Evaluation], case: str, baud: int
) -> None:
    run = runs[(case, "report", baud)]
    avg, peak, plane_avg, plane_peak = PINNED[(case, baud)]
    assert run.errors.path_error_avg == pytest.approx(avg, rel=0.05)
    assert run.errors.path_error_max == pytest.approx(peak, rel=0.05)
    assert run.errors.plane_error_avg == pytest.approx(plane_avg, rel=0.05)
    assert run.errors.plane_error_max == pytest.approx(plane_peak, rel=0.05)
    assert run.plan.planner == CASES[case].planner["name"]


def test_the_report_s_own_figures_where_the_reconstruction_allows(
    runs: dict[tuple[str, str, int], Evaluation],
) -> None:
    """In the x–y plane, Algorithm 4 on the spiral gives the report's 0.125 / 0.514 in, and
    Algorithm 3 on the circle the report's order of magnitude (SPEC §7–8)."""
    spiral = runs[("spiral", "report", 9600)].errors
    assert spiral.plane_error_avg == pytest.approx(0.125, rel=0.05)
    assert spiral.plane_error_max == pytest.approx(0.514, rel=0.02)
    circle = runs[("circle", "report", 38400)].errors
    assert 0.5 < circle.path_error_avg / 0.469e-3 < 1.5
    triangle = runs[("triangle", "report", 9600)].errors
    assert 0.5 < triangle.plane_error_avg / 7.79e-3 < 1.5


def test_which_report_plans_the_line_carries(runs: dict[tuple[str, str, int], Evaluation]) -> None:
    """Algorithm 3 on the circle sends A and V for six legs every 0.1 s: more than 9600 baud
    leaves after the poll reserve; at 38400 it fits. The other two fit easily."""
    assert runs[("triangle", "report", 9600)].accepted
    assert runs[("spiral", "report", 9600)].accepted
    assert runs[("circle", "report", 38400)].accepted
    refused = runs[("circle", "report", 9600)]
    assert refused.refusal is not None and refused.refusal.limit == "line_time"


@pytest.mark.parametrize(
    ("case", "baud", "ratio"),
    [
        ("triangle", 9600, 10.0),
        ("spiral", 9600, 10.0),
        ("circle", 38400, 10.0),
        ("circle", 9600, 5.0),
    ],
)
def test_adaptive_beats_the_report_algorithms(
    runs: dict[tuple[str, str, int], Evaluation], case: str, baud: int, ratio: float
) -> None:
    """≥ 10× below the report's algorithm (our simulated figure) on every case; on the circle
    at 9600 baud the line bounds it (the measured ratio is about 12×; 5× is asserted)."""
    ours = runs[(case, "adaptive", baud)]
    report = runs[(case, "report", baud)]
    assert ours.accepted, ours.refusal
    assert ours.errors.path_error_avg * ratio <= report.errors.path_error_avg
    assert ours.errors.plane_error_avg is not None
    assert ours.errors.plane_error_avg * ratio <= report.errors.plane_error_avg


@pytest.mark.parametrize(("case", "baud"), [("triangle", 9600), ("circle", 38400)])
def test_adaptive_keeps_its_tolerance_where_the_line_allows(
    runs: dict[tuple[str, str, int], Evaluation], case: str, baud: int
) -> None:
    run = runs[(case, "adaptive", baud)]
    assert run.errors.path_error_max <= 2e-4  # default tolerance 1e-4 in, sampled at 100 Hz
    assert run.errors.path_error_avg <= 5e-5
    # The line carries it with the poll reserve to spare.
    assert run.plan.summary.peak_line_utilization <= 0.9
