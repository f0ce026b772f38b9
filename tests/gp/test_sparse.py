"""The inducing-point kinds (flockgp/gp/sparse.py): SGPR's collapsed bound against gpytorch's
marginal likelihood of an InducingPointKernel model, SGPR and SVGP with the inducing points at
the data against the exact GP, and the inducing points of ragged data."""

from __future__ import annotations

import gpytorch
import pytest
import torch

from flockgp.errors import ParameterError
from flockgp.gp.sparse import initial_inducing, masked_inducing

from .gp_cases import KERNELS, KINDS, fixed, gp_kind, normalized, perturb_hyperparameters

DT = torch.float64


@pytest.mark.parametrize("name", list(KERNELS))
def test_sgpr_objective_equals_gpytorch_mll(name, data, gen):
    """SGPR's hand-written collapsed bound equals gpytorch's ExactMarginalLogLikelihood on its
    InducingPointKernel model (with the kernel's added trace term), value and gradient with
    respect to every hyperparameter and the inducing points, moved off the data."""
    from .gp_cases import SGPRRef

    shape = data["shape"]
    gpm = gp_kind("sgpr", KERNELS[name], shape, inducing=8)
    perturb_hyperparameters(gpm.covar_module, gen)
    gpm.likelihood.noise = 0.02 + 0.05 * torch.rand(*shape, 1, generator=gen, dtype=DT)
    gpm.set_train_data(data["X"], data["Y"])
    assert gpm.inducing().shape[-2] == 8
    with torch.no_grad():
        z = gpm.inducing_points
        z.add_(0.2 * torch.randn(z.shape, generator=gen, dtype=DT))
    tx, ty, _ = gpm.training_data()
    # gpytorch's SGPR on the same kernel, likelihood and inducing points (the same parameters)
    ref = SGPRRef(tx, ty, gpm.likelihood, gpm.covar_module, gpm.inducing_points.detach())
    ref.covar_module.inducing_points = gpm.inducing_points
    gpm.train()
    ref.train()
    params = gpm.trainable()
    assert any(p is gpm.inducing_points for p in params)
    with torch.enable_grad():
        got = gpm.objective(tx, ty)
        got_grads = torch.autograd.grad(got.sum(), params)
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(gpm.likelihood, ref)
        want = -mll(ref(tx), ty)
        ref_grads = torch.autograd.grad(want.sum(), params)
    assert got.shape == want.shape == shape
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-10)
    for g, r in zip(got_grads, ref_grads, strict=True):
        torch.testing.assert_close(g, r, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("kernel", ["rbf", "matern52"])
def test_sgpr_and_svgp_with_inducing_at_data_equal_exact(kernel, data, gen):
    """Z = X: the Nystrom approximation is exact, so SGPR (and the optimal SVGP) equal the
    exact GP."""
    shape, p, m = data["shape"], data["p"], data["X"].shape[-2]
    kinds = {k: gp_kind(k, KERNELS[kernel], shape, inducing=m) for k in KINDS}
    exact = kinds["exact"]
    exact.covar_module.base_kernel.lengthscale = 0.5 + torch.rand(
        *shape, 1, p, generator=gen, dtype=DT
    )
    exact.likelihood.noise = 0.05
    posts = {}
    for name, gpm in kinds.items():  # the same hyperparameters for all three kinds
        gpm.covar_module.load_state_dict(exact.covar_module.state_dict())
        gpm.likelihood.load_state_dict(exact.likelihood.state_dict())
        posts[name] = fixed(gpm, data["X"], data["Y"])
    # the inducing points are the training inputs
    _, tx, _ = normalized(data["X"], data["Y"])
    torch.testing.assert_close(kinds["sgpr"].inducing(), tx, rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(kinds["svgp"].inducing(), tx, rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(kinds["sgpr"].points(), kinds["exact"].points(), rtol=0, atol=0)
    ref = posts["exact"]
    xt = data["Xt"]
    scale = float(ref.mean(xt).abs().max())
    for name, tol in (("sgpr", 1e-6), ("svgp", 1e-4)):
        torch.testing.assert_close(posts[name].mean(xt), ref.mean(xt), rtol=tol, atol=tol * scale)
    _, s_ref = ref.mean_std(xt)
    _, s_sgpr = posts["sgpr"].mean_std(xt)
    torch.testing.assert_close(s_sgpr, s_ref, rtol=1e-5, atol=1e-6 * float(s_ref.max()))


@pytest.mark.parametrize(("m", "count", "num"), [(14, 14, 5), (14, 9, 5), (14, 3, 5), (14, 8, 7),
                                                 (30, 29, 13), (9, 9, 1), (9, 4, 1)])  # fmt: skip
def test_masked_inducing_are_the_compacted_ones(m, count, num, gen):
    x = torch.randn(1, m, 2, generator=gen, dtype=DT)
    mask = (torch.arange(m) < count).unsqueeze(0)
    z, v = masked_inducing(x, num, mask)
    ref = initial_inducing(x[:, :count], num)
    k = ref.shape[-2]
    assert z.shape == (1, min(num, m), 2)
    assert v[0].tolist() == [1.0] * k + [0.0] * (z.shape[-2] - k)
    torch.testing.assert_close(z[:, :k], ref, rtol=0, atol=0)


@pytest.mark.parametrize("kind", ["sgpr", "svgp"])
def test_ragged_data_keep_the_valid_inducing_points(kind, ragged):
    """A GP with c valid points keeps min(M, c) of its M = min(inducing, m) inducing points,
    those of its valid points alone, and the rest masked out."""
    X, Y, mask, count, _ = ragged
    gpm = gp_kind(kind, KERNELS["rbf"], X.shape[:2] + Y.shape[-1:], inducing=5)
    gpm.set_train_data(X, Y, mask)
    z, v = gpm.inducing(), gpm.inducing_valid
    assert z.shape[-2] == 5 and v.shape == z.shape[:-1]
    valid = count.clamp_max(5).unsqueeze(-1).expand(v.shape[:-1]).to(DT)  # min(M, c) per GP
    torch.testing.assert_close(v.sum(-1), valid, rtol=0, atol=0)
    tx = gpm.training_data()[0]
    for i in range(count.shape[0]):
        for b in range(count.shape[1]):
            c = int(count[i, b])
            ref = initial_inducing(tx[i, b, :, :c], 5)
            torch.testing.assert_close(z[i, b, :, : ref.shape[-2]], ref, rtol=0, atol=0)


@pytest.mark.parametrize("kind", ["sgpr", "svgp"])
def test_kept_partly_masked_inducing_points_on_data_no_longer_ragged(kind):
    """A switch without a refit whose data are no longer ragged (mask None) can keep a GP's
    old, partly masked inducing points (they bound its new data better). Its posterior is then
    that of its valid inducing points alone: with Sigma = (K_uu + K_uf Lambda^-1 K_fu)^-1,
    mean K_*u Sigma K_uf Lambda^-1 y and variance k_** - K_*u K_uu^-1 K_u* + K_*u Sigma K_u*
    (Titsias 2009): SVGP at its optimal q(u), Lambda = s^2 I, K_uu and k_** plus its jitter;
    SGPR with gpytorch's diagonal correction, Lambda = s^2 I + diag(K_ff - Q_ff)."""
    from flockgp.gp.fit import FitOptions
    from flockgp.gp.model import make_model

    gen = torch.Generator().manual_seed(0)
    n, batch, d, m = 1, 2, 1, 6
    X = torch.rand(n, batch, m, 1, generator=gen, dtype=DT) * 4 - 2
    Y = torch.sin(2 * X) + 0.1 * torch.randn(n, batch, m, 1, generator=gen, dtype=DT)
    mask = torch.ones(n, batch, m, dtype=torch.bool)
    mask[0, 1, 3:] = False  # GP (0, 1): 3 valid points, so 3 of its 4 inducing points
    fit = FitOptions("adam", iters=5, warm_iters=5)
    gpm = make_model(kind, batch_shape=(n, batch, d), inducing=4, noise_std=0.1, fit=fit)
    gpm = gpm.double()
    gpm.condition(X, Y, refit=True, mask=mask)
    # the next switch: GP (0, 1)'s new samples repeat its first three, all 6 slots valid
    X2, Y2 = X.clone(), Y.clone()
    X2[0, 1, 3:], Y2[0, 1, 3:] = X[0, 1, :3], Y[0, 1, :3]
    gpm.condition(X2, Y2, refit=False, mask=None)
    tx, ty, w = gpm.training_data()
    v = gpm.point_mask()
    assert w is None and v is not None and v[0, 1, 0].tolist() == [1.0, 1.0, 1.0, 0.0]
    xs = torch.linspace(-2, 2, 7, dtype=DT).reshape(1, 1, 7, 1).expand(n, batch, 7, 1)
    xn = gpm.transform.x(xs)
    mean, var = gpm.latent(xn)
    jit = gpm.diag_jitter if kind == "svgp" else 0.0
    z, s2 = gpm.inducing().detach(), gpm.noise
    kuu_all, kuf_all = gpm.kernel_matrix(z, z), gpm.kernel_matrix(z, tx)
    ksu_all = gpm.kernel_matrix(xn.unsqueeze(2), z)
    kss_all = gpm.kernel_matrix(xn.unsqueeze(2), xn.unsqueeze(2), diag=True)
    for b in range(batch):
        keep = v[0, b, 0].bool()
        kuu = kuu_all[0, b, 0][keep][:, keep] + jit * torch.eye(int(keep.sum()), dtype=DT)
        kuf, ksu = kuf_all[0, b, 0][keep], ksu_all[0, b, 0][:, keep]
        lam = s2[0, b, 0].expand(m)  # SGPR: + diag(K_ff - Q_ff), gpytorch's default
        if kind == "sgpr" and gpytorch.settings.sgpr_diagonal_correction.on():
            kff = gpm.kernel_matrix(tx, tx, diag=True)[0, b, 0]
            lam = lam + (kff - (kuf * torch.linalg.solve(kuu, kuf)).sum(0)).clamp_min(0.0)
        sigma = torch.linalg.inv(kuu + (kuf / lam) @ kuf.T)
        want_mean = ksu @ sigma @ (kuf / lam) @ ty[0, b, 0]
        want_var = (
            kss_all[0, b, 0] + jit
            - (ksu @ torch.linalg.solve(kuu, ksu.T)).diagonal()
            + (ksu @ sigma @ ksu.T).diagonal()
        )  # fmt: skip
        torch.testing.assert_close(mean[0, b, 0], want_mean, rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(var[0, b, 0], want_var, rtol=1e-9, atol=1e-9)


def _rbf_with_prior(batch_shape=(), ard_num_dims=None):
    bs = torch.Size(batch_shape)
    prior = gpytorch.priors.GammaPrior(2.0, 0.2)
    base = gpytorch.kernels.RBFKernel(
        batch_shape=bs, ard_num_dims=ard_num_dims, lengthscale_prior=prior
    )
    return gpytorch.kernels.ScaleKernel(base, batch_shape=bs)


@pytest.mark.parametrize("kind", ["sgpr", "svgp"])
def test_a_kernel_with_priors_is_refused_by_the_sparse_kinds(kind):
    """Their objectives have no prior term (gpytorch's SVGP ELBO has, on full data only): a
    kernel with a hyperparameter prior is refused, naming it, rather than fitted without."""
    with pytest.raises(ParameterError) as info:
        gp_kind(kind, _rbf_with_prior, (1, 2, 1), inducing=4)
    assert info.value.param == "kernel" and "lengthscale_prior" in str(info.value)
    exact = gp_kind("exact", _rbf_with_prior, (1, 2, 1))  # the exact GP keeps them
    assert any("lengthscale_prior" in name for name, *_ in exact.named_priors())


@pytest.mark.parametrize("masked", [False, True])
def test_collapsed_bounds_closed_form_gradient_is_the_finite_differences(masked, gen):
    """The collapsed bound's gradient in K_uu, K_uf, diag K_ff, s^2 and y (closed form,
    flockgp.gp.sparse._CollapsedBound) against finite differences (torch.autograd.gradcheck),
    with ragged data (masked columns of K_uf zero, as masked_kernels makes them); its value
    against log N(y | 0, Q + s^2 I) - tr(K - Q) / (2 s^2) over the valid points alone,
    dense."""
    from flockgp.gp.sparse import _CollapsedBound

    batch, M, m = 3, 4, 6
    w = torch.ones(batch, m, dtype=DT)
    if masked:
        w[0, 4:], w[2, 1] = 0.0, 0.0  # 4 and 5 valid points of 6
    count = w.sum(-1)
    root = torch.randn(batch, M, M, generator=gen, dtype=DT)
    kuf = torch.randn(batch, M, m, generator=gen, dtype=DT)
    kff = 3.0 + torch.rand(batch, m, generator=gen, dtype=DT)
    noise = 0.1 + torch.rand(batch, 1, generator=gen, dtype=DT)
    y = torch.randn(batch, m, generator=gen, dtype=DT)

    def bound(root, kuf, kff, noise, y):  # K_uu symmetric positive definite by construction
        kuu = root @ root.mT + torch.eye(M, dtype=DT)
        return _CollapsedBound.apply(kuu, kuf * w.unsqueeze(-2), kff, noise, y * w, w, count)

    inputs = [t.clone().requires_grad_() for t in (root, kuf, kff, noise, y)]
    assert torch.autograd.gradcheck(bound, inputs, eps=1e-6, atol=1e-7, rtol=1e-5)
    got = bound(*inputs).detach()
    for b in range(batch):
        keep = w[b].bool()
        kuu = root[b] @ root[b].mT + torch.eye(M, dtype=DT)
        B = kuf[b][:, keep]
        q = B.mT @ torch.linalg.solve(kuu, B)
        cov = q + noise[b] * torch.eye(int(keep.sum()), dtype=DT)
        log_n = torch.distributions.MultivariateNormal(torch.zeros_like(y[b][keep]), cov)
        want = log_n.log_prob(y[b][keep]) - (kff[b][keep] - q.diagonal()).sum() / (2 * noise[b])
        torch.testing.assert_close(got[b], (want / count[b]).squeeze(), rtol=1e-12, atol=1e-12)
