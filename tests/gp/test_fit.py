"""Marginal-likelihood fits (flockgp/gp/fit.py): the direct exact objective against gpytorch's,
its analytic gradient, fits that recover known hyperparameters, and the per-GP L-BFGS against
Adam and scikit-learn (the optimizer itself: test_lbfgs.py)."""

from __future__ import annotations

import functools

import gpytorch
import numpy as np
import pytest
import torch
from _tiers import quick_sample
from linear_operator import to_dense

from flockgp.artifacts import gp_report
from flockgp.gp import Exact, FitOptions, GPLearner, exact_mll, make_kernel
from flockgp.gp import kernels as K
from flockgp.gp.fit import ADAM_LR, LBFGS_FIRST_STEP, _GaussianLogLik, closed_form_kernel
from flockgp.gp.linalg import jittered_cholesky
from flockgp.layout import agent_major

from .gp_cases import KERNELS, ExactRef, gp_kind, perturb_hyperparameters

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
        model=functools.partial(Exact, noise_std=0.1),
        fit=FitOptions(optimizer=optimizer, lr=lr, iters=iters),
    ).bind(n, B, X.shape[-1])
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
    model = ExactRef(x, y, lik, kern).double()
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


CLOSED_FORM_CASES = [(k, ard, masked) for k in ("rbf", "matern32", "matern52")
                     for ard in (True, False) for masked in (False, True)]  # fmt: skip


@pytest.mark.parametrize(("kernel_name", "ard", "masked"), CLOSED_FORM_CASES)
def test_closed_form_gradient_equals_autograd_through_gpytorch(kernel_name, ard, masked):
    """exact_mll's closed-form hyperparameter gradient (_ScaledStationaryLogLik) against
    autograd through gpytorch's kernel and torch's MultivariateNormal on each GP's valid
    points alone: value and gradient in every raw parameter, ARD or one shared lengthscale,
    with and without a mask (ragged data)."""
    g = torch.Generator().manual_seed(len(kernel_name) + 2 * ard + masked)
    shape, m, p = torch.Size([2, 3]), 12, 3
    x = 2.0 * torch.randn(*shape, m, p, generator=g, dtype=DT)
    y = torch.sin(x.sum(-1)) + 0.1 * torch.randn(*shape, m, generator=g, dtype=DT)
    kern = KERNELS[kernel_name](batch_shape=shape, ard_num_dims=p if ard else None).double()
    with torch.no_grad():  # every GP its own hyperparameters
        for raw in (kern.base_kernel.raw_lengthscale, kern.raw_outputscale):
            raw.add_(torch.randn(raw.shape, generator=g, dtype=DT))
    lik = gpytorch.likelihoods.GaussianLikelihood(batch_shape=shape).double()
    lik.noise = 0.05 + 0.2 * torch.rand(*shape, 1, generator=g, dtype=DT)
    mask = None
    if masked:
        mask = (torch.rand(*shape, m, generator=g) > 0.4).to(DT)
        mask[0, 0, :3] = 1.0  # at least three valid points each
        y = y * mask
    ours = exact_mll(kern, lik, x, y, mask=mask)
    assert ours.grad_fn.name() == "_ScaledStationaryLogLikBackward"
    params = [*kern.parameters(), *lik.parameters()]
    full = to_dense(kern.forward(x, x))  # gpytorch's kernel matrices, (2, 3, m, m)
    refs = []
    for i in range(shape[0]):
        for j in range(shape[1]):
            keep = torch.ones(m, dtype=torch.bool) if mask is None else mask[i, j].bool()
            c = int(keep.sum())
            cov = full[i, j][keep][:, keep] + lik.noise[i, j] * torch.eye(c, dtype=DT)
            mvn = torch.distributions.MultivariateNormal(torch.zeros(c, dtype=DT), cov)
            refs.append(mvn.log_prob(y[i, j][keep]) / c)
    ref = torch.stack(refs).view(shape)
    torch.testing.assert_close(ours, ref, rtol=1e-11, atol=1e-12)
    g_ours = torch.autograd.grad(ours.sum(), params)
    g_ref = torch.autograd.grad(ref.sum(), params)
    for a, b in zip(g_ours, g_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-11 * float(b.abs().max()))


BROADCAST_CASES = [  # (kernel batch, likelihood batch, x shape, y batch, masked)
    ((), (), (3, 7, 2), (3,), True),
    ((2,), (), (4, 2, 7, 2), (4, 2), True),
    ((), (3,), (7, 2), (3,), False),
    ((), (), (7, 2), (3,), False),
]


@pytest.mark.parametrize("kernel_name", ["rbf", "matern52", "rq"])
@pytest.mark.parametrize("case", range(len(BROADCAST_CASES)))
def test_exact_mll_broadcasts_batches_and_differentiates_the_targets(kernel_name, case):
    """Hyperparameters or inputs shared over a batch broadcast as in gpytorch, and the
    targets take a gradient, on both paths (closed form, autograd): against torch's
    MultivariateNormal on each GP's valid points, with gradients in the raw parameters and
    in y."""
    k_shape, l_shape, x_shape, y_shape, masked = BROADCAST_CASES[case]
    g = torch.Generator().manual_seed(case)
    m = x_shape[-2]
    x = torch.randn(*x_shape, generator=g, dtype=DT)
    y = torch.randn(*y_shape, m, generator=g, dtype=DT).requires_grad_(True)
    kern = KERNELS[kernel_name](batch_shape=torch.Size(k_shape), ard_num_dims=2).double()
    lik = gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size(l_shape)).double()
    lik.noise = 0.05 + 0.1 * torch.rand(*l_shape, 1, generator=g, dtype=DT)
    mask = None
    if masked:
        mask = (torch.rand(*y_shape, m, generator=g) > 0.3).to(DT)
        mask[..., :2] = 1.0
    ours = exact_mll(kern, lik, x, y if mask is None else y * mask, mask=mask)
    assert ours.shape == y_shape
    full = to_dense(kern.forward(x, x)).expand(*y_shape, m, m)
    noise = lik.noise.expand(*y_shape, 1)
    refs = []
    for idx in np.ndindex(*y_shape):
        keep = torch.ones(m, dtype=torch.bool) if mask is None else mask[idx].bool()
        c = int(keep.sum())
        cov = full[idx][keep][:, keep] + noise[idx] * torch.eye(c, dtype=DT)
        mvn = torch.distributions.MultivariateNormal(torch.zeros(c, dtype=DT), cov)
        refs.append(mvn.log_prob(y[idx][keep]) / c)
    ref = torch.stack(refs).view(y_shape)
    torch.testing.assert_close(ours, ref, rtol=1e-11, atol=1e-12)
    params = [*kern.parameters(), *lik.parameters(), y]
    for a, b in zip(
        torch.autograd.grad(ours.sum(), params), torch.autograd.grad(ref.sum(), params), strict=True
    ):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-11 * float(b.abs().max()))


@pytest.mark.parametrize("kernel_name", ["rbf", "matern32", "matern52"])
def test_pairs_at_zero_distance_add_nothing_to_the_lengthscale_gradient(kernel_name):
    """At lengthscale 1e-6 every pair of distinct points is uncorrelated to round-off, so that
    A = (o + s^2) I and the exact gradient in the lengthscales is 0; the closed form gives 0
    exactly (the diagonal's round-off in the expansion would give about 1e-4, above L-BFGS's
    gradient tolerance), also with a duplicated point."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 6, 2, generator=g, dtype=DT)
    x[:, 1] = x[:, 0]  # a duplicate: F = 1 there, its pair's difference 0
    y = torch.randn(2, 6, generator=g, dtype=DT)
    kern = KERNELS[kernel_name](batch_shape=torch.Size([2]), ard_num_dims=2).double()
    kern.base_kernel.lengthscale = torch.full((2, 1, 2), 1e-6, dtype=DT)
    lik = gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size([2])).double()
    value = exact_mll(kern, lik, x, y)
    assert value.grad_fn.name() == "_ScaledStationaryLogLikBackward"
    (grad,) = torch.autograd.grad(value.sum(), [kern.base_kernel.raw_lengthscale])
    assert bool((grad == 0).all()), grad


@pytest.mark.parametrize("kernel_name", list(KERNELS))
def test_the_closed_form_kernels_and_a_subset_of_another_is_refused(kernel_name):
    """closed_form_kernel: ScaleKernel over RBF, Matern 3/2 and 5/2; the others (Matern 1/2,
    whose gradient is singular at r = 0, RQ, sums, products, any other) go through autograd,
    and a subset's objective of those is refused (the exact GP evaluates them by
    on_subset)."""
    shape = torch.Size([2])
    kern = KERNELS[kernel_name](batch_shape=shape, ard_num_dims=2).double()
    want = kernel_name in ("rbf", "matern32", "matern52")
    assert closed_form_kernel(kern) is want
    lik = gpytorch.likelihoods.GaussianLikelihood(batch_shape=shape).double()
    x, y = torch.randn(2, 5, 2, dtype=DT), torch.randn(2, 5, dtype=DT)
    name = exact_mll(kern, lik, x, y).grad_fn.name()
    assert (name == "_ScaledStationaryLogLikBackward") is want
    if not want:
        with pytest.raises(ValueError, match="closed-form kernel"):
            exact_mll(kern, lik, x[:1], y[:1], subset=lambda t: t[:1])


@pytest.mark.parametrize("m", [1, 4, 9])
def test_gaussian_log_likelihood_gradient_equals_finite_differences(m):
    """The analytic backward of the exact objective against torch's numerical Jacobian."""
    g = torch.Generator().manual_seed(m)
    b = torch.randn(2, 3, m, m, generator=g, dtype=DT)
    a = (b @ b.mT + m * torch.eye(m, dtype=DT)).requires_grad_(True)
    y = torch.randn(2, 3, m, generator=g, dtype=DT, requires_grad=True)

    def f(a, y):  # symmetric in a, as the kernel matrices it is used on
        return _GaussianLogLik.apply(0.5 * (a + a.mT), y)

    assert torch.autograd.gradcheck(f, (a, y), eps=1e-6, atol=1e-7)
    direct = torch.distributions.MultivariateNormal(torch.zeros(m, dtype=DT), a.detach())
    torch.testing.assert_close(f(a, y).detach(), direct.log_prob(y.detach()) / m)


@pytest.mark.parametrize("rank", [1, 3])
def test_exact_objective_on_singular_matrices_is_that_of_the_jittered_matrix(rank):
    """K + s^2 I that does not factor (rank-deficient PSD, s^2 = 0): the objective's value and
    gradient are those of log N(y; 0, A + e I), e the jitter that made it factor."""
    g = torch.Generator().manual_seed(rank)
    m = 6
    f = torch.randn(2, m, rank, generator=g, dtype=DT)
    a = (f @ f.mT).requires_grad_(True)
    y = torch.randn(2, m, generator=g, dtype=DT)
    assert bool((torch.linalg.cholesky_ex(a.detach())[1] > 0).all())
    value = _GaussianLogLik.apply(a, y)
    (grad,) = torch.autograd.grad(value.sum(), a)
    _, bad, jit = jittered_cholesky(a.detach())
    assert not bool(bad.any()) and jit > 0
    scale = a.detach().diagonal(dim1=-2, dim2=-1).mean(-1)
    shifted = a.detach().clone().requires_grad_(True)
    cov = shifted + (jit * scale)[:, None, None] * torch.eye(m, dtype=DT)
    ref = torch.distributions.MultivariateNormal(torch.zeros(m, dtype=DT), cov).log_prob(y) / m
    torch.testing.assert_close(value.detach(), ref.detach(), rtol=1e-9, atol=1e-9)
    (ref_grad,) = torch.autograd.grad(ref.sum(), shifted)
    sym = 0.5 * (ref_grad + ref_grad.mT)  # the analytic gradient is the symmetric one
    torch.testing.assert_close(grad, sym, rtol=1e-6, atol=1e-6)


def test_the_objective_names_a_gp_whose_matrix_fails_even_the_largest_jitter():
    """An indefinite K + s^2 I (a negative eigenvalue of half its scale) raises the error that
    names its GP, a LinAlgError (a line search rejects the step), where the finite partial
    factor LAPACK leaves would have given a value."""
    from flockgp.gp.linalg import GPCholeskyError

    q = torch.linalg.qr(torch.randn(4, 4, generator=torch.Generator().manual_seed(0), dtype=DT))[0]
    bad = q @ torch.diag(torch.tensor([1.0, 1.0, 1.0, -0.5], dtype=DT)) @ q.mT
    a = torch.stack([torch.eye(4, dtype=DT), bad])
    with pytest.raises(GPCholeskyError, match=r"batch index \(1,\)") as info:
        _GaussianLogLik.apply(a, torch.ones(2, 4, dtype=DT))
    assert isinstance(info.value, torch.linalg.LinAlgError) and info.value.jitter == 1e-2


# ------------------------------------------------------------------ L-BFGS (FitOptions)
#: a GP may end in another local optimum than Adam's by less than this log-likelihood (nats):
#: the noise-only GPs' optima (outputscale 0, or a short-lengthscale fit of the noise) differ
#: by about 1.6 at m = 500, a likelihood ratio of no significance
LBFGS_VS_ADAM_NATS = 2.0


def _normalized(learner, data):
    """The fit's normalized inputs (n, m, p), targets (n, m, d) and test inputs (n, T, p)."""
    x_norm, y_norm = learner.model.transform.x, learner.model.transform.y
    xn = x_norm(data["X"])[:, 0]
    yn = y_norm(data["Y"])[:, 0]
    vt = data["states"][:, :, 0, 1]  # (T, n, d)
    tn = x_norm(vt.transpose(0, 1).unsqueeze(1))[:, 0]
    return xn.numpy(), yn.numpy(), tn.numpy()


def _hypers(learner) -> dict[str, np.ndarray]:
    """outputscale o (n, d), lengthscales l (n, d, p) and noise s^2 (n, d), normalized units."""
    kernel = learner.model.covar_module
    return {
        "outputscale": kernel.outputscale.detach()[:, 0].numpy(),
        "lengthscale": kernel.base_kernel.lengthscale.detach()[:, 0, :, 0].numpy(),
        "noise": learner.model.likelihood.noise.detach()[:, 0, :, 0].numpy(),
    }


def _sklearn_fixed(sp, learner, data):
    """scikit-learn's GPs with flockgp's fitted hyperparameters fixed: their log marginal
    likelihoods (n d,) and their means at the held-out states (T, n, 1, d), force units."""
    xn, yn, tn = _normalized(learner, data)
    gps = sp.sklearn_fit(xn, yn, _hypers(learner), fixed=True)
    lml = np.array([gp.log_marginal_likelihood_value_ for gp in gps])
    n, d = xn.shape[0], yn.shape[-1]
    out = np.empty((n, tn.shape[1], d))
    for k, gp in enumerate(gps):
        i, j = divmod(k, d)
        out[i, :, j] = gp.predict(tn[i])
    y_norm = learner.model.transform.y
    loc, scale = y_norm.loc[:, 0].numpy(), y_norm.scale[:, 0].numpy()  # (n, d)
    return lml, (out * scale[:, None] + loc[:, None]).transpose(1, 0, 2)[:, :, None]


@pytest.mark.parametrize(
    ("m", "agents"), [(200, 2), pytest.param(200, 4, marks=pytest.mark.slow),
                      pytest.param(500, 2, marks=pytest.mark.slow)]
)  # fmt: skip
def test_lbfgs_fits_noise_only_gps_at_least_as_well_as_adam(m, agents, monkeypatch):
    """The tetra peer data (the GPs of agents 2 and 4 and two more see noise only): one
    L-BFGS over the summed objective drove their raw parameters to +-2000 and failed with a
    non-PD kernel matrix. Per-GP L-BFGS fits without error, every GP's marginal likelihood
    (scikit-learn's, at the fitted hyperparameters) is at least Adam's, and the means equal
    scikit-learn's.
    agents = 2: agents 1 and 2 alone (the GPs are independent; they hold the three GPs that end
    in another optimum than Adam's and agent 2's noise-only ones), to halve the time."""
    pytest.importorskip("sklearn")
    from benchmarks import sklearn_peer as sp

    data = {k: v[:agents] if k in ("X", "Y") else v[:, :agents]
            for k, v in sp.make_data(m, 10).items()}  # fmt: skip
    monkeypatch.setattr(sp, "N", agents)
    lml, preds = {}, {}
    for opt in ("adam", "lbfgs"):
        model = functools.partial(Exact, noise_std=sp.NOISE_STD)
        fit = FitOptions(optimizer=opt, iters=100)
        learner = GPLearner(budget=m, model=model, fit=fit).bind(agents, sp.B, sp.D)
        learner.fit_offline(data["X"], data["Y"])
        lml[opt], theirs = _sklearn_fixed(sp, learner, data)
        with torch.inference_mode():
            ours = torch.stack([learner.mean(s) for s in data["states"]]).numpy()
        assert np.abs(theirs - ours).max() <= 1e-8 * np.abs(ours).max()
        preds[opt] = ours
        for value in learner.model.hyperparameters().values():
            assert bool(torch.isfinite(value).all())
    assert lml["lbfgs"].shape == (agents * sp.D,)
    assert (lml["lbfgs"] >= lml["adam"] - LBFGS_VS_ADAM_NATS).all(), lml["lbfgs"] - lml["adam"]
    assert lml["lbfgs"].sum() > lml["adam"].sum() + 100.0  # Adam's 100 steps stop short
    truth = data["f_test"].numpy()
    assert np.sqrt(np.mean((preds["lbfgs"] - truth) ** 2)) < 2.0 * sp.NOISE_STD


SUBSET_CASES = [(k, n, c) for k in ("exact", "sgpr") for n in ("rbf", "matern32", "sum", "periodic")
                for c in ("full", "ragged")]  # fmt: skip


@pytest.mark.parametrize(
    ("kind", "kernel", "case"),
    quick_sample(SUBSET_CASES, 4, ids=["-".join(c) for c in SUBSET_CASES]),
)
def test_the_objective_of_a_subset_is_those_gps_of_the_whole(kind, kernel, case, request, gen):
    """objective(tx, ty, index) (what L-BFGS evaluates for the GPs still searching) is the
    whole batch's objective at those GPs, value and gradient in every trainable parameter
    (zero at the other GPs), with every GP its own hyperparameters."""
    if case == "full":
        data = request.getfixturevalue("data")
        X, Y, mask, shape = data["X"], data["Y"], None, data["shape"]
    else:
        X, Y, mask, _, _ = request.getfixturevalue("ragged")
        shape = (*X.shape[:2], Y.shape[-1])
    gpm = gp_kind(kind, KERNELS[kernel], shape, inducing=6)
    perturb_hyperparameters(gpm.covar_module, gen)
    gpm.likelihood.noise = 0.02 + 0.05 * torch.rand(*shape, 1, generator=gen, dtype=DT)
    gpm.set_train_data(X, Y, mask)
    tx, ty, _ = gpm.training_data()
    assert gpm.takes_index(ty.shape[-1])
    flat = torch.tensor([5, 0, 3], dtype=torch.long)  # out of order, not contiguous
    where = torch.unravel_index(flat, shape)
    params = gpm.trainable()
    gpm.train()
    with torch.enable_grad():
        whole = gpm.objective(tx, ty)
        want = torch.autograd.grad(whole[where].sum(), params)
        part = gpm.objective(tx, ty, where)
        got = torch.autograd.grad(part.sum(), params)
    gpm.eval()
    assert part.shape == (3,)
    torch.testing.assert_close(part, whole[where].detach(), rtol=1e-12, atol=0)
    for a, b, p in zip(got, want, params, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12 * float(b.abs().max()))
        others = torch.ones(shape, dtype=torch.bool)
        others[where] = False
        assert bool((a[others] == 0).all()), p.shape


@pytest.mark.parametrize("optimizer", ["adam", "lbfgs"])
@pytest.mark.parametrize("stop_after", [0, 3])
def test_a_fit_ends_at_the_iteration_after_a_stop(optimizer, stop_after):
    """runtime.STOP (a run's SIGINT or SIGTERM) ends a fit at its next iteration, with the
    parameters it reached: a quadratic that takes many iterations stops after the evaluation
    that set it (Adam: after its steps; L-BFGS: at its last accepted point), and a fit that
    starts stopped evaluates nothing and leaves its parameters as they were."""
    from flockgp.gp.fit import minimize
    from flockgp.runtime import STOP

    x = torch.nn.Parameter(torch.full((4, 1), 10.0, dtype=torch.float64))
    calls = []

    def loss(index=None):
        calls.append(1)
        if len(calls) >= stop_after:
            STOP.set()
        v = x if index is None else x[index]
        return (v - 3.0).square().sum(-1)

    opts = FitOptions(optimizer=optimizer, iters=500, lr=0.01)
    if stop_after == 0:
        STOP.set()
    try:
        minimize([x], loss, opts, 500, batch_shape=(4,), subsets=optimizer == "lbfgs")
    finally:
        STOP.clear()
    assert len(calls) == stop_after, calls
    moved = not torch.equal(x.detach(), torch.full((4, 1), 10.0, dtype=torch.float64))
    if optimizer == "adam" or stop_after == 0:
        assert moved is (stop_after > 0)
    assert bool((x.detach() > 9.0).all())  # far from the optimum at 3: the fit did not run on


@pytest.mark.parametrize(
    ("optimizer", "lr", "expected"),
    [
        ("adam", None, ADAM_LR),
        ("lbfgs", None, LBFGS_FIRST_STEP),
        ("adam", 0.2, 0.2),
        ("lbfgs", 0.5, 0.5),
    ],
)
def test_fit_lr_default_is_the_optimizers(optimizer, lr, expected):
    """gp.fit.lr null: Adam's 0.05, L-BFGS's unit first step (L-BFGS-B's); a given lr is kept,
    and a null one stays null through ``dataclasses.replace`` with the other optimizer."""
    import dataclasses

    assert (ADAM_LR, LBFGS_FIRST_STEP) == (0.05, 1.0)
    options = FitOptions(optimizer=optimizer, lr=lr)
    assert options.lr == lr and options.step_size == expected
    other = "adam" if optimizer == "lbfgs" else "lbfgs"
    swapped = dataclasses.replace(options, optimizer=other).step_size
    assert swapped == (lr if lr is not None else FitOptions(optimizer=other).step_size)


@pytest.mark.parametrize("optimizer", ["adam", "lbfgs"])
def test_a_first_fit_is_timed_without_the_optimizers_import(optimizer):
    """torch's optimizers import torch._dynamo on first construction (about a second): a
    process's first Adam fit imports it before its clock starts (a sweep's first job reported
    it as fit time); L-BFGS, which uses no torch optimizer, imports nothing."""
    import subprocess
    import sys

    code = f"""
import sys
import torch
from flockgp.gp import Exact, FitOptions, GPLearner
import flockgp.gp.model as model_module
assert "torch._dynamo" not in sys.modules, "imported before any fit"
seen = []
real = model_module.minimize
def minimize(*args, **kwargs):
    seen.append("torch._dynamo" in sys.modules)
    return real(*args, **kwargs)
model_module.minimize = minimize
learner = GPLearner(budget=8, model=Exact, fit=FitOptions(optimizer="{optimizer}", iters=2))
learner.bind(2, 1, 2)
X = torch.randn(2, 1, 8, 2, dtype=torch.float64)
learner.fit_offline(X, torch.randn(2, 1, 8, 2, dtype=torch.float64))
print(seen)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ("[True]" if optimizer == "adam" else "[False]")
