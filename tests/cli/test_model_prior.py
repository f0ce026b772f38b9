"""A learned model as the prior of another run: every learning run writes its GP model to
<run dir>/model.pt, and ``controller.prior=<run dir>`` makes its posterior mean f_hat.

Run A (learning, through the CLI) writes A/model.pt; run B (nominal, through the CLI) with
``controller.prior=A`` records f_pred = f_hat, the loaded model's posterior mean at B's own
states; a learning run with that prior (in memory) compensates f_hat + mu, its GPs learning the
residual rho = f - f_hat, eq. (8). A prior that is no run of a learned model is refused in one
line naming controller.prior.
"""

from __future__ import annotations

import pytest
import torch
from _helpers import refusal

from flockgp.gp.store import load_model
from flockgp.layout import to_agent_major
from flockgp.priors import LearnedPrior
from flockgp.run import build, compose, run_variants

from .test_cli import cli, load_npz, run_in

LEARN = ["graph=triangle", "sim.T=0.3", "gp.budget=8", "gp.fit.iters=3", "gp.fit.warm_iters=1"]


@pytest.fixture(scope="module")
def run_a(tmp_path_factory):
    """A short learning run on the triangle (cohesion), through the CLI."""
    root = tmp_path_factory.mktemp("prior")
    out = root / "A"
    proc = cli(root, *LEARN, "figures=false", f"hydra.run.dir={out}", timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (out / "model.pt").is_file()
    return out


def _posterior_mean(model, q, v):
    """The model's posterior mean at batch-major states q, v (B, n, d) -> (B, n, d)."""
    x = to_agent_major(torch.as_tensor(q), torch.as_tensor(v))
    with torch.no_grad():
        return model.frozen.mean(model.features(x)).transpose(0, 1)


@pytest.mark.slow
def test_a_nominal_run_with_the_model_as_prior(run_a, tmp_path):
    args = [
        "graph=triangle",
        "controller=nominal",
        f"controller.prior={run_a}",
        "sim.T=0.3",
        "controller.name=model_prior",
    ]  # fmt: skip (the nominal preset runs beside it)
    proc, out = run_in(tmp_path, *args, "figures=false", timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert not (out / "model.pt").exists()  # no learner: no model of its own
    tr = load_npz(out / "trajectory.npz")
    model = load_model(run_a / "model.pt")
    assert tuple(model.batch_shape) == (3, 1, 2)
    for r in range(len(tr["t"])):  # f_pred = f_hat at every record, the run's own states
        want = _posterior_mean(model, tr["q"][r], tr["v"][r])
        torch.testing.assert_close(torch.as_tensor(tr["f_pred"][r]), want, rtol=1e-10, atol=1e-8)
    assert float(abs(tr["f_pred"]).max()) > 1.0  # the model predicts a force, not zero
    assert float(abs(tr["f_std"]).max()) == 0.0  # no learner: no posterior std of mu


def test_a_learning_run_with_the_model_as_prior(run_a):
    """f_pred = f_hat + mu at the final record; the GPs' data are rho = f - f_hat (noise 1e-6)."""
    cfg = compose([*LEARN, f"controller.prior={run_a}", "gp.model.noise_std=1e-6"])
    runs = run_variants(cfg)
    run = runs["learning"]
    ctrl, res = run.controller, run.result
    assert isinstance(ctrl.prior, LearnedPrior) and ctrl.learner is not None
    assert res.status == "ok" and ctrl.learner.switches > 0
    model = load_model(run_a / "model.pt")
    q, v = res.q[-1], res.v[-1]
    x = to_agent_major(q, v)
    with torch.no_grad():
        want = _posterior_mean(model, q, v) + ctrl.learner.mean(x).transpose(0, 1)
    torch.testing.assert_close(res.f_pred[-1], want, rtol=1e-10, atol=1e-8)
    _, _, plant = build(cfg)
    data = ctrl.learner.data
    assert data.m > 0
    for j in range(data.m):  # each stored sample: the plant's force less the prior's
        p = data.X[:, :, j, :]  # (n, B, p): the velocity inputs
        with torch.no_grad():
            f_hat = model.frozen.mean(p)
        v_j = p.transpose(0, 1)  # (B, n, d): the paper's forces depend on v alone
        f = plant(torch.zeros_like(v_j), v_j).transpose(0, 1)
        torch.testing.assert_close(data.Y[:, :, j, :], f - f_hat, rtol=0, atol=1e-4)
    assert ctrl.prior.source == str(run_a)


def test_a_missing_run_dir_is_refused_naming_controller_prior(tmp_path):
    missing = tmp_path / "no-such-run"
    got = refusal(["graph=triangle", "controller=nominal", f"controller.prior={missing}"])
    assert got.key == "controller.prior" and got.code == 2 and got.lines == 1, got
    assert got.line.startswith(f"controller.prior='{missing}': "), got
    proc, _ = run_in(tmp_path, "graph=triangle", "controller=nominal",
                     f"controller.prior={missing}", "sim.T=0.1", timeout=120)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("flockgp: error: controller.prior="), lines
    for artifact in ("metrics.json", "trajectory.npz", ".hydra"):
        assert not list(tmp_path.rglob(artifact)), artifact


def test_a_run_dir_without_a_model_or_of_another_graph_is_refused(run_a, tmp_path):
    """A directory that holds no model.pt, and a model of 3 agents in 2D for the tetrahedron."""
    got = refusal(["graph=triangle", "controller=nominal", f"controller.prior={tmp_path}"])
    assert got.key == "controller.prior" and "holds no learned model" in got.line, got
    got = refusal(["graph=tetra", "controller=nominal", f"controller.prior={run_a}"])
    assert got.key == "controller.prior" and "n = 3 agents in 2D" in got.line, got
