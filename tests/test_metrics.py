"""Metrics against hand computations (numpy, scipy.spatial.distance.pdist)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _helpers import builtin_graph
from _reference import disagreement_np, shape_error_np
from scipy.spatial.distance import pdist

from flockgp import metrics
from flockgp.simulate import SimResult


@pytest.fixture(params=["triangle", "tetra", "six"])
def traj(request, rng):
    """A synthetic run: R records of a batch of B flocks around the target shape."""
    fw = builtin_graph(request.param)
    R, B = 7, 3
    q = fw.shape.numpy() + rng.normal(0.0, 40.0, (R, B, fw.n, fw.dim))
    v = rng.normal(2.0, 5.0, (R, B, fw.n, fw.dim))
    return fw, q, v


def test_shape_error_and_disagreement(traj):
    fw, q, v = traj
    e = metrics.shape_error(torch.from_numpy(q), fw.edges, fw.distances).numpy()
    np.testing.assert_allclose(e, shape_error_np(q, fw.edges.numpy(), fw.distances.numpy()))
    dl = metrics.velocity_disagreement(torch.from_numpy(v)).numpy()
    np.testing.assert_allclose(dl, disagreement_np(v), rtol=1e-13)
    assert e.shape == dl.shape == q.shape[:2]


def test_lyapunov_by_hand(traj):
    """V = 1/2 |e|^2 + |delta|^2, eq. (23), written out per record and member."""
    fw, q, v = traj
    V = metrics.lyapunov(torch.from_numpy(q), torch.from_numpy(v), fw.edges, fw.distances)
    R, B = q.shape[:2]
    for r in range(R):
        for b in range(B):
            e = [
                np.sum((q[r, b, i] - q[r, b, j]) ** 2) - dk**2
                for (i, j), dk in zip(fw.edges.numpy(), fw.distances.numpy(), strict=True)
            ]
            vbar = v[r, b].mean(0)
            want = 0.5 * np.sum(np.square(e)) + np.sum((v[r, b] - vbar) ** 2)
            assert float(V[r, b]) == pytest.approx(want, rel=1e-12)


def test_mean_velocity_and_neighbour_distance(traj):
    fw, q, v = traj
    mv = metrics.mean_velocity(torch.from_numpy(v)).numpy()
    np.testing.assert_allclose(mv, v.sum(-2) / fw.n, rtol=1e-13)
    md = metrics.mean_neighbour_distance(torch.from_numpy(q), fw.edges).numpy()
    E = fw.edges.numpy()
    want = np.linalg.norm(q[..., E[:, 0], :] - q[..., E[:, 1], :], axis=-1).mean(-1)
    np.testing.assert_allclose(md, want, rtol=1e-13)


def test_min_pairwise_distance_vs_pdist(traj):
    fw, q, _ = traj
    got, scope = metrics.min_pairwise_distance(torch.from_numpy(q), fw.edges)
    assert scope == "all_pairs"
    want = [min(pdist(q[r, b]).min() for r in range(q.shape[0])) for b in range(q.shape[1])]
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-10)


def test_min_pairwise_distance_finds_a_close_non_neighbour(rng):
    """Two agents that share no edge still count (all pairs, not edges)."""
    fw = builtin_graph("six")
    q = np.tile(fw.shape.numpy(), (2, 1, 1, 1))
    q[1, 0, 4] = q[1, 0, 1] + [0.5, 0.0]  # agents 2 and 5 (no edge between them)
    got, _ = metrics.min_pairwise_distance(torch.from_numpy(q), fw.edges)
    assert float(got[0]) == pytest.approx(0.5, rel=1e-9)


@pytest.mark.parametrize("n", [4, 30, 200])
def test_min_pairwise_distance_of_a_far_flock_in_float32(rng, n):
    """A flock 5,000 from the origin with one pair 0.0224 apart, in float32: the distance of
    the recorded float32 positions, to float32 round-off (|x|^2 + |y|^2 - 2 x.y, cdist's
    default beyond 25 points, cancelled it to 0 or to several units)."""
    q = (5000.0 + rng.uniform(0.0, 100.0, (3, 2, n, 2))).astype(np.float32)
    q[:, :, 1] = q[:, :, 0] + np.float32(0.0224)
    got, _ = metrics.min_pairwise_distance(torch.from_numpy(q), torch.tensor([[0, 1]]))
    q64 = q.astype(np.float64)
    want = [min(pdist(q64[r, b]).min() for r in range(3)) for b in range(2)]
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-3)


@pytest.mark.parametrize("batch", [1, 3])
def test_min_pairwise_distance_over_edges_for_large_flocks(rng, batch):
    n = metrics.ALL_PAIRS_MAX_N + 1
    q = rng.normal(0.0, 1000.0, (2, batch, n, 2))
    q[:, -1] *= 10.0  # the last member's edges longer: each member its own minimum
    edges = torch.tensor([[i, i + 1] for i in range(n - 1)])
    got, scope = metrics.min_pairwise_distance(torch.from_numpy(q), edges)
    assert scope == "edges" and got.shape == (batch,)
    want = np.linalg.norm(q[:, :, :-1] - q[:, :, 1:], axis=-1).min(axis=(0, 2))
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-12)


def test_settling_time_on_synthetic_series():
    t = torch.arange(0, 10.01, 0.1, dtype=torch.float64)
    decay = torch.exp(-t)  # <= 1e-3 from t = ln(1000) = 6.908 on: first record 7.0
    bump = decay.clone()
    bump[75] = 0.5  # back above tol at t = 7.5: settles at 7.6
    never = torch.full_like(t, 0.5)
    always = torch.full_like(t, 1e-4)
    late = torch.where(t < 9.95, 1.0, 1e-4)  # only the last record is below: settles at 10.0
    ends_above = decay.clone()
    ends_above[-1] = 1.0
    V = torch.stack([decay, bump, never, always, late, ends_above], 1)
    s = metrics.settling_time(t, V, 1e-3).numpy()
    assert s[0] == pytest.approx(7.0)
    assert s[1] == pytest.approx(7.6)
    assert math.isnan(s[2])
    assert s[3] == pytest.approx(0.0)
    assert s[4] == pytest.approx(10.0)
    assert math.isnan(s[5])


def test_force_rmse_over_second_half(rng):
    t = torch.linspace(0.0, 4.0, 401, dtype=torch.float64)  # a window off by 1e-2 shows
    f_true = rng.normal(0.0, 100.0, (401, 2, 3, 2))
    f_true[:, :, 1] = 0.0  # agent 2 undisturbed
    f_pred = f_true + rng.normal(0.0, 3.0, f_true.shape)
    out = metrics.force_rmse(torch.from_numpy(f_true), torch.from_numpy(f_pred), t)
    half = t.numpy() >= 2.0
    err = (f_true - f_pred)[half]
    assert out["force_rmse"] == pytest.approx(np.sqrt(np.mean(err**2)))
    assert out["force_rms"] == pytest.approx(np.sqrt(np.mean(f_true[half] ** 2)))
    dis = [0, 2]
    assert out["force_rmse_disturbed"] == pytest.approx(np.sqrt(np.mean(err[:, :, dis] ** 2)))
    assert out["force_rms_disturbed"] == pytest.approx(
        np.sqrt(np.mean(f_true[half][:, :, dis] ** 2))
    )


def _result(fw, q, v, t, **kw):
    z = torch.zeros_like(torch.from_numpy(q))
    return SimResult(
        t=t,
        q=torch.from_numpy(q),
        v=torch.from_numpy(v),
        u=z,
        f_true=z,
        f_pred=z,
        f_std=z,
        framework=fw,
        controller="nominal",
        steps=60,
        wall_time_s=2.0,
        **kw,
    )


def test_summary_by_hand(traj):
    fw, q, v = traj
    t = torch.linspace(0.0, 0.6, q.shape[0], dtype=torch.float64)
    s = metrics.summary(_result(fw, q, v, t), settle_tol=1e-3)
    E, dist = fw.edges.numpy(), fw.distances.numpy()
    e = shape_error_np(q, E, dist)
    dl = disagreement_np(v)
    V = 0.5 * e**2 + dl**2
    vbar = v.mean(-2)
    assert s["shape_error_initial"] == pytest.approx(e[0].mean())
    assert s["shape_error_final"] == pytest.approx(e[-1].mean())
    assert s["velocity_disagreement_initial"] == pytest.approx(dl[0].mean())
    assert s["velocity_disagreement_final"] == pytest.approx(dl[-1].mean())
    assert s["lyapunov_final"] == pytest.approx(V[-1].mean())
    assert s["lyapunov_normalized_final"] == pytest.approx((V[-1] / V[0]).mean())
    drift = np.linalg.norm(vbar[-1] - vbar[0], axis=-1).mean()
    assert s["mean_velocity_drift"] == pytest.approx(drift)
    mind = np.mean([min(pdist(q[r, b]).min() for r in range(len(q))) for b in range(q.shape[1])])
    assert s["min_distance"] == pytest.approx(mind)
    assert s["min_desired_distance"] == pytest.approx(dist.min())
    assert s["settling_time"] is None  # random data never settle
    assert s["t_final"] == pytest.approx(0.6)
    assert s["steps_per_s"] == pytest.approx(30.0)
    assert s["batch"] == q.shape[1]
    assert s["diverged"] is False and s["diverged_at"] is None
    assert s["status"] == "ok" and s["error"] is None and s["stopped_at"] is None
    assert s["controller"] == "nominal"
    assert s["force_rmse"] == 0.0
    # every objective a sweep may name is a key of the summary (the disturbed-agent RMSE only
    # where some agent is disturbed: here f_true = 0)
    assert set(metrics.OBJECTIVES) - {"force_rmse_disturbed"} <= set(s)
    assert "force_rmse_disturbed" not in s


def test_objectives_are_the_enum():
    assert metrics.OBJECTIVES == tuple(o.value for o in metrics.Objective)
    assert len(set(metrics.OBJECTIVES)) == len(metrics.OBJECTIVES)
    assert metrics.Objective("settling_time") is metrics.Objective.settling_time


@pytest.mark.parametrize(
    "status,stopped_at,error",
    [("diverged", 0.4, None), ("failed", 0.3, "agent 2, batch member 0, output y")],
)
def test_summary_of_a_stopped_run(traj, status, stopped_at, error):
    fw, q, v = traj
    t = torch.linspace(0.0, 0.6, q.shape[0], dtype=torch.float64)
    res = _result(fw, q, v, t, status=status, stopped_at=stopped_at, error=error)
    assert res.diverged == (status == "diverged")
    assert res.diverged_at == (stopped_at if status == "diverged" else None)
    s = metrics.summary(res)
    assert (s["status"], s["stopped_at"], s["error"]) == (status, stopped_at, error)
    assert s["diverged"] is (status == "diverged")
    assert s["diverged_at"] == (stopped_at if status == "diverged" else None)


def test_series_normalized_lyapunov(traj):
    fw, q, v = traj
    t = torch.linspace(0.0, 1.0, q.shape[0], dtype=torch.float64)
    s = metrics.series(_result(fw, q, v, t))
    V = s["lyapunov"].numpy()
    np.testing.assert_allclose(s["lyapunov_normalized"].numpy(), V / V[:1], rtol=1e-13)
    np.testing.assert_allclose(s["lyapunov_normalized"].numpy()[0], 1.0)


# ------------------------------------------------------------------ per-member values
def test_summary_members_by_hand(traj):
    """``members`` holds each batch member's value, and each scalar is their mean."""
    fw, q, v = traj
    q, v = q.copy(), v.copy()
    q[3:, 0], v[3:, 0] = fw.shape.numpy(), 1.5  # member 0 at rest in formation from record 3
    t = torch.linspace(0.0, 0.6, q.shape[0], dtype=torch.float64)
    s = metrics.summary(_result(fw, q, v, t), settle_tol=1e-3)
    e = shape_error_np(q, fw.edges.numpy(), fw.distances.numpy())
    dl = disagreement_np(v)
    V = 0.5 * e**2 + dl**2
    vbar = v.mean(-2)
    B = q.shape[1]
    want = {
        "shape_error_initial": e[0],
        "shape_error_final": e[-1],
        "velocity_disagreement_initial": dl[0],
        "velocity_disagreement_final": dl[-1],
        "lyapunov_final": V[-1],
        "lyapunov_normalized_final": V[-1] / V[0],
        "mean_velocity_drift": np.linalg.norm(vbar[-1] - vbar[0], axis=-1),
        "mean_neighbour_distance_final": np.linalg.norm(
            q[-1][:, fw.edges[:, 0]] - q[-1][:, fw.edges[:, 1]], axis=-1
        ).mean(-1),
        "min_distance": [min(pdist(q[r, b]).min() for r in range(len(q))) for b in range(B)],
    }
    members = s["members"]
    for key, values in want.items():
        assert len(members[key]) == B, key
        np.testing.assert_allclose(members[key], values, rtol=1e-12, atol=1e-12, err_msg=key)
        assert s[key] == pytest.approx(np.mean(values), rel=1e-12, abs=1e-12), key
    assert members["settling_time"] == [pytest.approx(float(t[3]))] + [None] * (B - 1)
    assert s["settling_time"] is None  # not every member settled
    assert members["force_rmse"] == [0.0] * B and "force_rmse_disturbed" not in members


@pytest.mark.parametrize("B", [1, 4])
def test_force_rmse_members_vs_numpy(rng, B):
    t = torch.linspace(0.0, 4.0, 401, dtype=torch.float64)  # a window off by 1e-2 shows
    f_true = rng.normal(0.0, 100.0, (401, B, 3, 2))
    f_true[:, :, 1] = 0.0  # agent 2 undisturbed
    f_pred = f_true + rng.normal(0.0, 3.0, f_true.shape) * np.arange(1, B + 1)[:, None, None]
    ft, fp = torch.from_numpy(f_true), torch.from_numpy(f_pred)
    got = {k: x.numpy() for k, x in metrics.force_rmse_members(ft, fp, t).items()}
    half = t.numpy() >= 2.0
    err, tr = (f_true - f_pred)[half], f_true[half]
    dis = [0, 2]
    np.testing.assert_allclose(got["force_rmse"], np.sqrt((err**2).mean(axis=(0, 2, 3))))
    np.testing.assert_allclose(got["force_rms"], np.sqrt((tr**2).mean(axis=(0, 2, 3))))
    rmse_d = np.sqrt((err[:, :, dis] ** 2).mean(axis=(0, 2, 3)))
    rms_d = np.sqrt((tr[:, :, dis] ** 2).mean(axis=(0, 2, 3)))
    np.testing.assert_allclose(got["force_rmse_disturbed"], rmse_d)
    np.testing.assert_allclose(got["force_error_relative"], rmse_d / rms_d)
    if B == 1:  # one member: its RMS is the pooled one
        pooled = metrics.force_rmse(ft, fp, t)
        for key in ("force_rmse", "force_rms", "force_rmse_disturbed", "force_error_relative"):
            assert got[key][0] == pytest.approx(pooled[key], rel=1e-13)


@pytest.mark.parametrize(
    ("key", "want"),
    [("velocity_disagreement_final", "x [length/s]"), ("shape_error_final", "x [length^2]"),
     ("force_rmse_disturbed", "x [length/s^2]"), ("settling_time", "x [s]"),
     ("lyapunov_normalized_final", "x"), ("gp.fit_time_s", "x")],
)  # fmt: skip
def test_a_metric_is_named_with_its_unit(key, want):
    """The units are those of the summary's own metrics (a key that is none is a typo)."""
    assert set(metrics.UNITS) <= set(metrics.OBJECTIVES)
    assert metrics.with_unit("x", key) == want
