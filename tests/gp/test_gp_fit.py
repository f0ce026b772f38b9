"""Marginal-likelihood fits recover known hyperparameters; SGPR with Z = X equals exact."""

from __future__ import annotations

import gpytorch
import numpy as np
import pytest
import torch

from flockgp.gp import (
    Affine,
    CachedPosterior,
    ExactGPModel,
    GPLearner,
    SGPRModel,
    SVGPModel,
    kernels,
    set_optimal_variational,
)

DT = torch.float64
TRUE_LS = (1.5, 3.0)


@pytest.fixture
def prior_draws():
    """Samples of a GP prior (ARD RBF, lengthscales TRUE_LS, outputscale 4, noise 0.1) for a
    batch of B=1, n=3 agents with d=2 outputs each, m=250 inputs in [-5, 5]^2."""
    gen = torch.Generator().manual_seed(0)
    B, n, d, m = 1, 3, 2, 250
    X = 10.0 * torch.rand(B, n, m, d, generator=gen, dtype=DT) - 5.0
    Xs = X / torch.tensor(TRUE_LS, dtype=DT)
    K = 4.0 * torch.exp(-0.5 * torch.cdist(Xs, Xs).square()) + 1e-8 * torch.eye(m, dtype=DT)
    F = torch.linalg.cholesky(K) @ torch.randn(B, n, m, d, generator=gen, dtype=DT)
    return X, F + 0.1 * torch.randn(B, n, m, d, generator=gen, dtype=DT)


@pytest.mark.parametrize(("optimizer", "lr", "iters"), [("lbfgs", 1.0, 100), ("adam", 0.05, 150)])
def test_fit_recovers_lengthscale(prior_draws, optimizer, lr, iters):
    X, Y = prior_draws
    learner = GPLearner(
        model="exact",
        optimizer=optimizer,
        lr=lr,
        iters=iters,
        noise_std=0.1,
        batch_shape=X.shape[:2],
        dim=X.shape[-1],
    )
    seconds = learner.fit_offline(X, Y)
    assert seconds > 0
    summary = learner.state_dict_summary()
    est = np.asarray(summary["lengthscale"])  # (B, n, d, p), input units
    np.testing.assert_allclose(est, np.broadcast_to(TRUE_LS, est.shape), rtol=0.2)
    noise = np.asarray(summary["noise"])
    np.testing.assert_allclose(noise, 0.01, rtol=0.5)
    assert summary["switches"] == 1 and len(summary["fit_times"]) == 1


@pytest.mark.parametrize("kernel", ["rbf", "matern52"])
def test_sgpr_and_svgp_with_inducing_at_data_equal_exact(kernel, data, gen):
    """Z = X: the Nystrom approximation is exact, so SGPR (and the optimal SVGP) equal the
    exact GP."""
    B, n, d = data["shape"]
    p, m = data["p"], data["X"].shape[-2]
    kern = getattr(kernels, kernel[:6])(batch_shape=torch.Size([B, n, d]), ard_num_dims=p).to(DT)
    kern.base_kernel.lengthscale = 0.5 + torch.rand(B, n, d, 1, p, generator=gen, dtype=DT)
    lik = gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size([B, n, d])).to(DT)
    lik.noise = 0.05
    x_norm, y_norm = Affine.fit(data["X"]), Affine.fit(data["Y"])
    tx = x_norm(data["X"]).unsqueeze(-3).expand(B, n, d, m, p).contiguous()
    ty = y_norm(data["Y"]).movedim(-1, -2).contiguous()
    exact = ExactGPModel(tx, ty, lik, kern).eval()
    sgpr = SGPRModel(tx, ty, lik, kern, tx.clone()).eval()
    svgp = SVGPModel(tx.clone(), kern).eval()
    set_optimal_variational(svgp, lik, tx, ty)
    ref = CachedPosterior.from_model(exact, lik, x_norm, y_norm, tx, ty)
    xt = data["Xt"]
    scale = float(ref.mean(xt).abs().max())
    for model, tol in ((sgpr, 1e-6), (svgp, 1e-4)):
        post = CachedPosterior.from_model(model, lik, x_norm, y_norm, tx, ty)
        torch.testing.assert_close(post.mean(xt), ref.mean(xt), rtol=tol, atol=tol * scale)
    _, s_ref = ref.mean_std(xt)
    _, s_sgpr = CachedPosterior.from_model(sgpr, lik, x_norm, y_norm, tx, ty).mean_std(xt)
    torch.testing.assert_close(s_sgpr, s_ref, rtol=1e-5, atol=1e-6 * float(s_ref.max()))


@pytest.mark.parametrize("kind", ["exact", "sgpr", "svgp"])
def test_learned_force_is_accurate(kind):
    """Online learning of f(v) = 300 sin(0.2 v): held-out RMSE below 5% of the amplitude."""
    gen = torch.Generator().manual_seed(5)
    B, n, d = 1, 2, 2
    learner = GPLearner(
        model=kind,
        budget=120,
        inducing=30,
        noise_std=1.0,
        iters=60,
        update_every=2.0,
        batch_shape=(B, n),
        dim=d,
        seed=1,
    )
    q = torch.zeros(B, n, d, dtype=DT)
    for k in range(130):
        v = 20.0 * torch.rand(B, n, d, generator=gen, dtype=DT) - 10.0
        learner.measure(0.05 * k, q, v, 300.0 * torch.sin(0.2 * v))
        learner.maybe_switch(0.05 * k)
    learner.maybe_switch(100.0)
    assert learner.data.full
    vt = 16.0 * torch.rand(B, n, d, generator=gen, dtype=DT) - 8.0
    rmse = float((learner.mean(q, vt) - 300.0 * torch.sin(0.2 * vt)).square().mean().sqrt())
    assert rmse < 15.0, rmse


@pytest.mark.parametrize("kernel_name", ["rbf", "matern", "rq", "sum", "product"])
def test_direct_exact_mll_equals_gpytorch(kernel_name):
    """The direct Cholesky objective equals gpytorch's ExactMarginalLogLikelihood, value and
    gradient, so the fast fit optimises the same function."""
    import gpytorch

    from flockgp.gp import kernels as K
    from flockgp.gp.exact import ExactGPModel, make_kernel
    from flockgp.gp.fit import exact_mll

    torch.manual_seed(3)
    shape = torch.Size([2, 3, 2])
    x = torch.randn(*shape, 15, 2, dtype=torch.float64)
    y = torch.sin(x.sum(-1)) + 0.1 * torch.randn(*shape, 15, dtype=torch.float64)
    import functools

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
    model = ExactGPModel(x, y, lik, kern).double()
    model.train()
    lik.train()
    ref = gpytorch.mlls.ExactMarginalLogLikelihood(lik, model)(model(x), y)
    ours = exact_mll(model, lik, x, y)
    torch.testing.assert_close(ours, ref, rtol=1e-10, atol=1e-12)
    params = [p for p in model.parameters() if p.requires_grad]
    g_ref = torch.autograd.grad(ref.sum(), params)
    g_ours = torch.autograd.grad(ours.sum(), params)
    for a, b in zip(g_ours, g_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-10)
