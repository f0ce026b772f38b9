"""Figures: every axis labelled, legends for agents, start, end and desired shape, one style per
variant, the batch member named; and the backend is never touched (see test_imports)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from flockgp.run import compose, run_variants
from flockgp.viz import figures


@pytest.fixture(scope="module", params=["triangle", "tetra"])
def runs(request):
    cfg = compose(
        [f"graph={request.param}", "sim.T=0.3", "sim.batch=2", "compare=[known,nominal]"]
        + ["gp.budget=8", "gp.fit.iters=3", "gp.fit.warm_iters=1", "figures=false"]
    )
    return run_variants(cfg)


def _figures(runs):
    results = {name: r.result for name, r in runs.items()}
    return {
        **figures.run_figures(results["learning"], "a title"),
        **figures.compare_figures(results),
    }


def test_every_axis_is_labelled(runs):
    figs = _figures(runs)
    assert set(figs) == {"trajectories", "metrics", "forces", "compare_trajectories",
                         "compare_metrics"}  # fmt: skip
    for name, fig in figs.items():
        for ax in fig.axes:
            assert ax.get_xlabel() and ax.get_ylabel(), (name, ax.get_title())
            if hasattr(ax, "get_zlabel"):
                assert ax.get_zlabel(), name


def test_axes_carry_units_not_placeholders(runs):
    """Lengths, speeds and accelerations in the scenario's units, never "(position)"."""
    units = {figures.LENGTH, figures.SPEED, figures.ACCELERATION}
    for name, fig in _figures(runs).items():
        for ax in fig.axes:
            for label in (ax.get_xlabel(), ax.get_ylabel()):
                assert not any(w in label for w in ("(position)", "(velocity)", "(distance")), label
                if label not in ("t [s]", "V / V(0)"):
                    assert any(f"[{u}" in label for u in units), (name, label)


def test_the_forces_bands_are_named_as_the_legend_names_them(runs):
    """The forces figure's bands are the posterior's +-2 sigma, not the batch's min-max."""
    fig = figures.forces_figure(runs["learning"].result, "t")
    assert "batch member 0 of 2" in fig.get_suptitle() and "min-max" not in fig.get_suptitle()


def test_the_forces_scale_leaves_out_the_prediction_before_any_data():
    """The prediction's zero at t = 0 does not stretch a panel's y range; the real force and
    the prediction from its first data do set it."""
    import numpy as np

    real = np.full(50, 300.0) + np.linspace(0, 10, 50)
    pred = np.concatenate([[0.0, 0.0], real[2:] + 1.0])
    lo, hi = figures._force_limits(real, pred)
    assert 280 < lo < 300 and 311 < hi < 320
    assert figures._force_limits(np.zeros(5), np.zeros(5)) == (-1.0, 1.0)
    # a diverged run's last records: NaN and inf are left out of the range
    lo, hi = figures._force_limits(np.array([1.0, 2.0, np.nan]), np.array([0.0, 1.5, np.inf]))
    assert np.isfinite([lo, hi]).all() and lo < 1.0 and hi > 2.0
    assert figures._force_limits(np.full(3, np.nan), np.full(3, np.nan)) == (-1.0, 1.0)


@pytest.mark.parametrize(("spike", "title"), [
    (None, "agent 1: f_x"),  # nothing leaves the axis
    ("band", "agent 1: f_x\noff the axis in t = 0.1-0.3 s"),  # +-2 sigma wider than the forces
    ("mean", "agent 1: f_x\noff the axis in t = 0-0.2 s"),  # the prediction before data
    ("late", "agent 1: f_x\noff the axis in t = 0.6-0.7 s"),  # a mid-run excursion alone
    ("two", "agent 1: f_x\noff the axis in t = 0.1 s and 1 more"),
    ("three", "agent 1: f_x\noff the axis in t = 0.1 s and 2 more"),
    ("nan", "agent 1: f_x\noff the axis in t = 0.9-1 s"),  # a diverged run's last records
])  # fmt: skip
def test_a_forces_panel_says_when_its_prediction_leaves_the_axis(spike, title):
    """The y range is the forces' (:func:`figures._force_limits`); where the prediction or its
    +-2 sigma band leaves it (an early transient, or a later excursion), the panel's title
    gives the times of those records, span by span: a mid-run excursion does not read as if
    it lasted from the start."""
    import torch

    t = torch.linspace(0.0, 1.0, 11, dtype=torch.float64)
    f = torch.ones(11, 1, 1, 1, dtype=torch.float64)  # (R, B, n, d): agent 1, f_x = 1
    mu, sd = f.clone(), torch.full_like(f, 1e-3)
    if spike == "band":
        sd[1:4] = 10.0  # up to t = 0.3 s
    elif spike == "late":
        sd[6:8] = 10.0
    elif spike == "two":
        sd[1], sd[6:8] = 10.0, 10.0
    elif spike == "three":
        sd[1], sd[4], sd[9] = 10.0, 10.0, 10.0
    elif spike == "nan":
        mu[9:] = float("nan")
    elif spike == "mean":  # f = 300: the prediction's 0 before its first data (t = 0.3 s)
        f, mu = 300.0 * f, 300.0 * mu
        mu[:3] = 0.0
    res = SimpleNamespace(f_true=f, f_pred=mu, f_std=sd, t=t, q=torch.zeros(11, 1, 1, 1))
    fig = figures.forces_figure(res, "t")
    assert fig.axes[0].get_title() == title


@pytest.mark.parametrize(("index", "gap", "expected", "spacing"), [
    ([3], 0.0, "t = 0.3 s", 0.1),
    ([0, 1, 2, 5, 6], 0.0, "t = 0-0.2, 0.5-0.6 s", 0.1),
    ([0, 1, 2, 5, 6], 0.25, "t = 0-0.6 s", 0.1),  # 0.3 s apart: joined
    ([0, 1, 2, 5, 6, 120], 1.0, "t = 0-0.6, 12 s", 0.1),
    ([0, 4, 8, 12, 150], 0.0, "t = 0, 0.4 s and 3 more", 0.1),
    ([1000, 1001, 1002], 0.0, "t = 10-10.02 s", 0.01),  # the spacing's decimals
    ([1234, 1235, 1240], 5.0, "t = 1234-1240 s", 1.0),
])  # fmt: skip
def test_off_axis_records_are_told_as_windows(index, gap, expected, spacing):
    """Records ``spacing`` apart: consecutive ones form a window, and windows at most ``gap``
    apart join; the first two are named, then how many more, to the spacing's decimals."""
    import numpy as np

    t = np.arange(2001) * spacing
    assert figures._spans(t, np.array(index), gap=gap) == expected


def test_u_and_f_are_told_apart_in_the_legend(runs):
    ax = figures.metrics_figure(runs["learning"].result).axes[5]
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "|u_i|" in texts and "|f_i| (disturbed)" in texts


@pytest.mark.parametrize(
    ("limits", "panels", "tall"),
    [([(0, 1000), (-10000, 0)], 3, True), ([(0, 10000), (0, 1000)], 2, False),
     ([(0, 1), (0, 1)], 1, None), ([(0, 1), (0, 1), (0, 1)], 3, None),
     ([(5, 5), (5, 5)], 2, None), ([(0, float("nan")), (0, 1)], 2, None)],
)  # fmt: skip
def test_comparison_panels_take_the_shape_of_the_flocks_extent(limits, panels, tall):
    width, height = figures._compare_size(limits, panels)
    legend = 1.6 if len(limits) == 3 else 1.8
    panel = (width - legend) / panels
    if tall is True:
        assert panel < height / 2
    elif tall is False:
        assert panel > height
    assert width <= 6.0 * panels + legend and height <= 5.6


def test_the_comparison_has_one_legend_outside_its_panels(runs):
    fig = _figures(runs)["compare_trajectories"]
    assert len(fig.legends) == 1 and all(ax.get_legend() is None for ax in fig.axes)


def test_trajectory_legend_names_agents_start_end_and_shape(runs):
    fig = figures.trajectories_figure(runs["learning"].result)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    n = runs["learning"].result.framework.n
    assert labels == [f"agent {i + 1}" for i in range(n)] + [
        "start",
        "final formation",
        "desired shape",
    ]


def test_each_variant_keeps_its_style(runs):
    fig = _figures(runs)["compare_metrics"]
    for line in fig.axes[0].get_lines():
        color, style = figures.VARIANT_STYLE[line.get_label()]
        assert matplotlib_color(line.get_color()) == matplotlib_color(color)
        assert line.get_linestyle() == {"-": "-", ":": ":", "--": "--"}[style]


def matplotlib_color(c):
    from matplotlib.colors import to_rgba

    return to_rgba(c)


def test_batch_member_is_named_and_panels_share_a_scale(runs):
    figs = _figures(runs)
    assert "batch member 0 of 2" in figs["metrics"].get_suptitle()
    axes = figs["compare_trajectories"].axes
    assert len({ax.get_xlim() for ax in axes}) == 1 and len({ax.get_ylim() for ax in axes}) == 1


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("mirror", [False, True])
def test_align_shape_against_scipy(dim, mirror):
    """The fitted target is scipy's orthogonal Procrustes fit (reflections allowed: the
    distances fix a shape only up to them); a mirrored, rotated copy is matched exactly."""
    import numpy as np
    from scipy.linalg import orthogonal_procrustes
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(dim)
    shape = rng.normal(size=(5, dim)) * 100
    Q = Rotation.random(random_state=1).as_matrix()[:dim, :dim] if dim == 3 else None
    if Q is None:
        a = 0.7
        Q = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    if mirror:
        Q = Q @ np.diag([1.0] * (dim - 1) + [-1.0])
    q = shape @ Q.T + 40.0
    got = figures.align_shape(shape, q)
    np.testing.assert_allclose(got, q, atol=1e-9)  # exact, mirror or not
    noisy = q + rng.normal(size=q.shape)
    s = shape - shape.mean(0)
    R, _ = orthogonal_procrustes(s, noisy - noisy.mean(0))
    np.testing.assert_allclose(figures.align_shape(shape, noisy), s @ R + noisy.mean(0), atol=1e-9)
