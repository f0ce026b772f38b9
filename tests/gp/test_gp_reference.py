"""CachedPosterior against independent references: closed-form numpy and scikit-learn."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

from flockgp.gp import Affine, kernels

from .gp_cases import cache, gp_kind, set_data

DT = torch.float64
NU = {"rbf": None, "matern52": 2.5, "matern32": 1.5, "matern12": 0.5}


def _np_kernel(a, b, ls, s, nu):
    r = np.sqrt(((a[:, None, :] / ls - b[None, :, :] / ls) ** 2).sum(-1))
    if nu is None:
        return s * np.exp(-0.5 * r**2)
    if nu == 0.5:
        return s * np.exp(-r)
    if nu == 1.5:
        return s * (1 + np.sqrt(3) * r) * np.exp(-np.sqrt(3) * r)
    return s * (1 + np.sqrt(5) * r + 5 / 3 * r**2) * np.exp(-np.sqrt(5) * r)


def _factory(name):
    return kernels.rbf if NU[name] is None else functools.partial(kernels.matern, nu=NU[name])


def _build(name, data, gen):
    """An exact GP kind with random fixed hyperparameters on the data; its cached posterior."""
    shape, p = data["shape"], data["p"]
    gpm = gp_kind("exact", _factory(name), shape, p)
    gpm.kernel.base_kernel.lengthscale = 0.4 + torch.rand(*shape, 1, p, generator=gen, dtype=DT)
    gpm.kernel.outputscale = 0.5 + torch.rand(*shape, generator=gen, dtype=DT)
    gpm.likelihood.noise = 0.01 + 0.1 * torch.rand(*shape, 1, generator=gen, dtype=DT)
    tx, ty = set_data(gpm, data["X"], data["Y"])
    return gpm, cache(gpm, tx, ty)


def _raw_hypers(gpm, b, i, j):
    """Hyperparameters of GP (b, i, j) in raw units (the normalization undone)."""
    kern, lik, x_norm, y_norm = gpm.kernel, gpm.likelihood, gpm.x_norm, gpm.y_norm
    ls = kern.base_kernel.lengthscale[b, i, j, 0].detach().numpy() * x_norm.scale[b, i].numpy()
    ys2 = float(y_norm.scale[b, i, j]) ** 2
    s = float(kern.outputscale[b, i, j].detach()) * ys2
    noise = float(lik.noise[b, i, j, 0].detach()) * ys2
    return ls, s, noise, float(y_norm.loc[b, i, j])


@pytest.mark.parametrize("name", list(NU))
def test_cached_posterior_equals_closed_form_and_sklearn(name, data, gen):
    gpm, post = _build(name, data, gen)
    mean, std = post.mean_std(data["Xt"])
    mean_only = post.mean(data["Xt"])
    B, n, d = data["shape"]
    for b in range(B):
        for i in range(n):
            X = data["X"][b, i].numpy()
            xt = data["Xt"][b, i][None].numpy()
            for j in range(d):
                ls, s, noise, loc = _raw_hypers(gpm, b, i, j)
                y = data["Y"][b, i, :, j].numpy() - loc
                # closed form, eq. (9): mu = k^T (K + s^2 I)^-1 y, var = k** - k^T (.)^-1 k
                kxx = _np_kernel(X, X, ls, s, NU[name]) + noise * np.eye(len(X))
                ks = _np_kernel(xt, X, ls, s, NU[name])[0]
                mu_ref = loc + ks @ np.linalg.solve(kxx, y)
                var_ref = s - ks @ np.linalg.solve(kxx, ks)
                np.testing.assert_allclose(float(mean[b, i, j]), mu_ref, rtol=1e-8)
                np.testing.assert_allclose(float(mean_only[b, i, j]), mu_ref, rtol=1e-8)
                np.testing.assert_allclose(float(std[b, i, j]) ** 2, var_ref, rtol=1e-8)
                # scikit-learn with the same fixed hyperparameters
                base = RBF(ls, "fixed") if NU[name] is None else Matern(ls, "fixed", nu=NU[name])
                kernel = ConstantKernel(s, "fixed") * base + WhiteKernel(noise, "fixed")
                gpr = GaussianProcessRegressor(kernel, alpha=1e-300, optimizer=None)
                gpr.fit(X, y)
                mu_sk, std_sk = gpr.predict(xt, return_std=True)
                np.testing.assert_allclose(float(mean[b, i, j]), loc + mu_sk[0], rtol=1e-8)
                # sklearn's std at a test point includes the white noise; ours is latent
                np.testing.assert_allclose(
                    float(std[b, i, j]) ** 2 + noise, std_sk[0] ** 2, rtol=1e-8
                )


def test_batch_equals_stacked_single(data, gen):
    """Batched posterior of (B, n, d) GPs equals each GP built alone."""
    gpm, post = _build("rbf", data, gen)
    kern, lik, x_norm, y_norm = gpm.kernel, gpm.likelihood, gpm.x_norm, gpm.y_norm
    mean, std = post.mean_std(data["Xt"])
    B, n, d = data["shape"]
    p, m = data["p"], data["X"].shape[-2]
    for b in range(B):
        for i in range(n):
            one = gp_kind("exact", kernels.rbf, (1, 1, d), p)
            k1, l1 = one.kernel, one.likelihood
            k1.base_kernel.lengthscale = kern.base_kernel.lengthscale[b : b + 1, i : i + 1]
            k1.outputscale = kern.outputscale[b : b + 1, i : i + 1]
            l1.noise = lik.noise[b : b + 1, i : i + 1]
            xn1 = Affine(x_norm.loc[b : b + 1, i : i + 1], x_norm.scale[b : b + 1, i : i + 1])
            yn1 = Affine(y_norm.loc[b : b + 1, i : i + 1], y_norm.scale[b : b + 1, i : i + 1])
            one.x_norm, one.y_norm = xn1, yn1
            X1, Y1 = data["X"][b : b + 1, i : i + 1], data["Y"][b : b + 1, i : i + 1]
            tx = xn1(X1).unsqueeze(-3).expand(1, 1, d, m, p)
            ty = yn1(Y1).movedim(-1, -2)
            with torch.no_grad():
                one.set_data(tx, ty)
            m1, s1 = cache(one, tx, ty).mean_std(data["Xt"][b : b + 1, i : i + 1])
            torch.testing.assert_close(m1[0, 0], mean[b, i], rtol=1e-10, atol=1e-10)
            torch.testing.assert_close(s1[0, 0], std[b, i], rtol=1e-10, atol=1e-10)
