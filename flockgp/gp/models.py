"""The base of the three GP kinds: each builds its gpytorch model and likelihood, fits its
hyperparameters by its objective, and produces a :class:`CachedPosterior`.

- :class:`flockgp.gp.exact.Exact`: the exact GP of eq. (9), fitted by the exact marginal
  likelihood;
- :class:`flockgp.gp.sparse.SGPR` and :class:`flockgp.gp.sparse.SVGP`: inducing-point GPs.

One GP per (agent, batch member, output): the batch ``gp_shape`` is (n, B, d). Data are given
raw and normalized here (inputs per agent and column, targets per agent and output).

Fits and caches run in chunks of agents (:mod:`flockgp.gp.chunks`).
"""

from __future__ import annotations

import math
import time
import warnings
from enum import Enum
from typing import ClassVar

import gpytorch
import torch
from linear_operator.utils.errors import NanError, NotPSDError
from torch import Tensor

from flockgp.errors import NumericalError, check_choice
from flockgp.gp.chunks import ChunkedFits
from flockgp.gp.fit import FitOptions, minimize
from flockgp.gp.kernels import make_kernel
from flockgp.gp.loo import LeaveOneOut
from flockgp.gp.normalize import Affine
from flockgp.gp.posterior import CachedPosterior

__all__ = ["GPModel", "ModelKind", "make_model"]


class ModelKind(str, Enum):
    exact = "exact"
    sgpr = "sgpr"
    svgp = "svgp"


class GPModel(ChunkedFits, LeaveOneOut):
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
        self.dtype = dtype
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

    def objective(self, tx: Tensor, ty: Tensor) -> Tensor:  # pragma: no cover - interface
        """The negative objective of each GP (*gp_shape,), per (valid) data point."""
        raise NotImplementedError

    def loss(self, tx: Tensor, ty: Tensor) -> Tensor:
        """The sum of the GPs' negative objectives (each GP's gradient is its own)."""
        return self.objective(tx, ty).sum()

    #: the matrices that a fit holds at its peak, in (m, m) (exact) or (M, m + M) (sparse)
    #: matrices per GP: those of the kernel evaluations and of the objective that autograd
    #: keeps for the backward pass, and the backward pass's own (measured, the peak resident
    #: memory of one evaluation and backward pass of 9,000 GPs: about 7 for the exact GP, 9
    #: for SGPR and SVGP)
    fit_matrices: ClassVar[int] = 12

    def fit_bytes(self, m: int) -> int:
        """Bytes that fitting one agent's B x d GPs to m points holds at most (estimated)."""
        size = torch.finfo(self.dtype).bits // 8
        per_gp = self.fit_matrices * self._matrix_entries(m) + 4 * m * (self.input_dim + 1)
        return size * per_gp * math.prod(self.gp_shape[1:])

    def _matrix_entries(self, m: int) -> int:
        """Entries of one of the fit's matrices per GP: m x m (exact GP)."""
        return m * m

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
    def condition(
        self, X: Tensor, Y: Tensor, hyper: bool = True, mask: Tensor | None = None
    ) -> None:
        """Switch to the data set X (*batch, m, p), Y (*batch, m, d) (raw units). With
        ``hyper`` (always at the first fit, and for kinds that must), refit the normalization
        and the hyperparameters, warm-started; else only recompute the posterior. ``mask``
        (*batch, m): the valid slots of ragged data sets (:class:`flockgp.gp.data.Variance`);
        every kind then equals itself on the valid points alone (normalization included).

        Runs outside inference mode (the loop runs inside it), so that the fit has autograd
        and the cache is made of normal tensors."""
        with torch.inference_mode(False):
            X, Y = X.clone(), Y.clone()
            if mask is not None:
                mask = None if bool(mask.all()) else mask.clone()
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
                self.x_norm, self.y_norm = Affine.fit(X, mask=mask), Affine.fit(Y, mask=mask)
            if mask is not None:  # masked slots at the inputs' mean (0 in normalized units):
                # far-off values would cost the valid distances precision
                X = torch.where(mask.unsqueeze(-1), X, self.x_norm.loc.unsqueeze(-2))
                Y = torch.where(mask.unsqueeze(-1), Y, self.y_norm.loc.unsqueeze(-2))
            tx = self.x_norm(X).unsqueeze(-3).expand(*self.gp_shape, m, self.input_dim)
            tx = tx.contiguous()
            ty = self.y_norm(Y).movedim(-1, -2).contiguous()  # 0 at masked slots
            #: the valid slots (*batch, d, m) as 0/1, or None (every slot valid)
            self.mask = None
            if mask is not None:
                self.mask = mask.to(ty.dtype).unsqueeze(-2).expand(ty.shape).contiguous()
                ty = ty * self.mask
            if first:
                rel = (self.noise_std / self.y_norm.scale).square().clamp(1e-3, 0.5)
                self.likelihood.noise = rel.unsqueeze(-1)
            self._tx = tx
            self.set_data(tx, ty)
            if hyper and self.fit_members:
                self._fit_shared(X, Y, mask)
            elif hyper:
                opts = self.fit_options
                self._fit(tx, ty, opts.iters if first else opts.warm_iters)
            # the last posterior's caches go before the new ones are made (a 10,000-agent
            # SGPR's are about 0.8 GB)
            self.posterior = CachedPosterior.prior(
                self.kernel, self.x_norm, self.gp_shape, self.input_dim
            )
            with torch.no_grad():
                self.posterior = self.cache(tx, ty)
            self._loo = None

    mask: Tensor | None = None
    _loo: Tensor | None = None
    _tx: Tensor | None = None

    def _fit_shared(self, X: Tensor, Y: Tensor, mask: Tensor | None = None) -> None:
        """Fit members 0..K-1 (a model of batch (n, K, d) on their data, with its own warm
        starts); member b takes the kernel and noise hyperparameters of member b mod K, in its
        own normalized units."""
        k = self.fit_members
        if self._members is None:
            shape = (self.gp_shape[0], k, *self.gp_shape[2:])
            self._members = type(self)(gp_shape=shape, **self._args)
        sub = self._members
        sub.condition(X[:, :k], Y[:, :k], hyper=True, mask=None if mask is None else mask[:, :k])
        which = torch.arange(self.gp_shape[1], device=self.device) % k
        with torch.no_grad():
            for mine, theirs in ((self.kernel, sub.kernel), (self.likelihood, sub.likelihood)):
                for a, b in zip(mine.parameters(), theirs.parameters(), strict=True):
                    a.copy_(b[:, which])
        self.fit_times.append(sub.fit_times[-1])
        self.fit_at.append(X.shape[-2])

    def _fit(self, tx: Tensor, ty: Tensor, iters: int) -> None:
        """Fit the hyperparameters, chunk by chunk of agents (:meth:`chunks`), each chunk
        warm-started from this model's parameters and written back into them."""
        m = tx.shape[-2]
        chunks = self.chunks(m)
        seed = self.seed + len(self.fit_times)
        start = time.perf_counter()
        try:
            for sl in chunks:
                if len(chunks) == 1:
                    self._fit_here(tx, ty, iters, seed)
                    continue
                sub = self._chunk(sl, tx[sl], ty[sl], state=True)
                sub._fit_here(tx[sl], ty[sl], iters, seed)
                self._take(sub, sl)
        except (torch.linalg.LinAlgError, NotPSDError, NanError) as exc:
            raise NumericalError(f"GP hyperparameter fit failed at m = {m}: {exc}") from exc
        bad = [p for p in self.trainable() if not bool(torch.isfinite(p).all())]
        if bad:
            raise NumericalError(f"GP hyperparameter fit failed at m = {m}: non-finite values")
        self.fit_times.append(time.perf_counter() - start)
        self.fit_at.append(m)

    def _fit_here(self, tx: Tensor, ty: Tensor, iters: int, seed: int) -> None:
        """Fit this model's GPs, all at once."""
        self.module.train()
        self.likelihood.train()
        devices = [self.device] if self.device.type == "cuda" else []
        params = self.trainable()
        nb = len(self.gp_shape)
        batched = all(tuple(p.shape[:nb]) == tuple(self.gp_shape) for p in params)
        try:
            with torch.random.fork_rng(devices=devices), torch.enable_grad():
                torch.manual_seed(seed)
                if batched:  # one objective per GP (L-BFGS runs per GP)
                    objective, shape = (lambda: self.objective(tx, ty)), tuple(self.gp_shape)
                else:  # pragma: no cover - a kernel with parameters shared over the batch
                    objective, shape = (lambda: self.loss(tx, ty)), ()
                minimize(params, objective, self.fit_options, iters, shape)
        finally:
            self.module.eval()
            self.likelihood.eval()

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
