"""CachedPosterior equals gpytorch's own eval-mode posterior, for every model and kernel."""

from __future__ import annotations

import gpytorch
import pytest
import torch

from flockgp.gp import (
    Affine,
    CachedPosterior,
    ExactGPModel,
    GPLearner,
    SGPRModel,
    SVGPModel,
    initial_inducing,
    set_optimal_variational,
)

from .gp_cases import KERNELS, perturb_hyperparameters

DT = torch.float64


def _model(kind, name, data, gen):
    B, n, d = data["shape"]
    p, m = data["p"], data["X"].shape[-2]
    kern = KERNELS[name](batch_shape=torch.Size([B, n, d]), ard_num_dims=p).to(DT)
    perturb_hyperparameters(kern, gen)
    lik = gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size([B, n, d])).to(DT)
    lik.noise = 0.02 + 0.05 * torch.rand(B, n, d, 1, generator=gen, dtype=DT)
    x_norm, y_norm = Affine.fit(data["X"]), Affine.fit(data["Y"])
    tx = x_norm(data["X"]).unsqueeze(-3).expand(B, n, d, m, p).contiguous()
    ty = y_norm(data["Y"]).movedim(-1, -2).contiguous()
    if kind == "exact":
        model = ExactGPModel(tx, ty, lik, kern)
    elif kind == "sgpr":
        model = SGPRModel(tx, ty, lik, kern, initial_inducing(tx, 8))
    else:
        model = SVGPModel(initial_inducing(tx, 8), kern)
        set_optimal_variational(model, lik, tx, ty)
        with torch.no_grad():  # move q(u) off the optimum: a generic variational state
            q = model.variational_strategy._variational_distribution
            q.chol_variational_covar.mul_(0.8)
            q.variational_mean.add_(0.1)
    model.eval()
    lik.eval()
    return model, lik, x_norm, y_norm, tx, ty


def _gpytorch_prediction(model, x_norm, y_norm, xt, shape):
    xtn = x_norm(xt).unsqueeze(-2).unsqueeze(-2).expand(*shape, 1, xt.shape[-1])
    with (
        torch.no_grad(),
        gpytorch.settings.fast_pred_var(False),
        gpytorch.settings.skip_posterior_variances(False),
    ):
        out = model(xtn)
    mean = out.mean.squeeze(-1) * y_norm.scale + y_norm.loc
    std = out.variance.squeeze(-1).sqrt() * y_norm.scale
    return mean, std


@pytest.mark.parametrize("name", list(KERNELS))
@pytest.mark.parametrize("kind", ["exact", "sgpr", "svgp"])
def test_cached_equals_gpytorch_eval(kind, name, data, gen):
    model, lik, x_norm, y_norm, tx, ty = _model(kind, name, data, gen)
    post = CachedPosterior.from_model(model, lik, x_norm, y_norm, tx, ty)
    assert post.kernel.fast == (name != "periodic")
    ref_mean, ref_std = _gpytorch_prediction(model, x_norm, y_norm, data["Xt"], data["shape"])
    mean, std = post.mean_std(data["Xt"])
    torch.testing.assert_close(mean, ref_mean, rtol=1e-8, atol=1e-8 * float(ref_mean.abs().max()))
    torch.testing.assert_close(post.mean(data["Xt"]), mean, rtol=1e-12, atol=0)
    torch.testing.assert_close(std, ref_std, rtol=1e-8, atol=0)


@pytest.mark.parametrize("kind", ["exact", "sgpr", "svgp"])
def test_learner_mean_equals_gpytorch_after_online_fit(kind, gen):
    """End to end: measure, switch, then the hot path equals gpytorch on the fitted model."""
    B, n, d = 1, 3, 2
    learner = GPLearner(
        model=kind,
        inputs="state",
        budget=30,
        inducing=10,
        iters=15,
        update_every=0.5,
        batch_shape=(B, n),
        dim=d,
        seed=3,
    )
    for k in range(40):
        t = 0.05 * k
        q = torch.randn(B, n, d, generator=gen, dtype=DT)
        v = torch.randn(B, n, d, generator=gen, dtype=DT)
        learner.measure(t, q, v, 50.0 * torch.sin(v) + q)
        learner.maybe_switch(t)
    assert learner.switches >= 2
    q = torch.randn(B, n, d, generator=gen, dtype=DT)
    v = torch.randn(B, n, d, generator=gen, dtype=DT)
    ref_mean, ref_std = _gpytorch_prediction(
        learner.gp, learner.x_norm, learner.y_norm, learner.features(q, v), learner.gp_shape
    )
    mean, std = learner.mean_std(q, v)
    torch.testing.assert_close(learner.mean(q, v), ref_mean, rtol=1e-8, atol=1e-8)
    torch.testing.assert_close(mean, ref_mean, rtol=1e-8, atol=1e-8)
    torch.testing.assert_close(std, ref_std, rtol=1e-8, atol=0)
