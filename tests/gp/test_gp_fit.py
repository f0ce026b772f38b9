"""Marginal-likelihood fits recover known hyperparameters; SGPR with Z = X equals exact."""

from __future__ import annotations

import functools

import gpytorch
import numpy as np
import pytest
import torch

from flockgp.gp import ExactGPModule, GPLearner, exact_mll, make_kernel
from flockgp.gp import kernels as K
from flockgp.io import gp_report
from flockgp.layout import agent_major

from .gp_cases import KERNELS, cache, gp_kind, set_data

DT = torch.float64
TRUE_LS = (1.5, 3.0)


@pytest.fixture
def prior_draws():
    """Samples of a GP prior (ARD RBF, lengthscales TRUE_LS, outputscale 4, noise 0.1) for a
    batch of B=1, n=3 agents with d=2 outputs each, m=250 inputs in [-5, 5]^2; agent-major
    X (n, B, m, p), Y (n, B, m, d)."""
    gen = torch.Generator().manual_seed(0)
    B, n, d, m = 1, 3, 2, 250
    X = 10.0 * torch.rand(B, n, m, d, generator=gen, dtype=DT) - 5.0
    Xs = X / torch.tensor(TRUE_LS, dtype=DT)
    K_ = 4.0 * torch.exp(-0.5 * torch.cdist(Xs, Xs).square()) + 1e-8 * torch.eye(m, dtype=DT)
    F = torch.linalg.cholesky(K_) @ torch.randn(B, n, m, d, generator=gen, dtype=DT)
    Y = F + 0.1 * torch.randn(B, n, m, d, generator=gen, dtype=DT)
    return agent_major(X).contiguous(), agent_major(Y).contiguous()


@pytest.mark.parametrize(("optimizer", "lr", "iters"), [("lbfgs", 1.0, 100), ("adam", 0.05, 150)])
def test_fit_recovers_lengthscale(prior_draws, optimizer, lr, iters):
    X, Y = prior_draws
    n, B = X.shape[:2]
    learner = GPLearner(
        model="exact",
        optimizer=optimizer,
        lr=lr,
        iters=iters,
        noise_std=0.1,
        n=n,
        batch=B,
        dim=X.shape[-1],
    )
    seconds = learner.fit_offline(X, Y)
    assert seconds > 0
    summary, arrays = gp_report(learner)
    est = arrays["lengthscale"]  # (B, n, d, p), input units
    assert est.shape == (B, n, 2, 2)
    np.testing.assert_allclose(est, np.broadcast_to(TRUE_LS, est.shape), rtol=0.2)
    noise = arrays["noise"]
    assert noise.shape == (B, n, 2)
    np.testing.assert_allclose(noise, 0.01, rtol=0.5)
    assert summary["switches"] == 1 and summary["fits"] == 1 and len(arrays["fit_times"]) == 1
    assert summary["lengthscale"]["median"] == pytest.approx(float(np.median(est)))


@pytest.mark.parametrize("kernel", ["rbf", "matern52"])
def test_sgpr_and_svgp_with_inducing_at_data_equal_exact(kernel, data, gen):
    """Z = X: the Nystrom approximation is exact, so SGPR (and the optimal SVGP) equal the
    exact GP."""
    shape, p, m = data["shape"], data["p"], data["X"].shape[-2]
    kinds = {
        k: gp_kind(k, KERNELS[kernel], shape, p, inducing=m) for k in ("exact", "sgpr", "svgp")
    }
    exact = kinds["exact"]
    exact.kernel.base_kernel.lengthscale = 0.5 + torch.rand(*shape, 1, p, generator=gen, dtype=DT)
    exact.likelihood.noise = 0.05
    posts = {}
    for name, gpm in kinds.items():  # the same hyperparameters for all three kinds
        gpm.kernel.load_state_dict(exact.kernel.state_dict())
        gpm.likelihood.load_state_dict(exact.likelihood.state_dict())
        tx, ty = set_data(gpm, data["X"], data["Y"])
        posts[name] = cache(gpm, tx, ty)
    # the inducing points are the training inputs
    torch.testing.assert_close(kinds["sgpr"].inducing_points(), tx, rtol=0, atol=0)
    torch.testing.assert_close(kinds["svgp"].inducing_points(), tx, rtol=0, atol=0)
    ref = posts["exact"]
    xt = data["Xt"]
    scale = float(ref.mean(xt).abs().max())
    for name, tol in (("sgpr", 1e-6), ("svgp", 1e-4)):
        torch.testing.assert_close(posts[name].mean(xt), ref.mean(xt), rtol=tol, atol=tol * scale)
    _, s_ref = ref.mean_std(xt)
    _, s_sgpr = posts["sgpr"].mean_std(xt)
    torch.testing.assert_close(s_sgpr, s_ref, rtol=1e-5, atol=1e-6 * float(s_ref.max()))


@pytest.mark.parametrize("kind", ["exact", "sgpr", "svgp"])
def test_learned_force_is_accurate(kind):
    """Online learning of f(v) = 300 sin(0.2 v): held-out RMSE below 5% of the amplitude."""
    gen = torch.Generator().manual_seed(5)
    n, B, d = 2, 1, 2
    learner = GPLearner(
        model=kind,
        budget=120,
        inducing=30,
        noise_std=1.0,
        iters=60,
        update_every=2.0,
        n=n,
        batch=B,
        dim=d,
        seed=1,
    )
    q = torch.zeros(n, B, d, dtype=DT)
    for k in range(130):
        v = 20.0 * torch.rand(n, B, d, generator=gen, dtype=DT) - 10.0
        learner.measure(0.05 * k, torch.stack((q, v), -2), 300.0 * torch.sin(0.2 * v))
        learner.maybe_switch(0.05 * k)
    learner.maybe_switch(100.0)
    assert learner.data.full
    vt = 16.0 * torch.rand(n, B, d, generator=gen, dtype=DT) - 8.0
    pred = learner.mean(torch.stack((q, vt), -2))
    assert pred.shape == (n, B, d)
    rmse = float((pred - 300.0 * torch.sin(0.2 * vt)).square().mean().sqrt())
    assert rmse < 15.0, rmse


@pytest.mark.parametrize("kernel_name", ["rbf", "matern", "rq", "sum", "product"])
def test_direct_exact_mll_equals_gpytorch(kernel_name):
    """The direct Cholesky objective equals gpytorch's ExactMarginalLogLikelihood, value and
    gradient, so the fast fit optimises the same function."""
    torch.manual_seed(3)
    shape = torch.Size([2, 3, 2])
    x = torch.randn(*shape, 15, 2, dtype=torch.float64)
    y = torch.sin(x.sum(-1)) + 0.1 * torch.randn(*shape, 15, dtype=torch.float64)
    factory = {
        "rbf": K.rbf,
        "matern": K.matern,
        "rq": K.rq,
        "sum": functools.partial(K.sum_, kernels=[K.rbf, K.matern]),
        "product": functools.partial(K.product, kernels=[K.rbf, K.rq]),
    }[kernel_name]
    kern = make_kernel(factory, shape, 2).double()
    lik = gpytorch.likelihoods.GaussianLikelihood(batch_shape=shape).double()
    lik.noise = 0.05 + 0.1 * torch.rand(*shape, 1, dtype=torch.float64)
    model = ExactGPModule(x, y, lik, kern).double()
    model.train()
    lik.train()
    ref = gpytorch.mlls.ExactMarginalLogLikelihood(lik, model)(model(x), y)
    ours = exact_mll(kern, lik, x, y)
    assert ours.shape == shape
    torch.testing.assert_close(ours, ref, rtol=1e-10, atol=1e-12)
    params = [p for p in model.parameters() if p.requires_grad]
    g_ref = torch.autograd.grad(ref.sum(), params)
    g_ours = torch.autograd.grad(ours.sum(), params)
    for a, b in zip(g_ours, g_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("m", [1, 4, 9])
def test_gaussian_log_likelihood_gradient_equals_finite_differences(m):
    """The analytic backward of the exact objective against torch's numerical Jacobian."""
    from flockgp.gp.fit import _GaussianLogLik

    g = torch.Generator().manual_seed(m)
    b = torch.randn(2, 3, m, m, generator=g, dtype=DT)
    a = (b @ b.mT + m * torch.eye(m, dtype=DT)).requires_grad_(True)
    y = torch.randn(2, 3, m, generator=g, dtype=DT, requires_grad=True)

    def f(a, y):  # symmetric in a, as the kernel matrices it is used on
        return _GaussianLogLik.apply(0.5 * (a + a.mT), y)

    assert torch.autograd.gradcheck(f, (a, y), eps=1e-6, atol=1e-7)
    direct = torch.distributions.MultivariateNormal(torch.zeros(m, dtype=DT), a.detach())
    torch.testing.assert_close(f(a, y).detach(), direct.log_prob(y.detach()) / m)
