"""The inducing-point GP kinds, M points per GP:

- :class:`SGPR`: Titsias' collapsed bound (gpytorch's prediction, with the FITC-style diagonal
  correction Lambda = s^2 + diag(K_ff - Q_ff) when ``gpytorch.settings.sgpr_diagonal_correction``
  is on, the default);
- :class:`SVGP`: a whitened variational GP fitted by the ELBO, with q(u) at its closed-form
  optimum (:func:`flockgp.gp.modules.set_optimal_variational`).

Both move their inducing points with the data, so every switch refits.
"""

from __future__ import annotations

import gpytorch
import torch
from linear_operator import to_dense

from flockgp.gp.kernel_eval import freeze
from flockgp.gp.models import GPModel, ModelKind
from flockgp.gp.modules import SGPRModule, SVGPModule, initial_inducing, set_optimal_variational
from flockgp.gp.posterior import CachedPosterior, robust_cholesky, triangular_inverse

__all__ = ["SGPR", "SVGP"]


class SGPR(GPModel):
    kind = ModelKind.sgpr
    refit_every_switch = True

    def set_data(self, tx, ty):
        z = initial_inducing(tx, self.inducing)
        self.module = SGPRModule(tx, ty, self.likelihood, self.kernel, z)

    def loss(self, tx, ty):
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(self.likelihood, self.module)
        return -mll(self.module(tx), ty).sum()

    def inducing_points(self):
        return self.module.covar_module.inducing_points if self.module is not None else None

    def cache(self, tx, ty):
        """K_uu = L L^T, A = L^-1 K_uf, P = I + A Lambda^-1 A^T = C C^T:
        w = L^-T P^-1 A Lambda^-1 y, F = L, posterior root C^-1 L^-1."""
        z = self.module.covar_module.inducing_points.detach()
        chol = robust_cholesky(to_dense(self.kernel(z, z)), what="K_uu", jitter=self.jitter)
        linv = triangular_inverse(chol)
        a = linv @ to_dense(self.kernel(z, tx))  # (*, M, m): Q_ff = A^T A
        lam = self.likelihood.noise.expand(*ty.shape).clone()
        if gpytorch.settings.sgpr_diagonal_correction.on():
            kff = to_dense(self.kernel(tx, tx, diag=True))
            lam = lam + (kff - a.square().sum(-2)).clamp_min(0.0)
        a_l = a / lam.unsqueeze(-2)
        eye = torch.eye(a.shape[-2], dtype=a.dtype, device=a.device)
        c = robust_cholesky(eye + a_l @ a.mT, what="I + A Lambda^-1 A^T", jitter=self.jitter)
        w = linv.mT @ torch.cholesky_solve(a_l @ ty.unsqueeze(-1), c)
        root = torch.linalg.solve_triangular(c, linv, upper=False)
        frozen = freeze(self.kernel, self.x_norm, z)
        return CachedPosterior(frozen, w.squeeze(-1), self.y_norm, chol, root)


class SVGP(GPModel):
    kind = ModelKind.svgp
    refit_every_switch = True

    def set_data(self, tx, ty):
        self.module = SVGPModule(initial_inducing(tx, self.inducing), self.kernel)
        set_optimal_variational(self.module, self.likelihood, tx, ty)

    def trainable(self):
        q = {id(p) for p in self.module.variational_strategy._variational_distribution.parameters()}
        return [p for p in super().trainable() if id(p) not in q]

    def loss(self, tx, ty):
        set_optimal_variational(self.module, self.likelihood, tx, ty)
        elbo = gpytorch.mlls.VariationalELBO(self.likelihood, self.module, num_data=ty.shape[-1])
        return -elbo(self.module(tx), ty).sum()

    def _fit(self, tx, ty, iters):
        super()._fit(tx, ty, iters)
        set_optimal_variational(self.module, self.likelihood, tx, ty)

    def inducing_points(self):
        return self.module.variational_strategy.inducing_points if self.module else None

    def cache(self, tx, ty):
        """K_uu + jitter I = L L^T, q(v) = N(m, S_L S_L^T): w = L^-T m, F = L, posterior root
        S_L^T L^-1 (gpytorch's whitened VariationalStrategy in eval mode)."""
        strat = self.module.variational_strategy
        z = strat.inducing_points.detach()
        jit = float(strat.jitter_val)
        kuu = to_dense(self.kernel(z, z))
        eye = torch.eye(kuu.shape[-1], dtype=kuu.dtype, device=kuu.device)
        chol = robust_cholesky(kuu + jit * eye, what="K_uu + jitter I", jitter=self.jitter)
        linv = triangular_inverse(chol)
        dist = strat._variational_distribution
        w = (linv.mT @ dist.variational_mean.detach().unsqueeze(-1)).squeeze(-1)
        root = dist.chol_variational_covar.detach().tril().mT @ linv
        frozen = freeze(self.kernel, self.x_norm, z)
        return CachedPosterior(frozen, w, self.y_norm, chol, root, diag_jitter=jit)
