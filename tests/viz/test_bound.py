"""flockgp.viz.bound: |(e, delta)| against b, log y, one line per rule, and the backend left
alone (the module uses matplotlib's object-oriented API)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest


@pytest.mark.parametrize("batch,member", [(1, 0), (2, 0), (2, 1)])
def test_bound_figure(batch, member):
    """The drawn member's curve beside its own radii (chowdhury's b is per member)."""
    from flockgp.viz.bound import RULE_COLOR, bound_figure

    t = np.linspace(0, 10, 101)
    err = np.exp(-t)[:, None] * np.arange(1, batch + 1) * 1e3 + 1.0
    b = {"srinivas": 1e4, "chowdhury": np.array([5.0, 6.0][:batch]), "fiedler": 4.0}
    fig = bound_figure(t, err if batch > 1 else err[:, 0], b, {"chowdhury": 6.5, "fiedler": None},
                       b_gain={"fiedler": 2.0}, t_switch=5.0, member=member)  # fmt: skip
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    labels = [line.get_label() for line in ax.get_lines()]
    assert f"b, chowdhury: {5 + member}" in labels  # the drawn member's b
    assert "gain-aware, fiedler: 2" in labels
    hlines = {tuple(line.get_ydata()): line.get_color() for line in ax.get_lines()
              if len(set(line.get_ydata())) == 1 and line.get_xdata()[0] == 0}  # fmt: skip
    assert hlines[(1e4, 1e4)] == RULE_COLOR["srinivas"]
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), err.reshape(len(t), -1)[:, member])


@pytest.mark.parametrize("batch", [1, 2])
def test_the_legend_reads_a_column_per_rule(batch):
    """The legend below the axes: a first column of the curve (and the batch's band) and the
    last switch, then one column per rule holding its radii and T_epsilon, in the rules'
    order, blank-padded to equal length (matplotlib fills a legend's columns in turn)."""
    from flockgp.viz.bound import bound_figure

    t = np.linspace(0, 10, 101)
    err = np.exp(-t)[:, None] * np.arange(1, batch + 1) * 1e3 + 1.0
    b = {"srinivas": 1e4, "chowdhury": 5.0, "fiedler": 4.0}
    fig = bound_figure(t, err if batch > 1 else err[:, 0], b, {"chowdhury": 6.5, "fiedler": None},
                       b_gain={"fiedler": 2.0, "srinivas": 3e3}, b_law17={"fiedler": 9.0},
                       t_switch=5.0)  # fmt: skip
    assert not fig.axes[0].get_legend() and len(fig.legends) == 1
    texts = [x.get_text() for x in fig.legends[0].get_texts()]
    rows = len(texts) // 4
    assert len(texts) == 4 * rows
    columns = [texts[i * rows : (i + 1) * rows] for i in range(4)]
    first = ["|(e, delta)|"] if batch == 1 else ["batch min-max (2)", "|(e, delta)|, member 0"]
    assert [x for x in columns[0] if x] == [*first, "last data switch, 5 s"]
    assert [x for x in columns[1] if x] == ["b, srinivas: 1e+04", "gain-aware, srinivas: 3e+03"]
    assert [x for x in columns[2] if x] == ["b, chowdhury: 5", "T_epsilon, chowdhury: 6.5 s"]
    assert [x for x in columns[3] if x] == ["b, fiedler: 4", "gain-aware, fiedler: 2",
                                            "law (17), fiedler: 9"]  # fmt: skip


def test_core_bound_imports_no_matplotlib():
    code = "import sys, flockgp.bound; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_report_figure_draws_every_rule():
    from flockgp.viz.bound import report_figure

    t = np.linspace(0, 4, 41)
    rules = {"chowdhury": {"t_epsilon": 2.0}, "fiedler": {"t_epsilon": None}}
    metrics = {"last_switch_time": 1.0, "rules": rules}
    arrays = {"t": t, "err_norm": (100 * np.exp(-t))[:, None], "b_chowdhury": np.array([3.0]),
              "b_fiedler": np.array([4.0]), "b_gain_fiedler": np.array([1.0])}  # fmt: skip
    labels = [line.get_label() for line in report_figure(metrics, arrays).axes[0].get_lines()]
    assert {"b, chowdhury: 3", "b, fiedler: 4", "gain-aware, fiedler: 1"} <= set(labels)


@pytest.mark.parametrize(
    ("holds", "failing"),
    [
        ({"bound_holds": True, "bound_holds_gain_aware": False, "law17": {"holds": True}},
         {"gain-aware, fiedler: 1 FAILS"}),
        ({"bound_holds": False, "bound_holds_gain_aware": None}, {"b, fiedler: 4 FAILS"}),
        ({}, set()),
    ],
)  # fmt: skip
def test_a_failing_radius_is_marked_and_each_t_epsilon_labelled(holds, failing):
    from flockgp.viz.bound import report_figure

    t = np.linspace(0, 4, 41)
    rules = {"fiedler": {"t_epsilon": 2.0, **holds}, "chowdhury": {"t_epsilon": 2.0}}
    arrays = {"t": t, "err_norm": (100 * np.exp(-t))[:, None], "b_fiedler": np.array([4.0]),
              "b_gain_fiedler": np.array([1.0]), "b_chowdhury": np.array([3.0])}  # fmt: skip
    fig = report_figure({"last_switch_time": 1.0, "rules": rules}, arrays)
    lines = fig.axes[0].get_lines()
    labels = {line.get_label() for line in lines}
    assert {label for label in labels if label.endswith("FAILS")} == failing
    holding = {label for label in labels if label.endswith(" holds")}
    verdicts = (holds.get("bound_holds"), holds.get("bound_holds_gain_aware"))
    assert len(holding) == sum(v is True for v in verdicts)  # fiedler's b and law (17): none
    for line in lines:  # a failing radius is drawn twice as thick as its kind
        if line.get_label() in failing:
            assert line.get_linewidth() >= 2.0
    # both T_epsilon lines are labelled, and drawn apart although their times are equal
    assert {"T_epsilon, fiedler: 2 s", "T_epsilon, chowdhury: 2 s"} <= labels
    xs = [line.get_xdata()[0] for line in lines if line.get_label().startswith("T_epsilon")]
    assert len(set(xs)) == 2 and all(0 < x - 2.0 < 0.05 for x in xs)  # off the switch line


@pytest.mark.parametrize("member", [0, 1])
def test_a_batch_report_figure_gives_the_drawn_members_own_verdicts(member):
    """Member 0 ends at 5 (outside its b of 4), member 1 at 1 (inside its b of 2): each drawn
    with its own curve, b, verdict and T_epsilon (metrics.json holds the batch's: 'every
    member inside' is false, the latest T_epsilon)."""
    from flockgp.viz.bound import report_figure

    t = np.linspace(0, 4, 41)
    err = np.stack([5.0 + 1e3 * np.exp(-5 * t), 1.0 + 1e3 * np.exp(-5 * t)], 1)
    rules = {"fiedler": {"t_epsilon": None, "bound_holds": False}}
    arrays = {"t": t, "err_norm": err, "b_fiedler": np.array([4.0, 2.0]),
              "t_epsilon_fiedler": np.array([np.nan, 3.5])}  # fmt: skip
    fig = report_figure({"last_switch_time": 1.0, "rules": rules}, arrays, member=member)
    lines = fig.axes[0].get_lines()
    labels = {line.get_label() for line in lines}
    want = "b, fiedler: 4 FAILS" if member == 0 else "b, fiedler: 2 holds"
    assert want in labels and f"|(e, delta)|, member {member}" in labels
    assert ("T_epsilon, fiedler: 3.5 s" in labels) is (member == 1)
    np.testing.assert_allclose(lines[0].get_ydata(), err[:, member])
