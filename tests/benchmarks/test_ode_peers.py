"""benchmarks/ode_peers.py: rows well formed at size "tiny", and the correctness behind them:
flockgp's RK4 equals torchdiffeq's and torchode's classical RK4 on the same field, and
solve_ivp at the stated tolerance is as accurate as it says against a tight reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from benchmarks import ode_peers as op

#: one worker runs the module: its module fixture is made once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("ode_peers")


def _has(*modules: str) -> bool:
    try:
        for name in modules:
            __import__(name)
    except ImportError:
        return False
    return True


TORCH_PEERS = _has("torchdiffeq", "torchode")


@pytest.fixture(scope="module")
def rows():
    return op.run("tiny")


def _finite_positive(x) -> bool:
    return x is not None and math.isfinite(x) and x > 0


def test_rows_well_formed(rows):
    assert len(rows) == (7 if TORCH_PEERS else 2)
    for row in rows:
        assert row.benchmark == "ode_peers"
        assert row.peer and row.target and row.notes
        if row.metric == "-":  # a peer that is not installed: said so, not crashed
            assert "not available" in row.notes
            continue
        assert _finite_positive(row.flockgp), row
        assert _finite_positive(row.peer_value), row
        assert _finite_positive(row.ratio), row
        assert isinstance(row.met, bool)
        d = row.as_dict()
        assert d["ratio"] == row.ratio


def test_scipy_tolerance_matched_and_met(rows):
    row = rows[0]
    assert "scipy" in row.peer
    x = row.extra
    assert x["scipy_method"] in ("RK45", "DOP853")
    assert x["scipy_rtol"] == x["scipy_atol"] and x["scipy_rtol"] in op.TOLERANCES
    # the numpy field is flockgp's field
    assert x["field_max_diff"] <= 1e-10 * x["ref_scale"]
    # matched: no less accurate than RK4 at dt = 1e-3 ...
    assert 0 < x["scipy_err"] <= x["rk4_err"]
    # ... and within its stated tolerance of the tight reference
    assert x["scipy_err"] <= x["scipy_rtol"] * x["ref_scale"] + x["scipy_atol"]
    assert x["rk4_err"] < 1e-7 * x["ref_scale"]  # RK4 at dt = 1e-3 is accurate here
    assert x["scipy_timed_scenarios"] < x["scenarios"] and "extrapolated" in row.notes


def test_scipy_tolerance_holds_on_another_scenario(rows):
    """A scenario that took no part in the matching, at the stated method and tolerance."""
    x = rows[0].extra
    steps = x["steps"]
    loop = op.tetra_loop(op.BATCH, steps)
    fun = op.NumpyField(loop.fw, loop.dist, *op.gains())
    t_eval = op.record_grid(steps).numpy()
    b = x["ref_scenarios"] + 3
    y0 = op.scenario(loop.x0, b)
    ref, _ = op.solve_scipy(fun, y0, t_eval, "DOP853", op.REF_TOL)
    got, _ = op.solve_scipy(fun, y0, t_eval, x["scipy_method"], x["scipy_rtol"])
    err = op.max_err(got, ref)
    assert err <= x["scipy_rtol"] * np.abs(ref).max() + x["scipy_atol"]
    rk4 = op.scenario(op.flockgp_rk4(loop, steps), b)
    assert op.max_err(rk4, ref) < 1e-7 * np.abs(ref).max()


@pytest.mark.skipif(not TORCH_PEERS, reason="torchdiffeq / torchode not installed")
def test_torch_peer_rows_agree(rows):
    by_case = {r.case: r for r in rows}
    for batch in (1, 1024):
        x = by_case[f"tetra B={batch}, vs torchdiffeq rk4"].extra
        assert x["torchdiffeq_classical_vs_flockgp"] <= 1e-10
        assert x["torchode_rk4_vs_flockgp"] <= 1e-10
        # the 3/8 rule is another 4th-order method: close to, but not equal to, classical RK4
        assert 1e-14 < x["torchdiffeq_rk4_3_8_vs_flockgp"] < 1e-6
        assert x["torchode_dopri5_err"] <= x["flockgp_err"] or not x["dopri5_matched"]
        assert "3/8" in by_case[f"tetra B={batch}, vs torchdiffeq rk4"].notes
        assert "dopri5" in by_case[f"tetra B={batch}, vs torchode dopri5 (matched tolerance)"].peer


@pytest.mark.skipif(not TORCH_PEERS, reason="torchdiffeq / torchode not installed")
def test_trajectories_agree_float64():
    """flockgp's odeint_rk4 and torchdiffeq's / torchode's classical RK4 on a fresh batch."""
    steps = 40
    loop = op.tetra_loop(5, steps, seed=7)
    t_rec = op.record_grid(steps)
    ours = op.flockgp_rk4(loop, steps)
    assert ours.dtype == torch.float64
    theirs = op.torchdiffeq_solve(loop, t_rec, op._torchdiffeq_classical())
    assert theirs.shape == ours.shape
    assert op.rel_diff(theirs, ours) <= 1e-10
    tode, steps_taken = op.torchode_solve(loop, t_rec, op._torchode_rk4())
    assert op.rel_diff(tode, ours) <= 1e-10 and steps_taken >= steps
    stock = op.torchdiffeq_solve(loop, t_rec, "rk4")  # torchdiffeq's 3/8 rule
    assert 1e-14 < op.rel_diff(stock, ours) < 1e-6
