"""Hyperparameter fitting by the marginal likelihood: the optimizer loop and the direct exact
objective. Each GP kind (:mod:`flockgp.gp.models`) supplies its own loss, a sum over the
(n, B, d) batch of independent GPs, and the parameters it moves.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import Enum

import torch
from linear_operator import to_dense
from torch import Tensor

from flockgp.errors import check_choice, check_count, check_positive

__all__ = ["FitOptions", "Optimizer", "exact_mll", "minimize"]


class Optimizer(str, Enum):
    adam = "adam"
    lbfgs = "lbfgs"


@dataclass
class FitOptions:
    """``optimizer`` (adam: ``iters`` steps of size ``lr``; lbfgs: one call with
    ``max_iter=iters``, initial step ``lr``, strong-Wolfe line search) and ``warm_iters``, the
    iterations of later fits, warm-started from the last hyperparameters."""

    optimizer: Optimizer = Optimizer.adam
    iters: int = 100
    lr: float = 0.05
    warm_iters: int | None = 20

    def __post_init__(self):
        self.optimizer = check_choice("optimizer", self.optimizer, Optimizer)
        self.iters = check_count("iters", self.iters)
        self.lr = check_positive("lr", self.lr)
        self.warm_iters = (
            self.iters if self.warm_iters is None else check_count("warm_iters", self.warm_iters)
        )


def minimize(
    params: Iterable[torch.nn.Parameter],
    loss: Callable[[], Tensor],
    options: FitOptions,
    iters: int,
) -> float:
    """Minimize ``loss()`` over ``params`` for ``iters`` iterations; returns the wall time."""
    start = time.perf_counter()
    params = list(params)

    def closure() -> Tensor:
        opt.zero_grad(set_to_none=True)
        value = loss()
        value.backward()
        return value

    if options.optimizer is Optimizer.adam:
        opt = torch.optim.Adam(params, lr=options.lr)
        for _ in range(iters):
            opt.step(closure)
    else:
        opt = torch.optim.LBFGS(
            params, lr=options.lr, max_iter=iters, line_search_fn="strong_wolfe"
        )
        opt.step(closure)
    return time.perf_counter() - start


class _GaussianLogLik(torch.autograd.Function):
    """log N(y; 0, A) / m for a batch of SPD matrices A (*, m, m) and targets y (*, m), with
    the analytic gradient dA = (alpha alpha^T - A^-1) / (2m), alpha = A^-1 y (the gradient
    of Rasmussen and Williams, eq. 5.9): one Cholesky inverse instead of autograd through the
    factorization, about 3x fewer operations in the backward pass."""

    @staticmethod
    def forward(ctx, a: Tensor, y: Tensor) -> Tensor:
        m = y.shape[-1]
        chol = torch.linalg.cholesky(a)
        alpha = torch.cholesky_solve(y.unsqueeze(-1), chol)
        quad = (y.unsqueeze(-1) * alpha).sum((-2, -1))
        logdet = 2.0 * torch.diagonal(chol, dim1=-2, dim2=-1).log().sum(-1)
        ctx.save_for_backward(chol, alpha)
        return -0.5 * (quad + logdet + m * math.log(2 * math.pi)) / m

    @staticmethod
    def backward(ctx, grad: Tensor):
        chol, alpha = ctx.saved_tensors
        g = grad[..., None, None] / chol.shape[-1]
        da = None
        if ctx.needs_input_grad[0]:
            da = (alpha @ alpha.mT - torch.cholesky_inverse(chol)).mul_(0.5 * g)
        dy = -(alpha * g).squeeze(-1) if ctx.needs_input_grad[1] else None
        return da, dy


def exact_mll(covar_module, likelihood, train_x: Tensor, train_y: Tensor) -> Tensor:
    """log p(y | X, theta) / m of a batch of zero-mean exact GPs: the value of gpytorch's
    ``ExactMarginalLogLikelihood`` (without priors), computed with one batched Cholesky.

    log p(y) = -1/2 y^T (K + s^2 I)^-1 y - sum log diag(chol(K + s^2 I)) - m/2 log(2 pi).
    train_x (*batch, m, p), train_y (*batch, m); returns (*batch,). The kernel is evaluated
    through ``forward`` on plain tensors (sums and products densified).
    """
    m = train_y.shape[-1]
    K = to_dense(covar_module.forward(train_x, train_x))
    noise = likelihood.noise.unsqueeze(-1)  # (..., 1, 1)
    eye = torch.eye(m, dtype=K.dtype, device=K.device)
    return _GaussianLogLik.apply(K + noise * eye, train_y)
