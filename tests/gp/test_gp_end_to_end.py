"""Every kernel x gp option runs end to end through the run pipeline and writes gp.npz."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from flockgp.run import compose, run_config

KERNELS = ["rbf", "matern", "matern12", "matern32", "rq", "sum", "product"]
MODELS = ["exact", "sgpr", "svgp"]


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("kernel", KERNELS)
def test_kernel_gp_option_runs(kernel, model, tmp_path):
    torch.set_num_threads(1)
    cfg = compose(
        [
            "graph=triangle",
            f"kernel={kernel}",
            f"gp={model}",
            "sim.T=0.5",
            "sim.record_every=25",
            "gp.iters=4",
            "gp.warm_iters=2",
            "gp.budget=12",
            "gp.inducing=5",
            "figures=false",
        ]
    )
    metrics = run_config(cfg, tmp_path)
    assert not metrics["diverged"]
    assert metrics["gp"]["switches"] >= 2
    assert all(math.isfinite(x) for x in metrics["gp"]["fit_times"])
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["controller"] == "learning"
    with np.load(tmp_path / "gp.npz") as z:
        assert z["X"].shape[:3] == (1, 3, 12)  # (B, n, m, p): budget reached
    with np.load(tmp_path / "trajectory.npz") as z:
        assert np.all(np.isfinite(z["f_pred"])) and np.any(z["f_std"] > 0)
