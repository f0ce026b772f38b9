"""A run's end line (flockgp.cli.messages.end_line): the comparison with the nominal law."""

from __future__ import annotations

import pytest

from flockgp.cli.messages import end_line, run_tag


def _metrics(delta: float, drift: float, status: str = "ok", wall: float = 1.0) -> dict:
    return {
        "shape_error_final": 1.0,
        "velocity_disagreement_final": delta,
        "mean_velocity_drift": drift,
        "status": status,
        "wall_time_s": wall,
    }


@pytest.mark.parametrize(
    ("learning", "nominal", "want"),
    [
        ((0.2, 10.0), (66.0, 170.0), "learning vs nominal: |delta| 330x lower, drift 17x lower"),
        ((2.0, 10.0), (1.0, 5.0), "learning vs nominal: |delta| 2x higher, drift 2x higher"),
        # near 1, the decimals that tell the ratio from 1
        ((82.9, 10.0), (82.8, 10.2), "|delta| 1.00x higher, drift 1.02x lower"),
        ((1.0, 10.0), (1.5, 19.9), "|delta| 1.50x lower, drift 1.99x lower"),
        # the known model's drift is round-off: the two values, not a ratio of 2.7e+14
        ((0.2, 1.79e-13), (66.0, 49.2), "|delta| 330x lower, drift 1.79e-13 against 49.2"),
        ((0.2, 49.2e-8), (66.0, 49.2), "|delta| 330x lower, drift 1e+08x lower"),
    ],
)
def test_the_end_line_compares_the_main_run_with_the_nominal_law(learning, nominal, want):
    metrics = {"controller": "learning", **_metrics(*learning)}
    metrics["compare"] = {"nominal": _metrics(*nominal)}
    line = end_line(metrics, "out", elapsed=12.34)
    assert line.startswith("done in 12.3 s: learning: ") and want in line
    assert line.endswith("; artifacts in out")


def test_no_ratio_of_a_zero_and_no_crash():
    """A flock at rest: the nominal law's |delta| and drift are 0; no ratio is printed."""
    metrics = {"controller": "learning", **_metrics(0.2, 10.0)}
    metrics["compare"] = {"nominal": _metrics(0.0, 0.0)}
    assert " vs nominal" not in end_line(metrics, None)


@pytest.mark.parametrize("where", ["main", "nominal"])
def test_no_ratio_where_a_run_did_not_end_ok(where):
    metrics = {"controller": "learning", **_metrics(0.2, 10.0, "diverged" * (where == "main"))}
    metrics["compare"] = {"nominal": _metrics(66.0, 170.0, "diverged" * (where == "nominal"))}
    assert " vs nominal" not in end_line(metrics, None)


def test_without_elapsed_the_end_line_counts_the_loops():
    metrics = {"controller": "nominal", **_metrics(1.0, 1.0, wall=2.0)}
    metrics["compare"] = {"known": _metrics(1.0, 1.0, wall=3.0)}
    line = end_line(metrics, None)
    assert line.startswith("done in 5.0 s: nominal: ") and " vs " not in line


@pytest.mark.parametrize(
    ("overrides", "want"),
    [
        ([], ""),
        (["kernel=matern", "gp.budget=25", "gp/data=variance"], "-matern-b25-variance"),
        (["graph=six", "controller=nominal", "figures=false", "hydra.run.dir=x"], ""),
        (["experiment=six", "graph=six"], "-six"),  # a part once
        (["experiment=tetra", "kernel=rq"], "-rq"),  # the graph's name is in the dir already
        (["sim.T=0.3", "seed=2", "controller.k_v=2"], "-T0.3-seed2-k_v2"),
        (["graph=custom", "graph.shape=[[0,0],[400,0],[200,300]]"], "-shape"),  # long: its name
        (["+sedd=3", "~bound"], "-sedd3"),  # an added key; a deletion names nothing
        (["viz.animate=true", "figures=false", "sim.record_std=false"], "-animate-no_record_std"),
        ([f"controller.k_{i}=1234567890" for i in range(9)], "-k_01234567890-k_11234567890"
         "-k_21234567890-k_31234567890-+5"),
    ],
)  # fmt: skip
def test_a_run_dir_is_named_by_its_overrides_shortened(overrides, want):
    tag = run_tag(overrides, named=["tetra", "learning"])
    assert tag == want and len(tag) <= 64
    assert all(c.isalnum() or c in "-_.+" for c in tag)


@pytest.mark.parametrize(
    ("gp", "status", "note"),
    [
        ({"m": 80, "budget": 200}, "ok", ", budget not filled (80 of 200 points)"),
        ({"m": 200, "budget": 200}, "ok", None),
        ({"m": None, "budget": 200}, "ok", None),
        # a run cut short says why and when (its numbers are its last record's), not that
        # its budget was not filled
        ({"m": 0, "budget": 400}, "diverged", "% at t = 0 s (diverged at t = 0.01 s)"),
        ({"m": 30, "budget": 400}, "interrupted", "% at t = 0 s (interrupted at t = 0.01 s)"),
    ],
)  # fmt: skip
def test_the_end_line_says_where_the_budget_was_not_filled(gp, status, note):
    metrics = {"controller": "learning", **_metrics(0.2, 10.0), "gp": gp, "status": status}
    if status != "ok":
        metrics.update(t_final=0.0, stopped_at=0.01)
    metrics["force_error_relative"] = 0.016
    line = end_line(metrics, None)
    assert "force error 1.6%" in line
    assert line.startswith("interrupted after" if status == "interrupted" else "done in")
    assert (note in line) if note else "not filled" not in line
    assert ("not filled" in line) is (status == "ok" and note is not None)


@pytest.mark.parametrize(
    ("overrides", "want"),
    [
        ([], "rbf kernel, exact GP, adam fit, budget 200, data first"),
        (["gp.fit.optimizer=lbfgs", "kernel=matern", "gp.budget=50"],
         "matern 2.5 kernel, exact GP, lbfgs fit, budget 50, data first"),
        (["gp=sgpr", "gp/data=window"], "rbf kernel, sgpr GP, adam fit, budget 200, data window"),
    ],
)  # fmt: skip
def test_the_start_line_names_the_gp_setting_and_its_fit(overrides, want):
    from _helpers import compose_config, load_graph

    from flockgp.cli.messages import label

    cfg = compose_config(overrides)
    line = label(cfg, load_graph("tetra"), "tetra")
    assert f"learning vs nominal; {want}; n = 4, d = 3, B = 1, T = 20 s" in line
    assert "fit" not in label(cfg, load_graph("tetra"), "tetra", learns=False)


@pytest.mark.parametrize(
    ("variant", "learns", "want"),
    [
        (None, True, "learning vs known, nominal; rbf kernel"),
        ("learning", True, "learning vs known, nominal; rbf kernel"),  # the main controller
        ("nominal", False, "nominal, beside learning; n = 4"),
        ("known", False, "known, beside learning; n = 4"),
    ],
)
def test_a_variants_own_figures_are_titled_by_its_name(variant, learns, want):
    from _helpers import compose_config, load_graph

    from flockgp.cli.messages import label

    cfg = compose_config(["compare=[known,nominal]"])
    line = label(cfg, load_graph("tetra"), "tetra", learns, ["known", "nominal"], variant)
    assert line.startswith(f"graph tetra, disturbance tetra: {want}")


def test_a_compare_variants_gp_report_reaches_the_end_line():
    """A learning variant beside a nominal main controller: its GP report is in its own
    metrics.json, not under ``compare``; passed in, its force error and its unfilled budget
    are said."""
    metrics = {"controller": "nominal", **_metrics(66.0, 170.0)}
    metrics["compare"] = {"learning": {**_metrics(0.2, 10.0), "force_error_relative": 0.016}}
    assert "force error" not in end_line(metrics, None)
    line = end_line(metrics, None, gps={"learning": {"m": 40, "budget": 400}, "nominal": None})
    assert (
        "learning: |e| 1, |delta| 0.2, drift 10, force error 1.6%, budget not filled (40 of "
        "400 points)" in line
    )
    assert "nominal: |e| 1, |delta| 66, drift 170 |" in line


@pytest.mark.parametrize(
    ("relative", "want"),
    [(0.0031, "0.31%"), (0.081, "8.1%"), (0.994, "99%"), (1.0, "100%"), (1.9, "190%"),
     (123.4, "12340%")],
)  # fmt: skip
def test_the_force_error_is_a_plain_percentage(relative, want):
    """Not 1e+02% or 1.9e+02%."""
    metrics = {"controller": "learning", **_metrics(0.2, 10.0), "gp": {"m": 10, "budget": 10}}
    metrics["force_error_relative"] = relative
    assert f"force error {want}" in end_line(metrics, None)
