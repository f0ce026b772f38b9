"""GPLearner: the online-learning object that the simulation loop talks to.

It owns one GP per (batch member, agent, output), i.e. a gpytorch batch of shape (B, n, d), the
online data sets D_{i,m(t)} of eq. (for:dataset), the hyperparameter fits and the cached
posterior mu(rho | p, D_m) that enters the learning law, eq. (control-law).

Schedule (Assumption ass:1, finitely many switches): the loop calls :meth:`GPLearner.measure`
every ``sample_every`` s (it adds measurement noise and stores the sample while the budget is
not full) and :meth:`GPLearner.maybe_switch` at every step. A switch (refit + swap of the cached
posterior) happens at ``first_update`` and then every ``update_every`` s, but only if new data
arrived since the last fit. Once the budget is full and fitted once more, no data arrive and no
switch happens again, so m(t) switches at most ``budget - 1`` times.
"""

from __future__ import annotations

import math
import warnings

import gpytorch
import numpy as np
import torch
from torch import Tensor

from flockgp.errors import FlockConfigError, check_positive
from flockgp.gp import kernels as _kernels
from flockgp.gp.data import OnlineDataset, check_count
from flockgp.gp.exact import ExactGPModel, make_kernel
from flockgp.gp.features import gp_inputs, input_dim
from flockgp.gp.fit import check_optimizer, fit_hyperparameters
from flockgp.gp.normalize import Affine
from flockgp.gp.posterior import CachedPosterior
from flockgp.gp.sparse import SGPRModel, SVGPModel, initial_inducing, set_optimal_variational

__all__ = ["MODELS", "GPLearner"]

MODELS = ("exact", "sgpr", "svgp")


def _dtype(dtype) -> torch.dtype:
    if isinstance(dtype, torch.dtype):
        return dtype
    name = str(dtype).removeprefix("torch.")
    value = getattr(torch, name, None)
    if not isinstance(value, torch.dtype) or not value.is_floating_point:
        raise FlockConfigError("sim.dtype", dtype, "must be a floating torch dtype like float64")
    return value


def _nested(t: Tensor | None):
    return None if t is None else t.detach().cpu().tolist()


class GPLearner:
    """Online GP model of the unknown forces f_i (eq. double) for a batch of flocks.

    Args:
        model: ``"exact"``, ``"sgpr"`` (collapsed bound) or ``"svgp"`` (ELBO).
        kernel: a factory ``kernel(batch_shape=..., ard_num_dims=...)``; default
            :func:`flockgp.gp.kernels.rbf`.
        inputs: GP inputs, see :func:`flockgp.gp.features.gp_inputs`.
        budget: most samples per agent. inducing: inducing points M (sparse models).
        noise_std: std of the measurement noise added to y by :meth:`measure`.
        sample_every, update_every, first_update: schedule in seconds (first_update defaults
            to update_every). The loop reads ``sample_every``.
        optimizer, iters, lr: hyperparameter fit (see :func:`fit_hyperparameters`).
        offline: if True, :meth:`measure` and :meth:`maybe_switch` do nothing; call
            :meth:`fit_offline` once.
        jitter: first relative jitter tried when a Cholesky fails. seed: noise and fit RNG.
        batch_shape: (B, n); dim: d; dtype, device: of the state tensors.
    """

    def __init__(
        self,
        model: str = "exact",
        kernel=None,
        inputs: str = "velocity",
        budget: int = 200,
        inducing: int = 50,
        noise_std: float = 1.0,
        sample_every: float = 0.025,
        update_every: float = 0.05,
        first_update: float | None = 0.05,
        refit_growth: float = 2.0,
        optimizer: str = "adam",
        iters: int = 100,
        lr: float = 0.05,
        warm_iters: int | None = 20,
        offline: bool = False,
        jitter: float = 1e-8,
        seed: int = 0,
        *,
        batch_shape,
        dim: int,
        dtype=torch.float64,
        device=None,
    ):
        if model not in MODELS:
            raise FlockConfigError("gp.model", model, f"must be one of {list(MODELS)}")
        self.kind = model
        self.inputs = inputs
        self.dim = check_count("gp.dim", dim)
        self.input_dim = input_dim(inputs, self.dim)
        self.budget = check_count("gp.budget", budget)
        self.inducing = check_count("gp.inducing", inducing)
        self.noise_std = check_positive("gp.noise_std", noise_std)
        self.sample_every = check_positive("gp.sample_every", sample_every)
        self.update_every = check_positive("gp.update_every", update_every)
        if first_update is None:
            self.first_update = self.update_every
        else:
            try:
                self.first_update = float(first_update)
            except (TypeError, ValueError):
                self.first_update = float("nan")
            if not (self.first_update >= 0 and math.isfinite(self.first_update)):
                raise FlockConfigError("gp.first_update", first_update, "must be >= 0 or null")
        self.refit_growth = check_positive("gp.refit_growth", refit_growth)
        if self.refit_growth < 1.0:
            raise FlockConfigError("gp.refit_growth", refit_growth, "must be >= 1")
        self.optimizer, self.iters, self.lr = check_optimizer(optimizer, iters, lr)
        self.warm_iters = (
            self.iters if warm_iters is None else check_count("gp.warm_iters", warm_iters)
        )
        self.offline = bool(offline)
        self.jitter = check_positive("gp.jitter", jitter)
        if self.jitter >= 1e-2:
            raise FlockConfigError("gp.jitter", jitter, "must be below the largest jitter 1e-2")
        self.seed = int(seed)
        self.batch_shape = torch.Size(batch_shape)
        self.dtype, self.device = _dtype(dtype), torch.device(device or "cpu")
        self.gp_shape = torch.Size((*self.batch_shape, self.dim))

        factory = _kernels.rbf if kernel is None else kernel
        self.kernel = make_kernel(factory, self.gp_shape, self.input_dim).to(
            dtype=self.dtype, device=self.device
        )
        self.likelihood = gpytorch.likelihoods.GaussianLikelihood(batch_shape=self.gp_shape).to(
            dtype=self.dtype, device=self.device
        )
        self.data = OnlineDataset(
            self.batch_shape, self.input_dim, self.dim, self.budget, self.dtype, self.device
        )
        self._gen = torch.Generator(device=self.device).manual_seed(self.seed)
        self.x_norm = Affine.identity(
            (*self.batch_shape, self.input_dim), dtype=self.dtype, device=self.device
        )
        self.y_norm = Affine.identity(self.gp_shape, dtype=self.dtype, device=self.device)
        self.gp = None
        self.posterior = CachedPosterior.prior(
            self.kernel, self.x_norm, self.gp_shape, self.input_dim
        )
        self.sample_times: list[float] = []
        self.switch_times: list[float] = []
        self.fit_times: list[float] = []
        self.fit_at: list[int] = []  # data count at each hyperparameter fit
        self._next_update = self.first_update
        self._m_fitted = 0
        self._m_hyper = 0  # data count at the last hyperparameter fit
        self._train: tuple[Tensor, Tensor] | None = None

    # --------------------------------------------------------------------------- loop API
    @property
    def switches(self) -> int:
        """Number of data-set switches (refits) so far."""
        return len(self.switch_times)

    def features(self, q: Tensor, v: Tensor) -> Tensor:
        """GP inputs (B, n, p) of the state."""
        return gp_inputs(q, v, self.inputs)

    def measure(self, t: float, q: Tensor, v: Tensor, y: Tensor) -> bool:
        """Store one noisy sample per agent: y_i = v_i' - f_hat_i - u_i (eq. for:dataset) plus
        ``noise_std`` * N(0, 1). Returns True if stored (False: budget full, NaN, offline)."""
        if self.offline:
            return False
        noise = torch.randn(y.shape, generator=self._gen, dtype=y.dtype, device=y.device)
        stored = self.data.add(gp_inputs(q, v, self.inputs), y + self.noise_std * noise)
        if stored:
            self.sample_times.append(float(t))
        return stored

    def maybe_switch(self, t: float) -> bool:
        """Refit and swap the cached posterior if a switch is due at time t (see module doc)."""
        if self.offline or t < self._next_update - 1e-9 * max(1.0, abs(t)):
            return False
        m = self.data.m
        if m < 2 or m <= self._m_fitted:
            return False
        hyper = self._m_hyper == 0 or m >= self.refit_growth * self._m_hyper or self.data.full
        self._refit(self.data.X, self.data.Y, hyper=hyper)
        self._m_fitted = m
        self.switch_times.append(float(t))
        while self._next_update <= t + 1e-9 * max(1.0, abs(t)):
            self._next_update += self.update_every
        return True

    def mean(self, q: Tensor, v: Tensor) -> Tensor:
        """mu(rho | p, D_m) of eq. (control-law): posterior mean force (B, n, d). Hot path."""
        return self.posterior.mean(gp_inputs(q, v, self.inputs))

    def mean_std(self, q: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
        """Posterior mean and std (latent, as in Lemma model-error), each (B, n, d)."""
        return self.posterior.mean_std(gp_inputs(q, v, self.inputs))

    def fit_offline(self, X: Tensor, Y: Tensor) -> float:
        """Fit once to given data X (B, n, m, p) (GP inputs, see :meth:`features`) and
        Y (B, n, m, d) (used as given, no noise added, no budget); returns the fit time."""
        want = (*self.batch_shape, X.shape[-2])
        if tuple(X.shape) != (*want, self.input_dim) or tuple(Y.shape) != (*want, self.dim):
            raise ValueError(
                f"fit_offline: expected X {(*want, self.input_dim)} and Y {(*want, self.dim)}, "
                f"got {tuple(X.shape)} and {tuple(Y.shape)}"
            )
        data = OnlineDataset(
            self.batch_shape,
            self.input_dim,
            self.dim,
            max(X.shape[-2], 1),
            self.dtype,
            self.device,
        )
        data.extend(X, Y)
        self.data = data
        self._refit(data.X, data.Y)
        self._m_fitted = data.m
        self.switch_times.append(0.0)
        return self.fit_times[-1] if self.fit_times else 0.0

    # --------------------------------------------------------------------------- fitting
    def _refit(self, X: Tensor, Y: Tensor, hyper: bool = True) -> None:
        """Switch the data set to (X, Y). With ``hyper``, refit the normalization and the
        hyperparameters by the marginal likelihood (warm-started); otherwise keep both and
        only recompute the cached posterior on the new data (a cheap data switch).

        Runs outside inference mode (the simulation loop runs inside it), so that the fit
        has autograd and the cache is made of normal tensors."""
        with torch.inference_mode(False):
            self._refit_impl(X.clone(), Y.clone(), hyper)

    def _refit_impl(self, X: Tensor, Y: Tensor, hyper: bool) -> None:
        m = X.shape[-2]
        if m < 2:
            warnings.warn(
                f"GP fit with {m} data point(s): using the prior (mean 0)",
                RuntimeWarning,
                stacklevel=3,
            )
            self.posterior = CachedPosterior.prior(
                self.kernel, self.x_norm, self.gp_shape, self.input_dim
            )
            return
        first = not self.fit_times
        if self.kind != "exact":
            hyper = True  # the sparse models' inducing points move with the data
        if hyper:
            self.x_norm, self.y_norm = Affine.fit(X), Affine.fit(Y)
        tx = self.x_norm(X).unsqueeze(-3).expand(*self.gp_shape, m, self.input_dim).contiguous()
        ty = self.y_norm(Y).movedim(-1, -2).contiguous()
        if first:
            rel = (self.noise_std / self.y_norm.scale).square().clamp(1e-3, 0.5)
            self.likelihood.noise = rel.unsqueeze(-1)
        if self.kind == "exact":
            if self.gp is None:
                self.gp = ExactGPModel(tx, ty, self.likelihood, self.kernel)
            else:
                self.gp.set_train_data(tx, ty, strict=False)
        elif self.kind == "sgpr":
            z = initial_inducing(tx, self.inducing)
            self.gp = SGPRModel(tx, ty, self.likelihood, self.kernel, z)
        else:
            self.gp = SVGPModel(initial_inducing(tx, self.inducing), self.kernel)
            set_optimal_variational(self.gp, self.likelihood, tx, ty)
        if hyper:
            devices = [self.device] if self.device.type == "cuda" else []
            with torch.random.fork_rng(devices=devices), torch.enable_grad():
                torch.manual_seed(self.seed + len(self.fit_times))
                seconds = fit_hyperparameters(
                    self.gp,
                    self.likelihood,
                    tx,
                    ty,
                    optimizer=self.optimizer,
                    iters=self.iters if first else self.warm_iters,
                    lr=self.lr,
                )
            self.fit_times.append(seconds)
            self.fit_at.append(m)
            self._m_hyper = m
        self._train = (tx, ty)
        self.posterior = CachedPosterior.from_model(
            self.gp, self.likelihood, self.x_norm, self.y_norm, tx, ty, jitter=self.jitter
        )

    # --------------------------------------------------------------------------- reporting
    def _hyper(self) -> dict[str, Tensor]:
        """Every kernel hyperparameter (normalized units), by dotted name without ``raw_``."""
        out = {}
        for name, param, constraint in self.kernel.named_parameters_and_constraints():
            value = constraint.transform(param) if constraint is not None else param
            out[name.replace("raw_", "")] = value.detach()
        return out

    def _raw_units(self) -> dict[str, Tensor | None]:
        """Lengthscale (input units), outputscale and noise (target units squared)."""
        ys2 = self.y_norm.scale.square()
        noise = self.likelihood.noise.detach().squeeze(-1) * ys2
        k = self.kernel
        ls = outputscale = None
        if isinstance(k, gpytorch.kernels.ScaleKernel):
            outputscale = k.outputscale.detach() * ys2
            k = k.base_kernel
        if getattr(k, "has_lengthscale", False) and k.active_dims is None:
            ls = k.lengthscale.detach().squeeze(-2) * self.x_norm.scale.unsqueeze(-2)
        return {"lengthscale": ls, "outputscale": outputscale, "noise": noise}

    def state_dict_summary(self) -> dict:
        """Plain-Python summary: hyperparameters per (batch, agent, output) as nested lists
        (lengthscale in input units (B, n, d, p), outputscale and noise in target units squared
        (B, n, d)), fit times, switch count and times, data counts."""
        raw = self._raw_units()
        return {
            "model": self.kind,
            "inputs": self.inputs,
            "m": self.data.m,
            "budget": self.budget,
            "dropped": self.data.dropped,
            "switches": self.switches,
            "switch_times": list(self.switch_times),
            "last_switch_time": self.switch_times[-1] if self.switch_times else None,
            "fit_times": list(self.fit_times),
            "fit_at_m": list(self.fit_at),
            "lengthscale": _nested(raw["lengthscale"]),
            "outputscale": _nested(raw["outputscale"]),
            "noise": _nested(raw["noise"]),
            "kernel_normalized": {k: _nested(v) for k, v in self._hyper().items()},
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """Final training data and hyperparameters as numpy arrays (for gp.npz)."""

        def np_(t: Tensor) -> np.ndarray:
            return t.detach().cpu().numpy()

        out = {
            "X": np_(self.data.X),
            "Y": np_(self.data.Y),
            "t": np.asarray(self.sample_times, dtype=np.float64),
            "x_loc": np_(self.x_norm.loc),
            "x_scale": np_(self.x_norm.scale),
            "y_loc": np_(self.y_norm.loc),
            "y_scale": np_(self.y_norm.scale),
            "fit_times": np.asarray(self.fit_times, dtype=np.float64),
            "switch_times": np.asarray(self.switch_times, dtype=np.float64),
        }
        for key, value in self._raw_units().items():
            if value is not None:
                out[key] = np_(value)
        for key, value in self._hyper().items():
            out[f"kernel.{key}"] = np_(value)
        if isinstance(self.gp, SGPRModel):
            out["inducing_points"] = np_(self.gp.covar_module.inducing_points)
        elif isinstance(self.gp, SVGPModel):
            out["inducing_points"] = np_(self.gp.variational_strategy.inducing_points)
        return out
