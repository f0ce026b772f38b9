"""Every kernel x gp option runs end to end through the run pipeline and writes gp.npz."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from _tiers import quick_sample

from flockgp.run import compose, run_config

KERNELS = ["rbf", "matern", "matern12", "matern32", "rq", "sum", "product"]
MODELS = ["exact", "sgpr", "svgp"]
#: the keys of metrics["gp"] (the learner's schedule and hyperparameters)
GP_KEYS = {
    "model",
    "optimizer",
    "inputs",
    "m",
    "budget",
    "dropped",
    "switches",
    "first_switch_time",
    "last_switch_time",
    "fits",
    "fit_time_s",
    "fit_at_m",
    "lengthscale",
    "outputscale",
    "noise",
    "policy",
    "stored",
    "switching_stopped",
}


@pytest.mark.parametrize(
    "kernel, model", quick_sample([(k, m) for k in KERNELS for m in MODELS], 3)
)
def test_kernel_gp_option_runs(kernel, model, tmp_path):
    torch.set_num_threads(1)
    cfg = compose(
        [
            "graph=triangle",
            f"kernel={kernel}",
            f"gp={model}",
            "sim.T=0.5",
            "sim.record_every=25",
            "gp.fit.iters=4",
            "gp.fit.warm_iters=2",
            "gp.budget=12",
            *([] if model == "exact" else ["gp.model.inducing=5"]),
            "figures=false",
        ]
    )
    metrics = run_config(cfg, tmp_path)
    assert metrics["status"] == "ok" and not metrics["diverged"]
    gp = metrics["gp"]
    assert set(gp) == GP_KEYS
    assert gp["model"] == model and gp["m"] == 12 and gp["budget"] == 12
    assert gp["optimizer"] == "adam"
    assert gp["switches"] >= 2
    assert gp["fits"] >= 1 and math.isfinite(gp["fit_time_s"]) and gp["fit_time_s"] > 0
    for key in ("lengthscale", "outputscale", "noise"):
        spread = gp[key]
        if spread is None:  # a sum or product kernel has no single lengthscale or outputscale
            assert kernel in ("sum", "product") and key != "noise", key
            continue
        assert spread["min"] <= spread["median"] <= spread["max"], key
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["controller"] == "learning"
    assert saved["gp"]["switches"] == gp["switches"]
    with np.load(tmp_path / "gp.npz") as z:
        assert z["X"].shape[:3] == (1, 3, 12)  # (B, n, m, p): budget reached
        assert z["t"].shape == (12,)
    with np.load(tmp_path / "trajectory.npz") as z:
        assert np.all(np.isfinite(z["f_pred"])) and np.any(z["f_std"] > 0)


@pytest.mark.parametrize("kernel", quick_sample(["rbf", "matern"], 1, single=True))
def test_fast_paths_give_the_reference_trajectory(kernel, monkeypatch):
    """A learning batch of 24 tetrahedra (288 GPs: the multiply-add squared distances, and
    block Cholesky updates between fits) against the same run on the reference paths (one
    batched matrix product, every factor from scratch): the same trajectory to 1e-10."""
    from flockgp.gp import exact, kernel_eval
    from flockgp.run import run_variants

    torch.set_num_threads(1)
    cfg = compose(["graph=tetra", f"kernel={kernel}", "sim.batch=24", "sim.T=0.6",
                   "gp.budget=20", "gp.fit.iters=5", "gp.fit.warm_iters=3", "compare=[]",
                   "figures=false"])  # fmt: skip
    extended = []
    real = exact.extend_cholesky
    monkeypatch.setattr(exact, "extend_cholesky", lambda *a: extended.append(1) or real(*a))
    fast = run_variants(cfg)["learning"].result
    assert extended, "no block update ran"
    monkeypatch.setattr(kernel_eval, "CHAIN_MIN_GPS", 10**9)
    monkeypatch.setattr(exact, "extend_cholesky", lambda *a: None)
    ref = run_variants(cfg)["learning"].result
    for key in ("q", "v", "u", "f_pred", "f_std"):
        a, b = getattr(fast, key), getattr(ref, key)
        scale = float(b.abs().max())
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10 * scale, msg=key)
