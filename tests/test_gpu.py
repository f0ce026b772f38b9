"""The GPU path: ``sim.device=cuda`` runs the controllers, the GP kinds and the integrator on
the GPU and gives the CPU's trajectory. Skipped where no CUDA device is present (the project's
CI machine has none; the tests run unchanged where one is)."""

from __future__ import annotations

import pytest
import torch

from flockgp.run import compose, run_variants

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")

SHORT = [
    "sim.T=0.3",
    "sim.record_every=10",
    "gp.budget=10",
    "gp.fit.iters=5",
    "gp.fit.warm_iters=2",
    "figures=false",
]
#: float64 agrees to rounding (different BLAS and reduction orders); float32 to its precision
TOL = {"float64": 1e-9, "float32": 2e-3}


def _run(device: str, dtype: str, overrides: list[str]):
    cfg = compose([*SHORT, f"sim.device={device}", f"sim.dtype={dtype}", *overrides])
    return run_variants(cfg)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize(
    "overrides",
    [
        ["graph=tetra", "controller=nominal", "compare=[known]"],
        ["graph=tetra", "controller=learning", "gp=exact", "compare=[]"],
        ["graph=triangle", "disturbance=alignment", "controller=learning", "gp=sgpr",
         "sim.batch=3", "compare=[]"],
        ["graph=triangle", "disturbance=alignment", "controller=learning", "gp=svgp",
         "sim.batch=3", "compare=[]"],
    ],
    ids=["nominal+known", "exact", "sgpr-batch3", "svgp-batch3"],
)  # fmt: skip
def test_cuda_trajectory_equals_cpu(overrides, dtype):
    cpu, gpu = _run("cpu", dtype, overrides), _run("cuda", dtype, overrides)
    assert cpu.keys() == gpu.keys()
    for name in cpu:
        a, b = cpu[name].result, gpu[name].result
        assert b.q.device.type == "cuda" and b.q.dtype == getattr(torch, dtype)
        assert a.status == b.status == "ok"
        for key in ("q", "v", "u", "f_pred"):
            x, y = getattr(a, key), getattr(b, key).cpu()
            scale = float(x.abs().max()) or 1.0
            err = float((x - y).abs().max()) / scale
            assert err < TOL[dtype], f"{name}.{key}: relative difference {err:.2e}"
        learner = gpu[name].controller.learner
        if learner is not None:
            assert learner.model.posterior.mean_weights.device.type == "cuda"
