"""Hyperparameter fitting by the marginal likelihood.

Exact GP and SGPR maximize ``ExactMarginalLogLikelihood`` (for SGPR it includes the
InducingPointKernel's trace term, i.e. Titsias' collapsed bound); SVGP maximizes
``VariationalELBO``. The loss is ``-mll(out, y).sum()`` over the (B, n, d) batch of independent
GPs. The module is kept between fits (warm start): only the data (and inducing points) change.
"""

from __future__ import annotations

import math
import time

import gpytorch
import torch
from linear_operator import to_dense
from torch import Tensor

from flockgp.errors import FlockConfigError, check_positive
from flockgp.gp.data import check_count

__all__ = ["OPTIMIZERS", "check_optimizer", "fit_hyperparameters", "exact_mll"]

#: Exact GPs with at most this many points per GP use the direct Cholesky objective
#: :func:`exact_mll` (the same value as gpytorch's, without its lazy-tensor overhead).
DIRECT_MLL_MAX_M = 2000

OPTIMIZERS = ("adam", "lbfgs")


def check_optimizer(optimizer: str, iters: int, lr: float) -> tuple[str, int, float]:
    """Validate ``gp.optimizer``, ``gp.iters`` and ``gp.lr``."""
    if optimizer not in OPTIMIZERS:
        raise FlockConfigError("gp.optimizer", optimizer, f"must be one of {list(OPTIMIZERS)}")
    return optimizer, check_count("gp.iters", iters), check_positive("gp.lr", lr)


def _params(*modules: torch.nn.Module) -> list[torch.nn.Parameter]:
    seen: dict[int, torch.nn.Parameter] = {}
    for mod in modules:
        for p in mod.parameters():
            if p.requires_grad:
                seen.setdefault(id(p), p)
    return list(seen.values())


def exact_mll(model, likelihood, train_x: Tensor, train_y: Tensor) -> Tensor:
    """log p(y | X, theta) / m of a zero-mean exact GP, batched: the value of gpytorch's
    ``ExactMarginalLogLikelihood`` (without priors), computed with one batched Cholesky.

    log p(y) = -1/2 y^T (K + s^2 I)^-1 y - sum log diag(chol(K + s^2 I)) - m/2 log(2 pi).
    Returns shape (B, n, d); the kernel is evaluated through ``forward`` on plain tensors.
    """
    m = train_y.shape[-1]
    K = to_dense(model.covar_module.forward(train_x, train_x))  # sums/products are operators
    noise = likelihood.noise.unsqueeze(-1)  # (..., 1, 1)
    eye = torch.eye(m, dtype=K.dtype, device=K.device)
    L = torch.linalg.cholesky(K + noise * eye)
    alpha = torch.cholesky_solve(train_y.unsqueeze(-1), L).squeeze(-1)
    quad = (train_y * alpha).sum(-1)
    logdet = 2.0 * torch.diagonal(L, dim1=-2, dim2=-1).log().sum(-1)
    return -0.5 * (quad + logdet + m * math.log(2 * math.pi)) / m


def fit_hyperparameters(
    model: gpytorch.models.GP,
    likelihood: gpytorch.likelihoods.GaussianLikelihood,
    train_x: Tensor,
    train_y: Tensor,
    *,
    optimizer: str = "adam",
    iters: int = 100,
    lr: float = 0.05,
    optimal_variational: bool = True,
) -> float:
    """Fit the hyperparameters of ``model`` (and ``likelihood``) to (train_x, train_y).

    train_x (B, n, d, m, p), train_y (B, n, d, m), both normalized. ``"adam"`` takes ``iters``
    steps of size ``lr``; ``"lbfgs"`` runs one L-BFGS call with ``max_iter=iters``, initial step
    ``lr`` and a strong-Wolfe line search. Leaves model and likelihood in eval mode and returns
    the wall time in seconds.

    For SVGP with ``optimal_variational`` (the default), the variational distribution is not
    stepped by the optimizer: before every evaluation it is set to the ELBO's closed-form
    optimum for the current hyperparameters (:func:`set_optimal_variational`, the natural-
    gradient step of size 1 for a Gaussian likelihood), and the optimizer moves the kernel,
    likelihood and inducing locations along the ELBO's gradient at that optimum.
    """
    optimizer, iters, lr = check_optimizer(optimizer, iters, lr)
    start = time.perf_counter()
    model.train()
    likelihood.train()
    step_q = None
    if isinstance(model, gpytorch.models.ApproximateGP):
        mll = gpytorch.mlls.VariationalELBO(likelihood, model, num_data=train_y.shape[-1])
        inputs = (train_x,)
        if optimal_variational:
            from flockgp.gp.sparse import set_optimal_variational

            def step_q() -> None:
                set_optimal_variational(model, likelihood, train_x, train_y)

            q_dist = model.variational_strategy._variational_distribution
            skip = {id(p) for p in q_dist.parameters()}
    else:
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
        inputs = tuple(model.train_inputs)
    direct = (
        type(model).__name__ == "ExactGPModel"
        and train_y.shape[-1] <= DIRECT_MLL_MAX_M
        and not any(True for _ in model.named_priors())
    )
    params = _params(model, likelihood)
    if step_q is not None:
        params = [p for p in params if id(p) not in skip]

    def closure() -> Tensor:
        if step_q is not None:
            step_q()
        opt.zero_grad(set_to_none=True)
        if direct:
            loss = -exact_mll(model, likelihood, inputs[0], train_y).sum()
        else:
            loss = -mll(model(*inputs), train_y).sum()
        loss.backward()
        return loss

    if optimizer == "adam":
        opt = torch.optim.Adam(params, lr=lr)
        for _ in range(iters):
            opt.step(closure)
    else:
        opt = torch.optim.LBFGS(params, lr=lr, max_iter=iters, line_search_fn="strong_wolfe")
        opt.step(closure)
    if step_q is not None:
        step_q()
    model.eval()
    likelihood.eval()
    return time.perf_counter() - start
