"""The inducing-point GP kinds, M points per GP:

- :class:`SGPR`: Titsias' collapsed bound (gpytorch's prediction, with the FITC-style diagonal
  correction Lambda = s^2 + diag(K_ff - Q_ff) when ``gpytorch.settings.sgpr_diagonal_correction``
  is on, the default);
- :class:`SVGP`: a whitened variational GP fitted by the ELBO, with q(u) at its closed-form
  optimum (:func:`flockgp.gp.modules.set_optimal_variational`).

Both move their inducing points with the data, so every switch refits.

Ragged data (a validity mask, :class:`flockgp.gp.data.Variance`): the masked data points carry
no information (zero rows of K_fu, zero targets), and a GP with c valid points below M keeps
only min(M, c) of its inducing points (the others are decoupled by an identity block of K_uu,
:func:`flockgp.gp.modules.masked_kernels`), so each kind equals itself on the valid points
alone. SGPR's collapsed bound is always computed here (:func:`collapsed_bound`, equal to
gpytorch's and cheaper), over the valid points where masked (the masked trace entries zeroed,
and the log-determinant of the masked noise block, n_masked log s^2, taken out); SVGP's ELBO
is computed here with ragged data, its likelihood sum weighted by the mask. Both are divided
by the number of valid points, as gpytorch divides by m.
"""

from __future__ import annotations

import math

import gpytorch
import torch
from linear_operator import to_dense
from linear_operator.utils.cholesky import psd_safe_cholesky
from torch import Tensor

from flockgp.gp.kernel_eval import freeze
from flockgp.gp.models import GPModel, ModelKind
from flockgp.gp.modules import (
    SGPRModule,
    SVGPModule,
    initial_inducing,
    masked_inducing,
    masked_kernels,
    set_optimal_variational,
)
from flockgp.gp.posterior import CachedPosterior, robust_cholesky, triangular_inverse

__all__ = ["SGPR", "SVGP", "collapsed_bound", "masked_elbo"]


def collapsed_bound(kernel, noise: Tensor, z: Tensor, x: Tensor, y: Tensor, v, w) -> Tensor:
    """Titsias' collapsed bound per valid point, (*batch,): [log N(y | 0, Q + s^2 I)
    - tr(K - Q) / (2 s^2)] / c over the c valid points (mask w (*batch, m), y 0 where masked;
    None: all m valid), with Q = K_fu K_uu^-1 K_uf from the valid inducing points (mask v
    (*batch, M); None: all); by the matrix determinant lemma and Woodbury's identity,
    O(m M^2). noise: s^2 (*batch, 1). The value gpytorch's ExactMarginalLogLikelihood gives an
    InducingPointKernel model (tested), with about a third fewer passes over the (M, m)
    matrices, which bound a large flock's fit."""
    kuu, kuf = masked_kernels(kernel, z, x, v, w)
    chol = psd_safe_cholesky(kuu)
    a = torch.linalg.solve_triangular(chol, kuf, upper=False)  # (*, M, m): Q = A^T A
    eye = torch.eye(a.shape[-2], dtype=a.dtype, device=a.device)
    lb = psd_safe_cholesky(eye + (a @ a.mT) / noise.unsqueeze(-1))
    c = torch.linalg.solve_triangular(lb, (a @ y.unsqueeze(-1)), upper=False).squeeze(-1)
    count = w.sum(-1) if w is not None else y.new_full(y.shape[:-1], float(y.shape[-1]))
    quad = (y.square().sum(-1) - c.square().sum(-1) / noise.squeeze(-1)) / noise.squeeze(-1)
    logdet = 2.0 * lb.diagonal(dim1=-2, dim2=-1).log().sum(-1) + count * noise.squeeze(-1).log()
    kff = to_dense(kernel(x, x, diag=True))
    resid = kff - a.square().sum(-2)
    trace = (resid if w is None else resid * w).sum(-1) / noise.squeeze(-1)
    value = -0.5 * (quad + logdet + count * math.log(2 * math.pi)) - 0.5 * trace
    return value / count.clamp_min(1.0)


def masked_elbo(module: SVGPModule, kernel, noise: Tensor, x: Tensor, y: Tensor, v, w) -> Tensor:
    """gpytorch's VariationalELBO (whitened, Gaussian likelihood) with the likelihood sum over
    the valid points w (*batch, m) only, per valid point: [sum_i w_i E_q log N(y_i | f_i, s^2)
    - KL(q(v) || N(0, I))] / c. noise: s^2 (*batch, 1)."""
    strat = module.variational_strategy
    jit = float(strat.jitter_val)
    kuu, kuf = masked_kernels(kernel, strat.inducing_points, x, v, w)
    eye = torch.eye(kuu.shape[-1], dtype=kuu.dtype, device=kuu.device)
    chol = psd_safe_cholesky(kuu + jit * eye)
    a = torch.linalg.solve_triangular(chol, kuf, upper=False)
    dist = strat._variational_distribution
    mu, s_l = dist.variational_mean, dist.chol_variational_covar.tril()
    mean = (a.mT @ mu.unsqueeze(-1)).squeeze(-1)
    kff = to_dense(kernel(x, x, diag=True))
    var = kff + jit - a.square().sum(-2) + (s_l.mT @ a).square().sum(-2)
    s2 = noise  # (*, 1)
    ell = -0.5 * (((y - mean).square() + var) / s2 + s2.log() + math.log(2 * math.pi))
    logdet_s = 2.0 * s_l.diagonal(dim1=-2, dim2=-1).abs().log().sum(-1)
    kl = 0.5 * (s_l.square().sum((-2, -1)) + mu.square().sum(-1) - mu.shape[-1] - logdet_s)
    count = w.sum(-1).clamp_min(1.0)
    return ((ell * w).sum(-1) - kl) / count


class SGPR(GPModel):
    kind = ModelKind.sgpr
    refit_every_switch = True
    #: the valid inducing points (*batch, d, M) as 0/1 with ragged data, else None
    inducing_mask: Tensor | None = None

    def set_data(self, tx, ty):
        if self.mask is None:
            z, self.inducing_mask = initial_inducing(tx, self.inducing), None
        else:
            z, self.inducing_mask = masked_inducing(tx, self.inducing, self.mask)
        self.module = SGPRModule(tx, ty, self.likelihood, self.kernel, z)

    def objective(self, tx, ty):
        z = self.module.covar_module.inducing_points
        v, w = self.inducing_mask, self.mask
        return -collapsed_bound(self.kernel, self.likelihood.noise, z, tx, ty, v, w)

    def inducing_points(self):
        return self.module.covar_module.inducing_points if self.module is not None else None

    def cache(self, tx, ty):
        """K_uu = L L^T, A = L^-1 K_uf, P = I + A Lambda^-1 A^T = C C^T:
        w = L^-T P^-1 A Lambda^-1 y, F = L, posterior root C^-1 L^-1 (in chunks of agents,
        :meth:`GPModel.chunks`)."""
        w, chol, root = self._by_chunks(tx, ty, SGPR._factors)
        z = self.module.covar_module.inducing_points.detach()
        frozen = freeze(self.kernel, self.x_norm, z)
        return CachedPosterior(frozen, w, self.y_norm, chol, root, mask=self.inducing_mask)

    def _factors(self, tx, ty) -> tuple[Tensor, Tensor, Tensor]:
        z = self.module.covar_module.inducing_points.detach()
        v = self.inducing_mask
        kuu, kuf = masked_kernels(self.kernel, z, tx, v, self.mask)
        chol = robust_cholesky(kuu, what="K_uu", jitter=self.jitter)
        linv = triangular_inverse(chol)
        a = linv @ kuf  # (*, M, m): Q_ff = A^T A
        del kuf
        lam = self.likelihood.noise.expand(*ty.shape).clone()
        if gpytorch.settings.sgpr_diagonal_correction.on():
            kff = to_dense(self.kernel(tx, tx, diag=True))
            lam = lam + (kff - a.square().sum(-2)).clamp_min(0.0)
        a_l = a / lam.unsqueeze(-2)
        eye = torch.eye(a.shape[-2], dtype=a.dtype, device=a.device)
        c = robust_cholesky(eye + a_l @ a.mT, what="I + A Lambda^-1 A^T", jitter=self.jitter)
        w = linv.mT @ torch.cholesky_solve(a_l @ ty.unsqueeze(-1), c)
        root = torch.linalg.solve_triangular(c, linv, upper=False)
        return w.squeeze(-1), chol, root

    def _matrix_entries(self, m):
        big_m = min(self.inducing, m)
        return big_m * (big_m + m)


class SVGP(GPModel):
    kind = ModelKind.svgp
    refit_every_switch = True
    inducing_mask: Tensor | None = None

    def set_data(self, tx, ty):
        if self.mask is None:
            z, self.inducing_mask = initial_inducing(tx, self.inducing), None
        else:
            z, self.inducing_mask = masked_inducing(tx, self.inducing, self.mask)
        self.module = SVGPModule(z, self.kernel)
        self._optimal(tx, ty)

    def _optimal(self, tx, ty):
        """q(u) at the ELBO's optimum (:func:`set_optimal_variational`), chunk by chunk."""
        chunks = self.chunks(tx.shape[-2])
        if len(chunks) == 1:
            masks = () if self.mask is None else (self.mask, self.inducing_mask)
            set_optimal_variational(self.module, self.likelihood, tx, ty, *masks)
            return
        strat = self.module.variational_strategy
        dist = strat._variational_distribution
        for sl in chunks:
            sub = self._chunk(sl, tx[sl], ty[sl], state=True)
            sub._optimal(tx[sl], ty[sl])
            theirs = sub.module.variational_strategy._variational_distribution
            dist.variational_mean.data[sl] = theirs.variational_mean.data
            dist.chol_variational_covar.data[sl] = theirs.chol_variational_covar.data
        strat.variational_params_initialized.fill_(1)
        strat._clear_cache()

    _matrix_entries = SGPR._matrix_entries

    def trainable(self):
        q = {id(p) for p in self.module.variational_strategy._variational_distribution.parameters()}
        return [p for p in super().trainable() if id(p) not in q]

    def objective(self, tx, ty):
        self._optimal(tx, ty)
        if self.mask is not None:
            noise, v, w = self.likelihood.noise, self.inducing_mask, self.mask
            return -masked_elbo(self.module, self.kernel, noise, tx, ty, v, w)
        elbo = gpytorch.mlls.VariationalELBO(self.likelihood, self.module, num_data=ty.shape[-1])
        return -elbo(self.module(tx), ty)

    def _fit_here(self, tx, ty, iters, seed):
        super()._fit_here(tx, ty, iters, seed)
        self._optimal(tx, ty)

    def inducing_points(self):
        return self.module.variational_strategy.inducing_points if self.module else None

    def cache(self, tx, ty):
        """K_uu + jitter I = L L^T, q(v) = N(m, S_L S_L^T): w = L^-T m, F = L, posterior root
        S_L^T L^-1 (gpytorch's whitened VariationalStrategy in eval mode), in chunks of
        agents (:meth:`GPModel.chunks`)."""
        strat = self.module.variational_strategy
        w, chol, root = self._by_chunks(tx, ty, SVGP._factors)
        frozen = freeze(self.kernel, self.x_norm, strat.inducing_points.detach())
        jit, v = float(strat.jitter_val), self.inducing_mask
        return CachedPosterior(frozen, w, self.y_norm, chol, root, diag_jitter=jit, mask=v)

    def _factors(self, tx, ty) -> tuple[Tensor, Tensor, Tensor]:
        strat = self.module.variational_strategy
        z = strat.inducing_points.detach()
        jit = float(strat.jitter_val)
        v = self.inducing_mask
        kuu = to_dense(self.kernel(z, z))
        if v is not None:
            kuu = kuu * (v.unsqueeze(-1) * v.unsqueeze(-2)) + torch.diag_embed(1.0 - v)
        eye = torch.eye(kuu.shape[-1], dtype=kuu.dtype, device=kuu.device)
        chol = robust_cholesky(kuu + jit * eye, what="K_uu + jitter I", jitter=self.jitter)
        linv = triangular_inverse(chol)
        dist = strat._variational_distribution
        w = (linv.mT @ dist.variational_mean.detach().unsqueeze(-1)).squeeze(-1)
        root = dist.chol_variational_covar.detach().tril().mT @ linv
        return w, chol, root
