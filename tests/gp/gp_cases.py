"""Test cases shared by the GP tests: kernel factories by name, hyperparameter perturbation,
and GP kinds with fixed hyperparameters conditioned on given data."""

from __future__ import annotations

import functools

import gpytorch
import torch

from flockgp.gp import Affine, FitOptions, GPModel, make_model
from flockgp.gp import kernels as K

DT = torch.float64

#: kernel options exercised everywhere (name -> factory)
KERNELS = {
    "rbf": K.rbf,
    "matern12": functools.partial(K.matern, nu=0.5),
    "matern32": functools.partial(K.matern, nu=1.5),
    "matern52": functools.partial(K.matern, nu=2.5),
    "rq": K.rq,
    "sum": functools.partial(K.sum_, kernels=[K.rbf, functools.partial(K.matern, nu=1.5)]),
    "product": functools.partial(K.product, kernels=[K.rbf, K.rq]),
    # not on the fast path: exercises the kernel.forward fallback
    "periodic": lambda batch_shape, ard_num_dims: gpytorch.kernels.ScaleKernel(
        gpytorch.kernels.PeriodicKernel(batch_shape=batch_shape, ard_num_dims=ard_num_dims),
        batch_shape=batch_shape,
    ),
}


def perturb_hyperparameters(module: torch.nn.Module, gen: torch.Generator, scale: float = 0.4):
    """Give every GP of the batch its own (random, reproducible) hyperparameters."""
    with torch.no_grad():
        for _, param in module.named_parameters():
            param.add_(scale * torch.randn(param.shape, generator=gen, dtype=param.dtype))


def gp_kind(kind: str, factory, gp_shape, input_dim: int, inducing: int = 50) -> GPModel:
    """A GP kind (exact / sgpr / svgp) of batch ``gp_shape`` (*batch, d), float64, on the CPU;
    set its hyperparameters on ``.kernel`` and ``.likelihood`` before :func:`set_data`."""
    return make_model(
        kind,
        factory,
        gp_shape=torch.Size(gp_shape),
        input_dim=input_dim,
        noise_std=1.0,
        fit=FitOptions(),
        inducing=inducing,
        dtype=DT,
    )


def normalized(X: torch.Tensor, Y: torch.Tensor):
    """The normalization maps fitted on raw data X (*batch, m, p), Y (*batch, m, d) and the
    normalized training data tx (*batch, d, m, p), ty (*batch, d, m) of the kinds."""
    x_norm, y_norm = Affine.fit(X), Affine.fit(Y)
    d, (m, p) = Y.shape[-1], X.shape[-2:]
    tx = x_norm(X).unsqueeze(-3).expand(*X.shape[:-2], d, m, p).contiguous()
    ty = y_norm(Y).movedim(-1, -2).contiguous()
    return x_norm, y_norm, tx, ty


def set_data(gpm: GPModel, X: torch.Tensor, Y: torch.Tensor):
    """Give ``gpm`` (hyperparameters already set) the raw data X, Y with its normalization;
    returns the normalized (tx, ty) for :meth:`GPModel.cache`. SVGP: q(u) at its optimum."""
    gpm.x_norm, gpm.y_norm, tx, ty = normalized(X, Y)
    with torch.no_grad():
        gpm.set_data(tx, ty)
    return tx, ty


def cache(gpm: GPModel, tx: torch.Tensor, ty: torch.Tensor):
    """The kind's CachedPosterior of its current state."""
    with torch.no_grad():
        return gpm.cache(tx, ty)
