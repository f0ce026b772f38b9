"""The three GP kinds on one base: each builds its gpytorch model and likelihood, fits its
hyperparameters by its objective, and produces a :class:`CachedPosterior`.

- :class:`Exact`: the exact GP of eq. (9), fitted by the exact marginal likelihood;
- :class:`SGPR`: inducing points with Titsias' collapsed bound (gpytorch's prediction, with the
  FITC-style diagonal correction Lambda = s^2 + diag(K_ff - Q_ff) when
  ``gpytorch.settings.sgpr_diagonal_correction`` is on, the default);
- :class:`SVGP`: a whitened variational GP fitted by the ELBO, with q(u) at its closed-form
  optimum (:func:`flockgp.gp.modules.set_optimal_variational`).

One GP per (agent, batch member, output): the batch ``gp_shape`` is (n, B, d). Data are given
raw and normalized here (inputs per agent and column, targets per agent and output).
"""

from __future__ import annotations

import warnings
from enum import Enum
from typing import ClassVar

import gpytorch
import torch
from linear_operator import to_dense
from linear_operator.utils.errors import NotPSDError
from torch import Tensor

from flockgp.errors import NumericalError, check_choice
from flockgp.gp.fit import FitOptions, exact_mll, minimize
from flockgp.gp.kernel_eval import freeze
from flockgp.gp.kernels import make_kernel
from flockgp.gp.modules import (
    ExactGPModule,
    SGPRModule,
    SVGPModule,
    initial_inducing,
    set_optimal_variational,
)
from flockgp.gp.normalize import Affine
from flockgp.gp.posterior import CachedPosterior, robust_cholesky, triangular_inverse

__all__ = ["SGPR", "SVGP", "Exact", "GPModel", "ModelKind", "make_model"]

#: Exact GPs with at most this many points per GP use the direct Cholesky objective
#: :func:`flockgp.gp.fit.exact_mll` (gpytorch's value, without its lazy-tensor overhead);
#: beyond, gpytorch's ExactMarginalLogLikelihood (which itself switches to CG/Lanczos above
#: its ``max_cholesky_size``, 800).
DIRECT_MLL_MAX_M = 2000


class ModelKind(str, Enum):
    exact = "exact"
    sgpr = "sgpr"
    svgp = "svgp"


class GPModel:
    """A batch of independent GPs of one kind: kernel, likelihood, normalization, the gpytorch
    model of the current data, its fits and its cached posterior.

    Args:
        kernel: a kernel factory (see :mod:`flockgp.gp.kernels`).
        gp_shape: (n, B, d). input_dim: p.
        noise_std: the measurement noise std, the likelihood's starting point.
        fit: optimizer settings. inducing: M (sparse kinds). jitter: first relative jitter
        tried when a Cholesky fails. seed: of the fits' RNG.
    """

    kind: ClassVar[ModelKind]
    #: whether every data switch refits (the sparse kinds' inducing points move with the data)
    refit_every_switch: ClassVar[bool] = False

    def __init__(
        self, kernel, *, gp_shape, input_dim, noise_std, fit: FitOptions, inducing=50,
        jitter=1e-8, seed=0, dtype=torch.float64, device=None,
    ):  # fmt: skip
        z = dict(dtype=dtype, device=device)
        self.gp_shape, self.input_dim = torch.Size(gp_shape), int(input_dim)
        self.kernel = make_kernel(kernel, self.gp_shape, self.input_dim).to(**z)
        self.likelihood = gpytorch.likelihoods.GaussianLikelihood(batch_shape=self.gp_shape).to(**z)
        self.noise_std, self.fit_options, self.inducing = noise_std, fit, inducing
        self.jitter, self.seed, self.device = jitter, seed, torch.device(device or "cpu")
        self.x_norm = Affine.identity((*self.gp_shape[:-1], self.input_dim), **z)
        self.y_norm = Affine.identity(self.gp_shape, **z)
        self.module = None
        self.posterior = CachedPosterior.prior(self.kernel, self.x_norm, self.gp_shape, input_dim)
        self.fit_times: list[float] = []
        self.fit_at: list[int] = []  # data count at each hyperparameter fit

    # ----------------------------------------------------------- what each kind provides
    def set_data(self, tx: Tensor, ty: Tensor) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def loss(self, tx: Tensor, ty: Tensor) -> Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def cache(self, tx: Tensor, ty: Tensor) -> CachedPosterior:  # pragma: no cover
        raise NotImplementedError

    def trainable(self) -> list[torch.nn.Parameter]:
        seen: dict[int, torch.nn.Parameter] = {}
        for mod in (self.module, self.likelihood):
            for p in mod.parameters():
                if p.requires_grad:
                    seen.setdefault(id(p), p)
        return list(seen.values())

    def inducing_points(self) -> Tensor | None:
        return None

    # ----------------------------------------------------------- the switch
    def condition(self, X: Tensor, Y: Tensor, hyper: bool = True) -> None:
        """Switch to the data set X (*batch, m, p), Y (*batch, m, d) (raw units). With
        ``hyper`` (always at the first fit, and for kinds that must), refit the normalization
        and the hyperparameters, warm-started; else only recompute the posterior.

        Runs outside inference mode (the loop runs inside it), so that the fit has autograd
        and the cache is made of normal tensors."""
        with torch.inference_mode(False):
            X, Y = X.clone(), Y.clone()
            m = X.shape[-2]
            if m < 2:
                warnings.warn(f"GP with {m} data point(s): using the prior", RuntimeWarning, 3)
                self.posterior = CachedPosterior.prior(
                    self.kernel, self.x_norm, self.gp_shape, self.input_dim
                )
                return
            first = not self.fit_times
            hyper = hyper or first or self.refit_every_switch
            if hyper:
                self.x_norm, self.y_norm = Affine.fit(X), Affine.fit(Y)
            tx = self.x_norm(X).unsqueeze(-3).expand(*self.gp_shape, m, self.input_dim)
            tx = tx.contiguous()
            ty = self.y_norm(Y).movedim(-1, -2).contiguous()
            if first:
                rel = (self.noise_std / self.y_norm.scale).square().clamp(1e-3, 0.5)
                self.likelihood.noise = rel.unsqueeze(-1)
            self.set_data(tx, ty)
            if hyper:
                opts = self.fit_options
                self._fit(tx, ty, opts.iters if first else opts.warm_iters)
            with torch.no_grad():
                self.posterior = self.cache(tx, ty)

    def _fit(self, tx: Tensor, ty: Tensor, iters: int) -> None:
        self.module.train()
        self.likelihood.train()
        devices = [self.device] if self.device.type == "cuda" else []
        try:
            with torch.random.fork_rng(devices=devices), torch.enable_grad():
                torch.manual_seed(self.seed + len(self.fit_times))
                seconds = minimize(
                    self.trainable(), lambda: self.loss(tx, ty), self.fit_options, iters
                )
        except (torch.linalg.LinAlgError, NotPSDError) as exc:
            raise NumericalError(
                f"GP hyperparameter fit failed at m = {tx.shape[-2]}: {exc}"
            ) from exc
        finally:
            self.module.eval()
            self.likelihood.eval()
        self.fit_times.append(seconds)
        self.fit_at.append(tx.shape[-2])

    # ----------------------------------------------------------- reporting
    def hyperparameters(self) -> dict[str, Tensor]:
        """lengthscale in input units (*batch, d, p); outputscale and noise in target units
        squared (*batch, d); every kernel parameter in normalized units as ``kernel.<name>``;
        and the inducing points of the sparse kinds (normalized inputs)."""
        ys2 = self.y_norm.scale.square()
        out = {"noise": self.likelihood.noise.detach().squeeze(-1) * ys2}
        k = self.kernel
        if isinstance(k, gpytorch.kernels.ScaleKernel):
            out["outputscale"] = k.outputscale.detach() * ys2
            k = k.base_kernel
        if getattr(k, "has_lengthscale", False) and k.active_dims is None:
            out["lengthscale"] = k.lengthscale.detach().squeeze(-2) * self.x_norm.scale.unsqueeze(
                -2
            )
        for name, param, constraint in self.kernel.named_parameters_and_constraints():
            value = constraint.transform(param) if constraint is not None else param
            out["kernel." + name.replace("raw_", "")] = value.detach()
        z = self.inducing_points()
        if z is not None:
            out["inducing_points"] = z.detach()
        return out


class Exact(GPModel):
    kind = ModelKind.exact

    def set_data(self, tx, ty):
        if self.module is None:
            self.module = ExactGPModule(tx, ty, self.likelihood, self.kernel)
        else:
            self.module.set_train_data(tx, ty, strict=False)

    def loss(self, tx, ty):
        if ty.shape[-1] <= DIRECT_MLL_MAX_M and not any(True for _ in self.module.named_priors()):
            return -exact_mll(self.kernel, self.likelihood, tx, ty).sum()
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(self.likelihood, self.module)
        return -mll(self.module(tx), ty).sum()

    def cache(self, tx, ty):
        kxx = to_dense(self.kernel(tx, tx))
        eye = torch.eye(kxx.shape[-1], dtype=kxx.dtype, device=kxx.device)
        chol = robust_cholesky(kxx + self.likelihood.noise.unsqueeze(-1) * eye, jitter=self.jitter)
        w = torch.cholesky_solve(ty.unsqueeze(-1), chol).squeeze(-1)
        return CachedPosterior(freeze(self.kernel, self.x_norm, tx), w, self.y_norm, chol)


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


KINDS: dict[ModelKind, type[GPModel]] = {cls.kind: cls for cls in (Exact, SGPR, SVGP)}


def make_model(kind, kernel, **kwargs) -> GPModel:
    """The GP model of ``kind`` ("exact", "sgpr", "svgp"); kwargs as for :class:`GPModel`."""
    return KINDS[check_choice("model", kind, ModelKind)](kernel, **kwargs)
