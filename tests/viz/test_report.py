"""The figures of a sweep's report (flockgp.viz.report) on hand-made sweep dirs: the layout
of the swept keys, a line per value of the other key, a log axis beyond a decade."""

from __future__ import annotations

import numpy as np
import pytest
from _sweeps import make_job, run_metrics
from matplotlib.figure import Figure

from flockgp.study import report
from flockgp.viz import report as report_figures


@pytest.mark.parametrize("budgets,scale", [((25, 50, 100, 200), "linear"), ((25, 100, 400), "log")])
def test_figures_use_a_log_axis_beyond_a_decade(tmp_path, budgets, scale):
    for i, b in enumerate(budgets):
        for j, kernel in enumerate(("rbf", "matern")):
            make_job(tmp_path, f"{i}{j}", [f"kernel={kernel}", f"gp.budget={b}"],
                     run_metrics({"shape_error_final": [1.0 / b, 2.0 / b]}))  # fmt: skip
    swept, rows = report.aggregate(report.jobs(tmp_path), ["shape_error_final"])
    layout = report_figures.figure_layout(swept, rows)
    assert layout == ("gp.budget", True, ["kernel"])  # numeric x, a line per kernel
    ax = Figure().add_subplot()
    drawn = report_figures._draw(ax, "shape_error_final", "t", rows, layout, ["C0", "C1"])
    assert sorted(h.get_label() for h in drawn) == ["kernel=matern", "kernel=rbf"]
    assert ax.get_xscale() == scale
    for h in drawn:  # each line: the means over the seeds at each budget
        x, y = h.get_data()
        np.testing.assert_allclose(x, sorted(budgets))
        np.testing.assert_allclose(y, [1.5 / b for b in sorted(budgets)])


@pytest.mark.parametrize(
    ("graphs", "budgets", "grid"),
    [(("tetra",), (10, 25), None), (("tetra", "six"), (10,), None),
     (("tetra", "six"), (10, 25, 50), (2, 3))],
    ids=["budget-colours", "graph-colours", "graph-by-budget"],
)  # fmt: skip
def test_too_many_lines_get_a_panel_per_facet_value(tmp_path, graphs, budgets, grid):
    """x = the threshold; with three rules and more than one other swept key (graph x budget
    x rule) the lines would not fit one panel (collapsed into points): each (graph, budget)
    gets its own panel, rows by graph, columns by budget, a line per rule in each, its means
    those of its own jobs. With one other key besides the rule (6 lines: a colour per value
    and a marker per rule), one panel holds them."""
    rules = ("loo", "oldest", "largest_std")
    n = 0
    for g in graphs:
        for b in budgets:
            for r, rule in enumerate(rules):
                for t in (1, 2, 3, 4):
                    over = [f"graph={g}", f"gp.budget={b}", f"gp.data.threshold={t}",
                            f"gp.data.replace={rule}"]  # fmt: skip
                    value = b * (1 + r) * t * (2 if g == "six" else 1)
                    make_job(tmp_path, str(n), over, run_metrics({"mean_velocity_drift": [value]}))
                    n += 1
    swept, rows = report.aggregate(report.jobs(tmp_path), ["mean_velocity_drift"])
    layout = report_figures.figure_layout(swept, rows)
    assert layout[0] == "gp.data.threshold"
    n_rows, n_cols, panels = report_figures._panels(rows, layout)
    if grid is None:
        assert report_figures.facets(rows, layout) == [] and len(panels) == 1
        return
    assert (n_rows, n_cols) == grid
    assert report_figures.facets(rows, layout) == ["graph", "gp.budget"]
    for suffix, sub, lay in panels:
        assert lay[2] == ["gp.data.replace"]
        ax = Figure().add_subplot()
        drawn = report_figures._draw(ax, "mean_velocity_drift", "t", sub, lay, ["C0", "C1", "C2"])
        assert sorted(h.get_label() for h in drawn) == sorted(f"gp.data.replace={r}" for r in rules)
        g = next(r.setting["graph"] for r in sub)
        b = float(next(r.setting["gp.budget"] for r in sub))
        assert suffix == f" (graph={g}, gp.budget={b:g})"
        for h in drawn:
            rule = h.get_label().split("=")[1]
            x, y = h.get_data()
            want = [b * (1 + rules.index(rule)) * t * (2 if g == "six" else 1) for t in x]
            np.testing.assert_allclose(y, want)
    paths = report_figures.save_report_figures(tmp_path, swept, rows, ["mean_velocity_drift"], {})
    assert [p.name for p in paths] == ["summary_mean_velocity_drift.png", "summary.png"]


@pytest.mark.parametrize(
    "failed", [(), (("six", 10, "oldest"),)], ids=["all-ok", "one-line-missing"]
)
def test_facet_panels_share_colours_scale_and_one_nominal(tmp_path, failed):
    """Across the panels of a faceted figure a rule keeps its colour (also where one panel
    lacks a rule's line because its jobs failed), the y scale is one for all panels of the
    metric, and the nominal law is drawn once per panel, in grey, its legend entry last, also
    where a failed job leaves the groups' nominal points of unequal length."""
    rules = ("loo", "oldest", "largest_std")
    n = 0
    for g in ("tetra", "six"):
        for b in (10, 25):
            for rule in rules:
                for t in (1, 2, 3):
                    over = [f"graph={g}", f"gp.budget={b}", f"gp.data.threshold={t}",
                            f"gp.data.replace={rule}"]  # fmt: skip
                    nominal = {"mean_velocity_drift": 500.0 if g == "six" else 160.0}
                    metrics = run_metrics(
                        {"mean_velocity_drift": [b * t**3 * (1 + rules.index(rule))]},
                        nominal=nominal,
                    )
                    if (g, b, rule) in failed and t == 2:
                        make_job(tmp_path, str(n), over, error={"type": "X", "message": "x"})
                    elif (g, b, rule) not in failed or t != 2:
                        make_job(tmp_path, str(n), over, metrics)
                    n += 1
    swept, rows = report.aggregate(report.jobs(tmp_path), ["mean_velocity_drift"])
    layout = report_figures.figure_layout(swept, rows)
    _, _, panels = report_figures._panels(rows, layout)
    assert len(panels) == 4
    colors = report_figures._colors(10)
    shared = report_figures._shared(panels, ["mean_velocity_drift"], colors)
    style, logy = shared["mean_velocity_drift"]
    assert bool(logy) is True  # means from 10 to 2025: one scale for all panels
    seen = {}
    for suffix, sub, lay in panels:
        ax = Figure().add_subplot()
        drawn = report_figures._draw(ax, "mean_velocity_drift", "t", sub, lay, colors, suffix,
                                     style, logy)  # fmt: skip
        assert ax.get_yscale() == "log"
        labels = [h.get_label() for h in drawn]
        assert labels.count("nominal") == 1 and labels[-1] == "nominal"
        assert not any("(nominal)" in label for label in labels)
        for h in drawn:
            seen.setdefault(h.get_label(), h.get_color())
            assert h.get_color() == seen[h.get_label()], (suffix, h.get_label())
    assert len(seen) == 4  # the three rules and the nominal law


@pytest.mark.parametrize("special", ["inf", "nan"])
def test_a_swept_inf_or_nan_is_a_category_with_every_point_drawn(tmp_path, special):
    """acquire_until=0.1,0.2,inf: not a numeric axis (inf has no place on one): three
    categories, every mean drawn at its own tick, labelled as written."""
    values = {"0.1": 11.0, "0.2": 13.0, special: 7.5}
    for i, (v, y) in enumerate(values.items()):
        make_job(tmp_path, i, [f"gp.data.acquire_until={v}"], run_metrics({"drift": [y]}))
    swept, rows = report.aggregate(report.jobs(tmp_path), ["drift"])
    layout = report_figures.figure_layout(swept, rows)
    assert layout == ("gp.data.acquire_until", False, [])
    ax = Figure().add_subplot()
    (h,) = report_figures._draw(ax, "drift", "drift", rows, layout, ["C0"])
    ys = h.lines[0].get_ydata()
    np.testing.assert_allclose(ys, list(values.values()))  # 0.1, 0.2, then the special value
    assert [t.get_text() for t in ax.get_xticklabels()] == list(values)
    assert ax.get_xlabel() == "gp.data.acquire_until"


@pytest.mark.parametrize("x_numeric", [True, False])
def test_values_that_agree_to_four_digits_keep_lines_and_rows_apart(tmp_path, x_numeric):
    """Two noise levels equal to 4 significant digits: two lines, labelled as written, and
    two table rows that show them so (shortened, they would merge into one zig-zag line)."""
    a, b = "0.123456789", "0.123456781"
    xs = (1, 2, 3) if x_numeric else ("rbf", "matern")
    for i, noise in enumerate((a, b)):
        for j, x in enumerate(xs):
            key = "controller.k_v" if x_numeric else "kernel"
            make_job(tmp_path, f"{i}{j}", [f"gp.model.noise_std={noise}", f"{key}={x}"],
                     run_metrics({"drift": [10.0 * (i + 1) + j]}))  # fmt: skip
    swept, rows = report.aggregate(report.jobs(tmp_path), ["drift"])
    layout = report_figures.figure_layout(swept, rows)
    groups, collapsed = report_figures._groups(rows, layout[2])
    assert not collapsed
    if x_numeric:
        assert sorted(groups) == [f"gp.model.noise_std={b}", f"gp.model.noise_std={a}"]
        assert all(len(g) == 3 for g in groups.values())
    else:  # kernel on x, the noise levels are the lines; or the reverse: either keeps them
        assert len(groups) == 2
    report.write(tmp_path, ["drift"], figures=False)
    md = (tmp_path / "summary.md").read_text()
    assert md.count(f"| {a} |") == len(xs) and md.count(f"| {b} |") == len(xs)


def test_nan_sorts_after_every_number_and_before_words():
    from flockgp.study.values import sort_key

    values = ["nan", "b", "inf", "-1", "0.5", "a", "-inf"]
    for _ in range(3):  # whatever order they come in
        assert sorted(values, key=sort_key) == ["-inf", "-1", "0.5", "inf", "nan", "a", "b"]
        values = values[1:] + values[:1]


@pytest.mark.parametrize(
    ("about", "lines"),
    [
        ("", []),
        ("graph tetra, disturbance tetra; sim.T=2", ["graph tetra, disturbance tetra; sim.T=2"]),
        ("a\nbudget not filled: " + "; ".join(["gp.budget=400: at most 80 points"] * 6),
         ["a", "budget not filled: " + "; ".join(["gp.budget=400: at most 80 points"] * 3)
          + ";"]),  # wrapped at 40 characters per column of panels (3 here)
    ],
)  # fmt: skip
@pytest.mark.parametrize("members", [0, 1, 2])
def test_summary_png_is_titled_with_what_every_job_shares(
    tmp_path, monkeypatch, about, lines, members
):
    """... and says "mean ± std" only where a setting pooled more than one sample."""
    saved = {}
    monkeypatch.setattr(
        report_figures, "_save", lambda fig, path: saved.setdefault(path.name, fig) and path
    )
    for i, b in enumerate((10, 25)):
        values = {k: [1.0 + i + j for j in range(members)] for k in report.DEFAULT_KEYS[:3]}
        status = "ok" if members else "diverged"  # none pooled
        make_job(tmp_path, i, [f"gp.budget={b}"], run_metrics(values, status, fit_time=0.5))
    swept, rows = report.aggregate(report.jobs(tmp_path), report.DEFAULT_KEYS[:3])
    report_figures.save_report_figures(tmp_path, swept, rows, report.DEFAULT_KEYS[:3], {}, about)
    title = saved["summary.png"].get_suptitle().split("\n")
    spread = {0: "no run ended ok", 1: "one sample per setting"}.get(
        members, "mean ± std over seeds and batch members"
    )
    assert title[0] == f"{tmp_path.name}: {spread}"
    assert title[1 : 1 + len(lines)] == lines and len(title) >= 1 + len(lines)
    assert all(len(t) <= 120 for t in title[1:])


@pytest.mark.parametrize("agree", [True, False])
def test_each_controller_run_beside_is_a_line_of_its_own_drawn_once_where_groups_agree(
    tmp_path, agree
):
    """compare=[known,nominal] over two kernels: the oracle dotted and the nominal law dashed,
    each one line (its own colour) where its values do not depend on the kernel, else one per
    kernel named "<kernel> (<controller>)"; their legend entries after the kernels'."""
    n = 0
    for kernel in ("rbf", "matern"):
        for b in (10, 25, 50):
            known = 2.0 * b + (0 if agree or kernel == "rbf" else 1)
            compare = {"known": run_metrics({"mean_velocity_drift": [known]}),
                       "nominal": run_metrics({"mean_velocity_drift": [300.0]})}  # fmt: skip
            m = run_metrics({"mean_velocity_drift": [b + (kernel == "rbf")]}, compare=compare)
            make_job(tmp_path, n, [f"kernel={kernel}", f"gp.budget={b}"], m)
            n += 1
    swept, rows = report.aggregate(report.jobs(tmp_path), ["mean_velocity_drift"])
    layout = report_figures.figure_layout(swept, rows)
    ax = Figure().add_subplot()
    drawn = report_figures._draw(ax, "mean_velocity_drift", "drift", rows, layout, ["C0", "C1"])
    labels = [h.get_label() for h in report_figures._legend_handles(drawn, ["known", "nominal"])]
    known = ["known"] if agree else ["kernel=matern (known)", "kernel=rbf (known)"]
    assert labels == ["kernel=matern", "kernel=rbf", *known, "nominal"]
    lines = {h.get_label(): h for h in drawn}
    assert lines["nominal"].get_linestyle() == "--"
    assert all(lines[k].get_linestyle() == ":" for k in known)
    if agree:
        assert lines["known"].get_color() == "tab:green"
        np.testing.assert_array_equal(lines["known"].get_ydata(), [20.0, 50.0, 100.0])


@pytest.mark.parametrize("numeric", [True, False], ids=["budget", "kernel"])
def test_a_setting_without_a_point_says_what_became_of_its_jobs(tmp_path, numeric):
    """Where every job of a setting diverged (or ended ok without the metric), its x tick is
    not left blank: the axis says "2 diverged", "1 crashed, 1 ok, no value"; settings
    with a point say nothing."""
    values = ("10", "25", "50") if numeric else ("matern", "rbf", "rq")
    key = "gp.budget" if numeric else "kernel"
    n = 0
    for i, v in enumerate(values):
        for seed in (0, 1):
            over = [f"{key}={v}", f"seed={seed}"]
            if i == 1:
                make_job(tmp_path, n, over, run_metrics({"mean_velocity_drift": [1.0]}, "diverged"))
            elif i == 2 and seed == 0:
                make_job(tmp_path, n, over, error={"type": "X", "message": "x"})
            elif i == 2:
                make_job(tmp_path, n, over, run_metrics({"final_error_norm": [1.0]}))
            else:
                make_job(tmp_path, n, over, run_metrics({"mean_velocity_drift": [3.0 + seed]}))
            n += 1
    swept, rows = report.aggregate(report.jobs(tmp_path), ["mean_velocity_drift"])
    layout = report_figures.figure_layout(swept, rows)
    ax = Figure().add_subplot()
    report_figures._draw(ax, "mean_velocity_drift", "drift", rows, layout, ["C0"])
    notes = {float(t.get_position()[0]): t.get_text() for t in ax.texts}
    at = [float(v) for v in values] if numeric else [0.0, 1.0, 2.0]
    assert notes == {at[1]: "2 diverged", at[2]: "1 crashed, 1 ok, no value"}
    lo, hi = ax.get_xlim()  # every note inside the axes, the last x's too (no point there)
    assert lo < min(at) and max(at) < hi


@pytest.mark.parametrize("count", [4, 14], ids=["ticks", "many"])
def test_an_x_without_a_point_at_either_end_is_inside_the_axes(tmp_path, count):
    """sim.T swept over ``count`` values, the first and the last without a point (one
    crashed, one diverged): the view widens to hold both notes, with the x axis' ticks set
    (at most 12 values) or not, on a log axis (a linear one: the test above)."""
    values = [4**i for i in range(count)]
    for i, v in enumerate(values):
        if i == 0:
            make_job(tmp_path, i, [f"sim.T={v}"], error={"type": "X", "message": "x"})
        elif i == count - 1:
            make_job(tmp_path, i, [f"sim.T={v}"], run_metrics({"drift": [1.0]}, "diverged"))
        else:
            make_job(tmp_path, i, [f"sim.T={v}"], run_metrics({"drift": [float(i)]}))
    swept, rows = report.aggregate(report.jobs(tmp_path), ["drift"])
    ax = Figure().add_subplot()
    report_figures._draw(ax, "drift", "drift", rows, report_figures.figure_layout(swept, rows),
                         ["C0"])  # fmt: skip
    assert ax.get_xscale() == "log"
    lo, hi = ax.get_xlim()
    assert lo < values[0] and values[-1] < hi
    assert sorted(t.get_text() for t in ax.texts) == ["1 crashed", "1 diverged"]


def test_a_panel_without_any_point_says_what_became_of_all_its_jobs(tmp_path):
    """Every job diverged or never settled: the panel says "no samples" and the outcomes,
    once."""
    make_job(tmp_path, 0, ["sim.T=1"], run_metrics({"drift": [1.0]}, "diverged"))
    make_job(tmp_path, 1, ["sim.T=2"], run_metrics({"drift": [1.0]}))
    swept, rows = report.aggregate(report.jobs(tmp_path), ["settling_time"])
    ax = Figure().add_subplot()
    layout = report_figures.figure_layout(swept, rows)
    assert report_figures._draw(ax, "settling_time", "settling", rows, layout, ["C0"]) == []
    assert [t.get_text() for t in ax.texts] == ["no samples\n(1 diverged, 1 ok, never settled)"]
