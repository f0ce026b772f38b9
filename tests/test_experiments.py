"""The paper's claims on each of its scenarios (Section 5), through the experiment presets.

Learning (the control law (17)) against the nominal law with unknown model, same horizon, same
initial state: the velocity disagreement and the mean-velocity drift fall by 10x or more, the
learned force is within 5% (RMS, second half of the run) of the disturbance, and in the
separation scenario the agents keep more than half the smallest desired distance apart.

The nominal law reaches velocity consensus under the cohesion set (its constant forces are
absorbed by a deformed shape that accelerates as one), so there the claim on |delta| is that
learning also ends at consensus (below 1% of the initial disagreement); the shape error it
leaves falls by 10x instead, which is the cohesion the paper says the nominal law loses.
"""

from __future__ import annotations

import pytest

from flockgp.run import compose, run_variants

SCENARIOS = [
    "triangle_cohesion",
    "triangle_alignment",
    "triangle_alignment200",
    "triangle_separation",
    "six",
    "tetra",
]
HORIZON = "sim.T=12"  # short horizons for CI; the README quotes T = 20 s


@pytest.fixture(scope="module", params=SCENARIOS)
def scenario(request):
    cfg = compose(
        [
            f"experiment={request.param}",
            HORIZON,
            "sim.record_every=20",
            "compare=[nominal]",
            "figures=false",
        ]
    )
    runs = run_variants(cfg)
    assert list(runs) == ["learning", "nominal"]
    for name, run in runs.items():
        assert run.metrics["controller"] == run.controller.name == name
        assert run.metrics["t_final"] == pytest.approx(12.0), (name, run.metrics["status"])
    assert runs["learning"].controller.learner is not None
    assert runs["nominal"].controller.learner is None and runs["nominal"].controller.prior is None
    return request.param, {name: run.metrics for name, run in runs.items()}


@pytest.mark.slow
def test_learning_removes_velocity_disagreement(scenario):
    name, m = scenario
    learn, nom = m["learning"], m["nominal"]
    assert learn["status"] == "ok" and not learn["diverged"], learn["error"]
    floor = 1e-2 * learn["velocity_disagreement_initial"]
    if nom["velocity_disagreement_final"] < floor:  # nominal already at consensus (cohesion)
        assert learn["velocity_disagreement_final"] < floor, name
        assert learn["shape_error_final"] * 10 <= nom["shape_error_final"], name
    else:
        assert learn["velocity_disagreement_final"] * 10 <= nom["velocity_disagreement_final"]


@pytest.mark.slow
def test_learning_stops_mean_velocity_drift(scenario):
    name, m = scenario
    assert m["learning"]["mean_velocity_drift"] * 10 <= m["nominal"]["mean_velocity_drift"], name


@pytest.mark.slow
def test_learned_force_within_five_percent(scenario):
    name, m = scenario
    learn = m["learning"]
    # over the disturbed agents, whose force is what the GPs must learn
    assert learn["force_rmse_disturbed"] <= 0.05 * learn["force_rms_disturbed"], name
    # the nominal law predicts nothing: its "prediction error" is the whole force
    assert m["nominal"]["force_rmse"] == pytest.approx(m["nominal"]["force_rms"])


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["triangle_separation"], indirect=True)
def test_separation_keeps_distance(scenario):
    name, m = scenario
    learn = m["learning"]
    assert learn["min_distance"] > 0.5 * learn["min_desired_distance"]
