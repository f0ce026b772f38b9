"""The exact GP's block Cholesky update (flockgp/gp/exact.py, flockgp/gp/posterior.py) against
a factorization from scratch."""

from __future__ import annotations

import pytest
import torch

from flockgp.gp import GPLearner, exact
from flockgp.gp.posterior import extend_cholesky

from .gp_cases import KERNELS, cache, gp_kind, perturb_hyperparameters, set_data

DT = torch.float64


@pytest.mark.parametrize(("m", "k"), [(1, 1), (5, 2), (40, 1), (40, 13)])
def test_extend_cholesky_equals_cholesky_of_the_whole(m, k, gen):
    a = torch.randn(3, m + k, m + k, generator=gen, dtype=DT)
    a = a @ a.mT + (m + k) * torch.eye(m + k, dtype=DT)
    ref = torch.linalg.cholesky(a)
    out = extend_cholesky(torch.linalg.cholesky(a[:, :m, :m]), a[:, :m, m:], a[:, m:, m:])
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)


def test_extend_cholesky_refuses_an_indefinite_corner(gen):
    a = torch.eye(4, dtype=DT).expand(2, 4, 4).clone()
    a[1, 3, 3] = -1.0  # the second matrix is indefinite
    assert (
        extend_cholesky(torch.eye(3, dtype=DT).expand(2, 3, 3), a[:, :3, 3:], a[:, 3:, 3:]) is None
    )


@pytest.mark.parametrize("name", ["rbf", "matern52", "sum"])
def test_grown_data_reuse_the_factor_and_equal_a_fresh_posterior(name, data, gen):
    """Same hyperparameters, data grown by 7 points: the extended factor is the fresh one."""
    shape, p = data["shape"], data["p"]
    grown = gp_kind("exact", KERNELS[name], shape, p)
    perturb_hyperparameters(grown.kernel, gen)
    X, Y = data["X"], data["Y"]
    tx, ty = set_data(grown, X, Y)
    cache(grown, tx[..., :18, :], ty[..., :18])
    before = grown._last[1]
    post = cache(grown, tx, ty)
    torch.testing.assert_close(grown._last[1][..., :18, :18], before, rtol=0, atol=0)
    fresh = gp_kind("exact", KERNELS[name], shape, p)
    fresh.kernel.load_state_dict(grown.kernel.state_dict())
    fresh.likelihood.load_state_dict(grown.likelihood.state_dict())
    set_data(fresh, X, Y)
    ref = cache(fresh, tx, ty)
    torch.testing.assert_close(post.factor, ref.factor, rtol=1e-10, atol=1e-12)
    for a, b in zip(post.mean_std(data["Xt"]), ref.mean_std(data["Xt"]), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)


def test_changed_hyperparameters_or_points_factor_afresh(data, gen):
    shape, p = data["shape"], data["p"]
    gpm = gp_kind("exact", KERNELS["rbf"], shape, p)
    tx, ty = set_data(gpm, data["X"], data["Y"])
    cache(gpm, tx[..., :18, :], ty[..., :18])
    with torch.no_grad():
        gpm.likelihood.noise = 2.0 * gpm.likelihood.noise
    moved = tx.clone()
    moved[..., 0, :] += 0.1
    for x in (tx, moved):  # new noise; then moved old points (a window, not an extension)
        post = cache(gpm, x, ty)
        a = gpm.kernel(x, x).to_dense() + gpm.likelihood.noise.unsqueeze(-1) * torch.eye(25)
        torch.testing.assert_close(post.factor, torch.linalg.cholesky(a), rtol=1e-10, atol=1e-12)


def test_online_learner_posterior_equals_a_refit_free_fresh_cache(gen, monkeypatch):
    """Online: switches without a hyperparameter fit extend the factor; the result is the
    posterior computed from scratch with the final hyperparameters."""
    extended = []

    def spy(*args):
        out = extend_cholesky(*args)
        extended.append(out is not None)
        return out

    monkeypatch.setattr(exact, "extend_cholesky", spy)
    n, B, d = 2, 3, 2
    learner = GPLearner(budget=40, iters=5, warm_iters=5, refit_growth=100.0, n=n, batch=B, dim=d)
    for k in range(30):
        v = torch.randn(n, B, d, generator=gen, dtype=DT)
        x = torch.stack((torch.zeros_like(v), v), -2)
        learner.measure(0.025 * k, x, 30.0 * torch.sin(v))
        learner.maybe_switch(0.025 * k)
    assert learner.maybe_switch(1.0)  # the last sample too
    model = learner.model
    assert len(model.fit_times) == 1  # one fit, then extensions only
    assert len(extended) == learner.switches - 1 >= 10 and all(extended)
    X, Y = learner.data.X, learner.data.Y
    tx = model.x_norm(X).unsqueeze(-3).expand(*model.gp_shape, *X.shape[-2:])
    ty = model.y_norm(Y).movedim(-1, -2)
    a = model.kernel(tx, tx).to_dense() + model.likelihood.noise.unsqueeze(-1) * torch.eye(30)
    torch.testing.assert_close(
        model.posterior.factor, torch.linalg.cholesky(a), rtol=1e-9, atol=1e-11
    )
    xs = torch.randn(n, B, d, generator=gen, dtype=DT)  # the posterior mean of eq. (9)
    xs_n = model.x_norm(xs).unsqueeze(-2).unsqueeze(-2).expand(*model.gp_shape, 1, d)
    k_star = model.kernel(xs_n, tx).to_dense().squeeze(-2)
    w = torch.linalg.solve(a, ty.unsqueeze(-1)).squeeze(-1)
    want = (k_star * w).sum(-1) * model.y_norm.scale + model.y_norm.loc
    torch.testing.assert_close(learner.mean(torch.stack((xs, xs), -2)), want, rtol=1e-9, atol=1e-9)


def _online(learner, gen, B, steps=24):
    """Feed a learner the same per-member data as any other of its size (member b's data do
    not depend on B)."""
    n, d = learner.n, learner.dim
    g = torch.Generator().manual_seed(5)
    for k in range(steps):
        v = torch.randn(B, n, d, generator=g, dtype=DT).transpose(0, 1)[:, : learner.batch]
        x = torch.stack((torch.zeros_like(v), v), -2)
        learner.measure(0.025 * k, x, 30.0 * torch.sin(v) + v)
        learner.maybe_switch(0.025 * k)
    return learner


@pytest.mark.parametrize("k", [1, 2])
def test_fit_members_share_the_first_members_hyperparameters(k, gen):
    n, B, d = 2, 5, 2
    opts = dict(budget=30, iters=8, warm_iters=4, noise_std=1e-9, n=n, dim=d)
    shared = _online(GPLearner(fit_members=k, batch=B, **opts), gen, B)
    alone = _online(GPLearner(batch=k, **opts), gen, B)  # members 0..k-1 fitted on their own
    assert shared.model._members.gp_shape == (n, k, d)
    assert shared.model.fit_at == alone.model.fit_at
    h_shared, h_alone = shared.model.hyperparameters(), alone.model.hyperparameters()
    raw = shared.model.kernel.base_kernel.raw_lengthscale
    for b in range(B):  # member b has member b mod k's normalized-unit hyperparameters
        torch.testing.assert_close(raw[:, b], raw[:, b % k], rtol=0, atol=0)
    for key in ("noise", "outputscale", "lengthscale"):  # members < k: as if fitted alone
        torch.testing.assert_close(h_shared[key][:, :k], h_alone[key], rtol=1e-10, atol=0)
    x = torch.randn(n, B, 2, d, generator=gen, dtype=DT)
    torch.testing.assert_close(shared.mean(x)[:, :k], alone.mean(x[:, :k]), rtol=1e-9, atol=1e-9)


def test_fit_members_is_for_the_exact_gp_only():
    from flockgp.errors import ParameterError

    with pytest.raises(ParameterError, match="fit_members"):
        GPLearner(model="sgpr", fit_members=1, n=2, batch=3, dim=2)
