"""Test cases shared by the GP tests: kernel factories by name, hyperparameter perturbation."""

from __future__ import annotations

import functools

import gpytorch
import torch

from flockgp.gp import kernels as K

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
