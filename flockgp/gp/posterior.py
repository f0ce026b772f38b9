"""Cached GP posterior for the control loop: mu(rho | p, D_m) of eq. (control-law).

After each fit, :class:`CachedPosterior` keeps exactly what prediction needs, as detached
tensors, so that one in-loop evaluation is a frozen kernel-vector product (see
:mod:`flockgp.gp.kernel_eval`) and no gpytorch call:

- exact GP (section sec3): w = (K + s^2 I)^-1 y, var = k** - |L^-1 k*|^2 with L L^T = K + s^2 I;
- SGPR (gpytorch's prediction, FITC-style diagonal Lambda = s^2 + diag(K_ff - Q_ff) when
  ``gpytorch.settings.sgpr_diagonal_correction`` is on, the default):
  K_uu = R^T R, A = R^-T K_uf, P = I + A Lambda^-1 A^T = C C^T,
  w = R^-1 P^-1 A Lambda^-1 y, var = k** - |R^-T k*|^2 + |C^-1 R^-T k*|^2;
- SVGP (whitened): K_uu + jitter I = L L^T, q(v) = N(m, S_L S_L^T),
  w = L^-T m, var = k** + jitter - |L^-1 k*|^2 + |S_L^T L^-1 k*|^2.

All three means are k(x*, Z)^T w; the variance (of the latent force, without measurement noise,
as in Lemma model-error) is computed only by :meth:`CachedPosterior.mean_std`. Inputs are given
raw and outputs returned raw: the normalization maps frozen at the fit are folded in.
"""

from __future__ import annotations

import warnings

import gpytorch
import torch
from linear_operator import to_dense
from torch import Tensor

from flockgp.errors import FlockConfigError
from flockgp.gp.kernel_eval import FrozenKernel, _Scale, freeze
from flockgp.gp.normalize import Affine

__all__ = ["CachedPosterior", "GPCholeskyError", "robust_cholesky"]


class GPCholeskyError(FlockConfigError):
    """Cholesky factorization failed even with the largest jitter (key ``gp.jitter``)."""

    def __init__(self, what: str, index: tuple[int, ...], jitter: float):
        where = ", ".join(f"{n} {i}" for n, i in zip(_index_names(len(index)), index, strict=True))
        super().__init__(
            "gp.jitter",
            jitter,
            f"Cholesky of {what} failed for the GP of {where} even with relative jitter "
            f"{jitter:.0e}; raise gp.noise_std or gp.jitter, lower gp.budget, or check the data "
            "for duplicates and NaN",
        )
        self.index = index


def _index_names(k: int) -> list[str]:
    names = ["agent", "output"]
    lead = [f"batch{i}" if k > 3 else "batch" for i in range(max(k - 2, 0))]
    return (lead + names)[-k:] if k else []


def robust_cholesky(
    a: Tensor,
    *,
    what: str = "K + s^2 I",
    jitter: float = 1e-8,
    max_jitter: float = 1e-2,
    upper: bool = False,
) -> Tensor:
    """Batched Cholesky factor of a; on failure retry the failing GPs only, adding
    jitter * mean(diag) to the diagonal for jitter = jitter, 10 jitter, ... up to max_jitter.

    Raises :class:`GPCholeskyError` naming the first failing GP and the jitter reached.
    """
    factor, info = torch.linalg.cholesky_ex(a, upper=upper)
    bad = (info > 0) | ~torch.isfinite(factor).all(-1).all(-1)
    if not bool(bad.any()):
        return factor
    scale = a.diagonal(dim1=-2, dim2=-1).mean(-1).abs().clamp_min(torch.finfo(a.dtype).tiny)
    eye = torch.eye(a.shape[-1], dtype=a.dtype, device=a.device)
    j = float(jitter)
    while True:
        add = torch.where(bad, j * scale, torch.zeros_like(scale))
        f2, info = torch.linalg.cholesky_ex(a + add[..., None, None] * eye, upper=upper)
        factor = torch.where(bad[..., None, None], f2, factor)
        bad = (info > 0) | ~torch.isfinite(factor).all(-1).all(-1)
        if not bool(bad.any()):
            warnings.warn(
                f"Cholesky of {what} needed relative jitter {j:.0e}", RuntimeWarning, stacklevel=3
            )
            return factor
        if j >= max_jitter * (1 - 1e-9):
            idx = tuple(int(i) for i in torch.nonzero(bad)[0])
            raise GPCholeskyError(what, idx, j)
        j = min(j * 10.0, max_jitter)


def _tri_inv(factor: Tensor, upper: bool) -> Tensor:
    eye = torch.eye(factor.shape[-1], dtype=factor.dtype, device=factor.device)
    return torch.linalg.solve_triangular(factor, eye.expand_as(factor), upper=upper)


class CachedPosterior:
    """Posterior mean / std of a batch of GPs (*batch, d) from frozen caches.

    Build it with :meth:`from_model` (or :meth:`exact`, :meth:`sgpr`, :meth:`svgp`,
    :meth:`prior`). ``mean(x)`` and ``mean_std(x)`` take raw GP inputs x of shape (*batch, p)
    (e.g. (B, n, p)) and return raw outputs of shape (*batch, d).
    """

    def __init__(
        self,
        kernel: FrozenKernel,
        w: Tensor,
        y_norm: Affine,
        a1,
        a2: Tensor | None = None,
        diag_extra: float = 0.0,
        kind: str = "exact",
        num_data: int = 0,
    ):
        self.kind, self.num_data = kind, num_data
        self.kernel = kernel
        self.diag_extra = float(diag_extra)
        self._a1, self.a2 = a1, a2
        self.chol: Tensor | None = None
        self.y_loc, self.y_scale = y_norm.loc, y_norm.scale
        self.y_var = y_norm.scale.square()
        # mean = y_loc + y_scale * k^T w; fold y_scale and a root outputscale into w.
        wm = w * y_norm.scale.unsqueeze(-1)
        if isinstance(kernel, _Scale):
            self._mean_kernel, self._root_s = kernel.child, kernel.s
            wm = wm * kernel.s
        else:
            self._mean_kernel, self._root_s = kernel, None
        self._wm = wm.contiguous()
        self.w = w

    @property
    def a1(self) -> Tensor:
        """The first variance factor; built on first use if it was given as a callable."""
        if callable(self._a1):
            self._a1 = self._a1()
        return self._a1

    # ----------------------------------------------------------------------------- prediction
    def mean(self, x: Tensor) -> Tensor:
        """Posterior mean of the force, (*batch, d), at raw inputs x (*batch, p)."""
        k = self._mean_kernel.cross(x)
        return torch.linalg.vecdot(k, self._wm).add_(self.y_loc)

    def mean_std(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Posterior mean and standard deviation of the latent force, each (*batch, d)."""
        kc = self._mean_kernel.cross(x)
        mean = torch.linalg.vecdot(kc, self._wm).add_(self.y_loc)
        if self._root_s is not None:
            k = kc * self._root_s
            kss = self._mean_kernel.diag(x) * self._root_s.squeeze(-1)
        else:
            k, kss = kc, self.kernel.diag(x)
        kcol = k.unsqueeze(-1)
        if self.chol is not None:  # exact: |L^-1 k|^2 by a triangular solve, half a matmul
            proj = torch.linalg.solve_triangular(self.chol, kcol, upper=False)
        else:
            proj = self.a1 @ kcol
        var = kss + self.diag_extra - proj.squeeze(-1).square().sum(-1)
        if self.a2 is not None:
            var = var + (self.a2 @ kcol).squeeze(-1).square().sum(-1)
        return mean, (var.clamp_min(0.0) * self.y_var).sqrt()

    # ----------------------------------------------------------------------------- builders
    @classmethod
    def prior(cls, kernel, x_norm: Affine, gp_shape, input_dim: int) -> CachedPosterior:
        """The prior: mean 0, std sqrt(k(x, x)) (no data, identity normalization)."""
        ref = x_norm.loc
        z = ref.new_zeros((*gp_shape, 0, input_dim))
        frozen = freeze(kernel, x_norm, z)
        y_norm = Affine.identity(tuple(gp_shape), dtype=ref.dtype, device=ref.device)
        w = ref.new_zeros((*gp_shape, 0))
        return cls(frozen, w, y_norm, ref.new_zeros((*gp_shape, 0, 0)), kind="prior")

    @classmethod
    def from_model(
        cls,
        model,
        likelihood: gpytorch.likelihoods.GaussianLikelihood,
        x_norm: Affine,
        y_norm: Affine,
        train_x: Tensor,
        train_y: Tensor,
        *,
        jitter: float = 1e-8,
    ) -> CachedPosterior:
        """Cache the posterior of a fitted exact / SGPR / SVGP model.

        train_x (*batch, d, m, p) and train_y (*batch, d, m) are the normalized training data.
        With fewer than 2 data points the result is the prior, with a warning.
        """
        from flockgp.gp.sparse import SGPRModel, SVGPModel

        m = train_x.shape[-2]
        if m < 2:
            warnings.warn(
                f"GP posterior with {m} data point(s): using the prior (mean 0)",
                RuntimeWarning,
                stacklevel=2,
            )
            kernel = model.base_covar_module if isinstance(model, SGPRModel) else None
            kernel = kernel or model.covar_module
            return cls.prior(kernel, x_norm, train_y.shape[:-1], train_x.shape[-1])
        with torch.no_grad():
            if isinstance(model, SVGPModel):
                return cls.svgp(model, x_norm, y_norm, jitter=jitter, num_data=m)
            if isinstance(model, SGPRModel):
                return cls.sgpr(model, likelihood, x_norm, y_norm, train_x, train_y, jitter)
            return cls.exact(
                model.covar_module, likelihood, x_norm, y_norm, train_x, train_y, jitter
            )

    @classmethod
    @torch.no_grad()
    def exact(cls, kernel, likelihood, x_norm, y_norm, train_x, train_y, jitter=1e-8):
        """Exact GP cache: L = chol(K + s^2 I), w = L^-T L^-1 y, a1 = L^-1."""
        kxx = to_dense(kernel(train_x, train_x))
        eye = torch.eye(kxx.shape[-1], dtype=kxx.dtype, device=kxx.device)
        kxx = kxx + likelihood.noise.unsqueeze(-1) * eye
        chol = robust_cholesky(kxx, what="K + s^2 I", jitter=jitter)
        w = torch.cholesky_solve(train_y.unsqueeze(-1), chol).squeeze(-1)
        frozen = freeze(kernel, x_norm, train_x)
        post = cls(
            frozen,
            w,
            y_norm,
            lambda: _tri_inv(chol, upper=False),
            kind="exact",
            num_data=train_x.shape[-2],
        )
        post.chol = chol  # a1 = L^-1 is built only if asked for; the variance solves with L
        return post

    @classmethod
    @torch.no_grad()
    def sgpr(cls, model, likelihood, x_norm, y_norm, train_x, train_y, jitter=1e-8):
        """SGPR cache, equal to gpytorch's SGPRPredictionStrategy (see module docstring)."""
        base = model.covar_module.base_kernel
        z = model.covar_module.inducing_points.detach()
        kuu = to_dense(base(z, z))
        r = robust_cholesky(kuu, what="K_uu", jitter=jitter, upper=True)
        rinv = _tri_inv(r, upper=True)
        kfu = to_dense(base(train_x, z))
        a = (kfu @ rinv).mT  # (*, M, m): Q_ff = A^T A
        lam = likelihood.noise.expand(*train_y.shape).clone()
        if gpytorch.settings.sgpr_diagonal_correction.on():
            kff = to_dense(base(train_x, train_x, diag=True))
            lam = lam + (kff - a.square().sum(-2)).clamp_min(0.0)
        a_l = a / lam.unsqueeze(-2)
        eye = torch.eye(a.shape[-2], dtype=a.dtype, device=a.device)
        c = robust_cholesky(eye + a_l @ a.mT, what="I + A Lambda^-1 A^T", jitter=jitter)
        w = rinv @ torch.cholesky_solve(a_l @ train_y.unsqueeze(-1), c)
        a1 = rinv.mT
        a2 = torch.linalg.solve_triangular(c, a1, upper=False)
        frozen = freeze(base, x_norm, z)
        return cls(
            frozen,
            w.squeeze(-1),
            y_norm,
            a1.contiguous(),
            a2,
            kind="sgpr",
            num_data=train_x.shape[-2],
        )

    @classmethod
    @torch.no_grad()
    def svgp(cls, model, x_norm, y_norm, jitter=1e-8, num_data=0):
        """SVGP cache, equal to gpytorch's whitened VariationalStrategy in eval mode."""
        strat = model.variational_strategy
        z = strat.inducing_points.detach()
        jit = float(strat.jitter_val)
        kuu = to_dense(model.covar_module(z, z))
        eye = torch.eye(kuu.shape[-1], dtype=kuu.dtype, device=kuu.device)
        chol = robust_cholesky(kuu + jit * eye, what="K_uu + jitter I", jitter=jitter)
        linv = _tri_inv(chol, upper=False)
        dist = strat._variational_distribution
        mvec = dist.variational_mean.detach()
        s_l = dist.chol_variational_covar.detach().tril()
        w = (linv.mT @ mvec.unsqueeze(-1)).squeeze(-1)
        frozen = freeze(model.covar_module, x_norm, z)
        return cls(
            frozen, w, y_norm, linv, s_l.mT @ linv, diag_extra=jit, kind="svgp", num_data=num_data
        )
