"""The base of the three GP kinds: each builds its gpytorch model and likelihood, fits its
hyperparameters by its objective, and produces a :class:`CachedPosterior`.

- :class:`flockgp.gp.exact.Exact`: the exact GP of eq. (9), fitted by the exact marginal
  likelihood;
- :class:`flockgp.gp.sparse.SGPR` and :class:`flockgp.gp.sparse.SVGP`: inducing-point GPs.

One GP per (agent, batch member, output): the batch ``gp_shape`` is (n, B, d). Data are given
raw and normalized here (inputs per agent and column, targets per agent and output).
"""

from __future__ import annotations

import warnings
from enum import Enum
from typing import ClassVar

import gpytorch
import torch
from linear_operator.utils.errors import NotPSDError
from torch import Tensor

from flockgp.errors import NumericalError, check_choice
from flockgp.gp.fit import FitOptions, minimize
from flockgp.gp.kernels import make_kernel
from flockgp.gp.normalize import Affine
from flockgp.gp.posterior import CachedPosterior

__all__ = ["GPModel", "ModelKind", "make_model"]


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
        fit_members: K; fit the hyperparameters of batch members 0..K-1 only (each its own,
        exactly as without K) and give member b those of member b mod K. None: every member
        its own fit. The members of a batch are scenarios of one flock, with the same unknown
        forces, so a fit's cost need not grow with the batch.
    """

    kind: ClassVar[ModelKind]
    #: the kinds, filled as their modules (:mod:`flockgp.gp.exact`, :mod:`flockgp.gp.sparse`,
    #: both imported by :mod:`flockgp.gp`) define them
    kinds: ClassVar[dict[ModelKind, type[GPModel]]] = {}
    #: whether every data switch refits (the sparse kinds' inducing points move with the data)
    refit_every_switch: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        GPModel.kinds[cls.kind] = cls

    def __init__(
        self, kernel, *, gp_shape, input_dim, noise_std, fit: FitOptions, inducing=50,
        jitter=1e-8, seed=0, dtype=torch.float64, device=None, fit_members=None,
    ):  # fmt: skip
        z = dict(dtype=dtype, device=device)
        self._args = dict(kernel=kernel, input_dim=input_dim, noise_std=noise_std, fit=fit,
                          inducing=inducing, jitter=jitter, seed=seed, **z)  # fmt: skip
        self.fit_members = fit_members if fit_members and fit_members < gp_shape[1] else None
        self._members: GPModel | None = None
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
            if hyper and self.fit_members:
                self._fit_shared(X, Y)
            elif hyper:
                opts = self.fit_options
                self._fit(tx, ty, opts.iters if first else opts.warm_iters)
            with torch.no_grad():
                self.posterior = self.cache(tx, ty)

    def _fit_shared(self, X: Tensor, Y: Tensor) -> None:
        """Fit members 0..K-1 (a model of batch (n, K, d) on their data, with its own warm
        starts); member b takes the kernel and noise hyperparameters of member b mod K, in its
        own normalized units."""
        k = self.fit_members
        if self._members is None:
            shape = (self.gp_shape[0], k, *self.gp_shape[2:])
            self._members = type(self)(gp_shape=shape, **self._args)
        sub = self._members
        sub.condition(X[:, :k], Y[:, :k], hyper=True)
        which = torch.arange(self.gp_shape[1], device=self.device) % k
        with torch.no_grad():
            for mine, theirs in ((self.kernel, sub.kernel), (self.likelihood, sub.likelihood)):
                for a, b in zip(mine.parameters(), theirs.parameters(), strict=True):
                    a.copy_(b[:, which])
        self.fit_times.append(sub.fit_times[-1])
        self.fit_at.append(X.shape[-2])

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


def make_model(kind, kernel, **kwargs) -> GPModel:
    """The GP model of ``kind`` ("exact", "sgpr", "svgp"); kwargs as for :class:`GPModel`."""
    return GPModel.kinds[check_choice("model", kind, ModelKind)](kernel, **kwargs)
