"""CachedPosterior equals gpytorch's own eval-mode posterior, for every model and kernel."""

from __future__ import annotations

import gpytorch
import pytest
import torch

from flockgp.gp import GPLearner, kernel_eval, kernels

from .gp_cases import KERNELS, cache, gp_kind, perturb_hyperparameters, set_data

DT = torch.float64


def _kind(kind, name, data, gen):
    """A GP kind with perturbed hyperparameters, given the data; SVGP with q(u) moved off its
    optimum. Returns the kind and its normalized training data."""
    shape, p = data["shape"], data["p"]
    gpm = gp_kind(kind, KERNELS[name], shape, p, inducing=8)
    perturb_hyperparameters(gpm.kernel, gen)
    gpm.likelihood.noise = 0.02 + 0.05 * torch.rand(*shape, 1, generator=gen, dtype=DT)
    tx, ty = set_data(gpm, data["X"], data["Y"])
    if kind == "svgp":
        with torch.no_grad():  # move q(u) off the optimum: a generic variational state
            q = gpm.module.variational_strategy._variational_distribution
            q.chol_variational_covar.mul_(0.8)
            q.variational_mean.add_(0.1)
    if kind != "exact":
        assert gpm.inducing_points().shape[-2] == 8
    gpm.module.eval()
    gpm.likelihood.eval()
    return gpm, tx, ty


def _test_inputs(x_norm, xt, shape):
    """Raw test inputs xt (*batch, p) as the normalized (*batch, d, 1, p) of the GP batch."""
    return x_norm(xt).unsqueeze(-2).unsqueeze(-2).expand(*shape, 1, xt.shape[-1])


def _predict(module, xtn):
    """gpytorch's eval-mode latent mean and variance at xtn (*gp_batch, 1, p), normalized."""
    with (
        torch.no_grad(),
        gpytorch.settings.fast_pred_var(False),
        gpytorch.settings.skip_posterior_variances(False),
    ):
        out = module(xtn)
    return out.mean.squeeze(-1), out.variance.squeeze(-1)


def _gpytorch_prediction(module, x_norm, y_norm, xt, shape):
    mean, var = _predict(module, _test_inputs(x_norm, xt, shape))
    return mean * y_norm.scale + y_norm.loc, var.sqrt() * y_norm.scale


@pytest.mark.parametrize("chain", [False, True], ids=["baddbmm", "multiply-adds"])
@pytest.mark.parametrize("name", list(KERNELS))
@pytest.mark.parametrize("kind", ["exact", "sgpr", "svgp"])
def test_cached_equals_gpytorch_eval(kind, name, chain, data, gen, monkeypatch):
    """Both ways of computing the squared distances (few GPs, many GPs) equal gpytorch."""
    monkeypatch.setattr(kernel_eval, "CHAIN_MIN_GPS", -1 if chain else 10**9)
    gpm, tx, ty = _kind(kind, name, data, gen)
    post = cache(gpm, tx, ty)
    assert post.kernel.fast == (name != "periodic")
    leaves = getattr(post.unscaled, "children", [post.unscaled])
    assert [getattr(k, "chain", chain) for k in leaves] == [chain] * len(leaves)
    ref_mean, ref_std = _gpytorch_prediction(
        gpm.module, gpm.x_norm, gpm.y_norm, data["Xt"], data["shape"]
    )
    mean, std = post.mean_std(data["Xt"])
    assert mean.shape == std.shape == data["shape"]
    torch.testing.assert_close(mean, ref_mean, rtol=1e-8, atol=1e-8 * float(ref_mean.abs().max()))
    torch.testing.assert_close(post.mean(data["Xt"]), mean, rtol=1e-12, atol=0)
    torch.testing.assert_close(std, ref_std, rtol=1e-8, atol=0)


def _flat_module(gpm, factory, tx, ty):
    """gpytorch module of the kind ``gpm`` with its (n, B, d) batch flattened to (n B d,): the
    same hyperparameters, data, inducing points and q(u) (``gpm.module``'s state).

    gpytorch's eval-mode prediction mis-shapes a 3-dim batch with a singleton middle axis, as
    (n, 1, d) for B = 1: ``DefaultPredictionStrategy.exact_predictive_mean`` squeezes dim 1 of
    a 4-dim mean cache (cornellius-gp/gpytorch#2762). The flat batch has no such axis.
    """
    shape, lead = gpm.gp_shape, len(gpm.gp_shape)

    def flat(t):
        return t.reshape(shape.numel(), *t.shape[lead:]) if t.shape[:lead] == shape else t

    def flat_state(module):
        return {k: flat(v) for k, v in module.state_dict().items()}

    flat_shape = (shape.numel(),)
    copy = gp_kind(gpm.kind.value, factory, flat_shape, gpm.input_dim, inducing=gpm.inducing)
    copy.kernel.load_state_dict(flat_state(gpm.kernel))
    copy.likelihood.load_state_dict(flat_state(gpm.likelihood))
    with torch.no_grad():
        copy.set_data(flat(tx).contiguous(), flat(ty).contiguous())
    copy.module.load_state_dict(flat_state(gpm.module))
    if gpm.inducing_points() is not None:
        torch.testing.assert_close(
            copy.inducing_points(), flat(gpm.inducing_points()), rtol=0, atol=0
        )
    copy.module.eval()
    copy.likelihood.eval()
    return copy.module, flat


@pytest.mark.parametrize("B", [1, 2])
@pytest.mark.parametrize("kind", ["exact", "sgpr", "svgp"])
def test_learner_mean_equals_gpytorch_after_online_fit(kind, B, gen):
    """End to end: measure, switch, then the hot path equals gpytorch on the fitted model."""
    n, d = 3, 2
    learner = GPLearner(
        model=kind,
        inputs="state",
        budget=30,
        inducing=10,
        iters=15,
        update_every=0.5,
        n=n,
        batch=B,
        dim=d,
        seed=3,
    )
    for k in range(40):
        t = 0.05 * k
        q = torch.randn(n, B, d, generator=gen, dtype=DT)
        v = torch.randn(n, B, d, generator=gen, dtype=DT)
        learner.measure(t, torch.stack((q, v), -2), 50.0 * torch.sin(v) + q)
        learner.maybe_switch(t)
    assert learner.switches >= 2
    assert learner.model.kind.value == kind
    q = torch.randn(n, B, d, generator=gen, dtype=DT)
    v = torch.randn(n, B, d, generator=gen, dtype=DT)
    x = torch.stack((q, v), -2)
    features = learner.features(x)
    torch.testing.assert_close(features, torch.cat((q, v), -1), rtol=0, atol=0)
    m, X, Y = learner.model, learner.data.X, learner.data.Y
    # the fitted GPs' data in the kinds' normalized layout, checked against the module's
    tx = m.x_norm(X).unsqueeze(-3).expand(*m.gp_shape, *X.shape[-2:])
    ty = m.y_norm(Y).movedim(-1, -2)
    if kind != "svgp":
        torch.testing.assert_close(m.module.train_inputs[0], tx, rtol=0, atol=0)
        torch.testing.assert_close(m.module.train_targets, ty, rtol=0, atol=0)
    # reference: gpytorch on the same GPs as a flat batch (the learner's default kernel rbf)
    module, flat = _flat_module(m, kernels.rbf, tx, ty)
    mean_n, var_n = _predict(module, flat(_test_inputs(m.x_norm, features, m.gp_shape)))
    ref_mean = mean_n.reshape(m.gp_shape) * m.y_norm.scale + m.y_norm.loc
    ref_std = var_n.reshape(m.gp_shape).sqrt() * m.y_norm.scale
    if B > 1:  # no singleton axis: gpytorch on the learner's own module agrees
        direct_mean, direct_std = _gpytorch_prediction(
            m.module, m.x_norm, m.y_norm, features, m.gp_shape
        )
        torch.testing.assert_close(direct_mean, ref_mean, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(direct_std, ref_std, rtol=1e-10, atol=0)
    mean, std = learner.mean_std(x)
    assert mean.shape == std.shape == (n, B, d)
    torch.testing.assert_close(learner.mean(x), ref_mean, rtol=1e-8, atol=1e-8)
    torch.testing.assert_close(mean, ref_mean, rtol=1e-8, atol=1e-8)
    torch.testing.assert_close(std, ref_std, rtol=1e-8, atol=0)


@pytest.mark.parametrize("name", list(KERNELS))
def test_sgpr_objective_equals_gpytorch_mll(name, data, gen):
    """SGPR's hand-written collapsed bound equals gpytorch's ExactMarginalLogLikelihood on its
    InducingPointKernel model (with the kernel's added trace term), value and gradient with
    respect to every hyperparameter and the inducing points, moved off the data."""
    gpm, tx, ty = _kind("sgpr", name, data, gen)
    with torch.no_grad():
        z = gpm.module.covar_module.inducing_points
        z.add_(0.2 * torch.randn(z.shape, generator=gen, dtype=DT))
    gpm.module.train()
    gpm.likelihood.train()
    params = gpm.trainable()
    with torch.enable_grad():
        got = gpm.objective(tx, ty)
        got_grads = torch.autograd.grad(got.sum(), params)
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(gpm.likelihood, gpm.module)
        ref = -mll(gpm.module(tx), ty)
        ref_grads = torch.autograd.grad(ref.sum(), params)
    assert got.shape == ref.shape == data["shape"]
    torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-10)
    for g, r in zip(got_grads, ref_grads, strict=True):
        torch.testing.assert_close(g, r, rtol=1e-8, atol=1e-10)
