"""GPLearner: the online learning that the control loop talks to, through the controller.

It keeps the online data sets D_{i,m(t)} of eq. (10) and the switch schedule of Assumption 2;
its ``model`` (:mod:`flockgp.gp.models`) builds, fits and caches the GPs whose posterior mean is
the mu of the control law (17). One GP per (agent, batch member, output): a batch of shape
(n, B, d), the loop's agent-major layout (:mod:`flockgp.layout`), so the hot path transposes
nothing.

Schedule (Assumption 2, finitely many switches): the loop calls :meth:`GPLearner.measure`
every ``sample_every`` s (it adds measurement noise and stores the sample while the budget is
not full) and then :meth:`GPLearner.maybe_switch`. A switch (a new data set for the posterior)
happens at ``first_update`` and then every ``update_every`` s, but only if new data arrived
since the last one; the hyperparameters are refitted when the data grew by ``refit_growth``
since the last fit and on the full budget. Once the budget is full and fitted, no data arrive
and no switch happens again, so m(t) switches at most ``budget - 1`` times.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from flockgp.errors import ParameterError, check_choice, check_count, check_positive
from flockgp.gp import kernels
from flockgp.gp.data import OnlineDataset
from flockgp.gp.features import Inputs, gp_inputs, input_dim
from flockgp.gp.fit import FitOptions, Optimizer
from flockgp.gp.models import GPModel, ModelKind, make_model
from flockgp.gp.posterior import CachedPosterior
from flockgp.runtime import available_bytes

__all__ = ["GPLearner", "check_memory"]


def _torch_dtype(dtype) -> torch.dtype:
    value = dtype if isinstance(dtype, torch.dtype) else getattr(torch, str(dtype), None)
    if not isinstance(value, torch.dtype) or not value.is_floating_point:
        raise ParameterError("dtype", dtype, "must be a floating torch dtype like float64")
    return value


def check_memory(kind, gps: int, budget: int, inducing: int, p: int, dtype, device) -> None:
    """Refuse a budget whose GP matrices would not fit in the device's memory: the exact GP
    factors m x m matrices, the sparse kinds m x M ones, a few at a time, for each GP."""
    per_gp = budget * (budget if check_choice("model", kind, ModelKind) is ModelKind.exact
                       else min(inducing, budget))  # fmt: skip
    size = torch.finfo(dtype).bits // 8
    need = size * gps * (4 * per_gp + budget * (p + 1))
    have = available_bytes(device)
    if need > 0.8 * have:
        raise ParameterError(
            "budget", budget, f"{gps} GPs would need about {need / 2**30:.3g} GiB, more than the "
            f"{have / 2**30:.3g} GiB here (lower the budget or the batch, or use sgpr / svgp)",
        )  # fmt: skip


class GPLearner:
    """Online GP model of the unknown forces f_i of eq. (6) for a batch of flocks.

    Args:
        model: the GP kind, ``exact``, ``sgpr`` (collapsed bound) or ``svgp`` (ELBO).
        kernel: a factory ``kernel(batch_shape=..., ard_num_dims=...)``; default
            :func:`flockgp.gp.kernels.rbf`.
        inputs: GP inputs (:class:`flockgp.gp.features.Inputs`).
        budget: most samples per agent. inducing: inducing points M (sparse kinds).
        noise_std: std of the measurement noise added to y by :meth:`measure`.
        sample_every, update_every, first_update: the schedule in seconds (first_update None:
            update_every). refit_growth: refit the hyperparameters when the data grew by this
            factor (1: at every switch).
        optimizer, iters, lr, warm_iters: the fits (:class:`flockgp.gp.fit.FitOptions`).
        fit_members: exact GPs only: fit the hyperparameters on batch members 0..K-1 and give
            member b those of member b mod K (:class:`flockgp.gp.models.GPModel`); None: every
            member its own fit.
        offline: :meth:`measure` and :meth:`maybe_switch` do nothing; call :meth:`fit_offline`.
        jitter: first relative jitter tried when a Cholesky fails. seed: noise and fit RNG.
        n, batch, dim: agents, batch members and space dimension. dtype, device: of the states.
    """

    def __init__(
        self,
        model: ModelKind = ModelKind.exact,
        kernel=None,
        inputs: Inputs = Inputs.velocity,
        budget: int = 200,
        inducing: int = 50,
        noise_std: float = 1.0,
        sample_every: float = 0.025,
        update_every: float = 0.05,
        first_update: float | None = 0.05,
        refit_growth: float = 2.0,
        optimizer: Optimizer = Optimizer.adam,
        iters: int = 100,
        lr: float = 0.05,
        warm_iters: int | None = 20,
        fit_members: int | None = None,
        offline: bool = False,
        jitter: float = 1e-8,
        seed: int = 0,
        *,
        n: int,
        batch: int,
        dim: int,
        dtype=torch.float64,
        device=None,
    ):
        self.inputs = check_choice("inputs", inputs, Inputs)
        self.n, self.batch, self.dim = check_count("n", n), check_count("batch", batch), dim
        self.input_dim = input_dim(self.inputs, check_count("dim", dim))
        self.budget = check_count("budget", budget)
        self.noise_std = check_positive("noise_std", noise_std)
        self.sample_every = check_positive("sample_every", sample_every)
        self.update_every = check_positive("update_every", update_every)
        self.first_update = self.update_every if first_update is None else first_update
        if not (isinstance(self.first_update, int | float) and 0 <= self.first_update < math.inf):
            raise ParameterError("first_update", first_update, "must be >= 0 or null")
        self.refit_growth = check_positive("refit_growth", refit_growth)
        if self.refit_growth < 1.0:
            raise ParameterError("refit_growth", refit_growth, "must be >= 1")
        if not check_positive("jitter", jitter) < 1e-2:
            raise ParameterError("jitter", jitter, "must be below the largest jitter 1e-2")
        self.offline, self.seed = bool(offline), int(seed)
        self.dtype = dtype = _torch_dtype(dtype)
        self.device = device = torch.device(device or "cpu")
        if fit_members is not None:
            fit_members = check_count("fit_members", fit_members)
            if check_choice("model", model, ModelKind) is not ModelKind.exact:
                raise ParameterError("fit_members", fit_members, "applies to the exact GP only")
        gps, p = self.n * self.batch * self.dim, self.input_dim
        check_memory(model, gps, self.budget, check_count("inducing", inducing), p, dtype, device)
        self.model: GPModel = make_model(
            model,
            kernels.rbf if kernel is None else kernel,
            gp_shape=(self.n, self.batch, self.dim),
            input_dim=self.input_dim,
            noise_std=self.noise_std,
            fit=FitOptions(optimizer, iters, lr, warm_iters),
            inducing=check_count("inducing", inducing),
            jitter=float(jitter),
            seed=self.seed,
            dtype=dtype,
            device=device,
            fit_members=fit_members,
        )
        self.data = OnlineDataset((self.n, self.batch), self.input_dim, dim, budget, dtype, device)
        self._gen = torch.Generator(device=device).manual_seed(self.seed)
        self.sample_times: list[float] = []
        self.switch_times: list[float] = []
        self._next_update = float(self.first_update)
        self._m_switched = 0  # data count at the last switch
        self._m_fitted = 0  # data count at the last hyperparameter fit

    @property
    def posterior(self) -> CachedPosterior:
        return self.model.posterior

    @property
    def switches(self) -> int:
        """Number of data-set switches so far."""
        return len(self.switch_times)

    def features(self, x: Tensor) -> Tensor:
        """GP inputs (n, B, p) of the agent-major state x (n, B, 2, d)."""
        return gp_inputs(x, self.inputs)

    def mean(self, x: Tensor) -> Tensor:
        """mu(rho | p, D_m) of eq. (17) at the state x (n, B, 2, d): (n, B, d). Hot path."""
        return self.model.posterior.mean(gp_inputs(x, self.inputs))

    def mean_std(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Posterior mean and std (of the latent force, as in Lemma 1), each (n, B, d)."""
        return self.model.posterior.mean_std(gp_inputs(x, self.inputs))

    def measure(self, t: float, x: Tensor, y: Tensor) -> bool:
        """Store one noisy sample per agent: the target y (n, B, d) of the data set (10) at the
        state x (n, B, 2, d), plus ``noise_std`` N(0, 1). Returns whether it was stored."""
        if self.offline:
            return False
        noise = torch.randn(y.shape, generator=self._gen, dtype=y.dtype, device=y.device)
        stored = self.data.add(gp_inputs(x, self.inputs), y + self.noise_std * noise)
        if stored:
            self.sample_times.append(round(float(t), 9))
        return stored

    def maybe_switch(self, t: float) -> bool:
        """Switch the data set (and refit where due) if a switch is due at time t."""
        if self.offline or t < self._next_update - 1e-9 * max(1.0, abs(t)):
            return False
        m = self.data.m
        if m < 2 or m <= self._m_switched:
            return False
        data = self.data
        hyper = self._m_fitted == 0 or m >= self.refit_growth * self._m_fitted or data.full
        self.model.condition(data.X, data.Y, hyper=hyper)
        if self.model.fit_at and self.model.fit_at[-1] == m:
            self._m_fitted = m
        self._m_switched = m
        self.switch_times.append(round(float(t), 9))
        while self._next_update <= t + 1e-9 * max(1.0, abs(t)):
            self._next_update += self.update_every
        return True

    def fit_offline(self, X: Tensor, Y: Tensor) -> float:
        """Fit once to GP inputs X (n, B, m, p) and targets Y (n, B, m, d), used as given (no
        noise added, no budget); returns the fit time."""
        want = (self.n, self.batch, X.shape[-2])
        if tuple(X.shape) != (*want, self.input_dim) or tuple(Y.shape) != (*want, self.dim):
            raise ValueError(
                f"fit_offline: expected X {(*want, self.input_dim)} and Y {(*want, self.dim)}, "
                f"got {tuple(X.shape)} and {tuple(Y.shape)}"
            )
        self.data = OnlineDataset(
            want[:2], self.input_dim, self.dim, max(want[2], 1), self.dtype, self.device
        )
        self.data.extend(X, Y)
        fits = len(self.model.fit_times)
        self.model.condition(self.data.X, self.data.Y, hyper=True)
        self._m_switched = self._m_fitted = self.data.m
        self.switch_times.append(0.0)
        return self.model.fit_times[-1] if len(self.model.fit_times) > fits else 0.0

    def summary(self) -> dict:
        """The schedule's facts, plain Python (for metrics.json)."""
        fits = self.model.fit_times
        return {
            "model": self.model.kind.value,
            "inputs": self.inputs.value,
            "m": self.data.m,
            "budget": self.budget,
            "dropped": self.data.dropped,
            "switches": self.switches,
            "first_switch_time": self.switch_times[0] if self.switch_times else None,
            "last_switch_time": self.switch_times[-1] if self.switch_times else None,
            "fits": len(fits),
            "fit_time_s": sum(fits),
            "fit_at_m": list(self.model.fit_at),
        }

    def tensors(self) -> dict[str, Tensor]:
        """Final data X (n, B, m, p), Y (n, B, m, d), sample, fit and switch times, the
        normalization (x_loc, x_scale (n, B, p); y_loc, y_scale (n, B, d)) and the model's
        hyperparameters (:meth:`flockgp.gp.models.GPModel.hyperparameters`)."""
        m = self.model

        def times(values: list[float]) -> Tensor:
            return torch.tensor(values, dtype=torch.float64)

        return {
            "X": self.data.X,
            "Y": self.data.Y,
            "t": times(self.sample_times),
            "x_loc": m.x_norm.loc,
            "x_scale": m.x_norm.scale,
            "y_loc": m.y_norm.loc,
            "y_scale": m.y_norm.scale,
            "fit_times": times(m.fit_times),
            "switch_times": times(self.switch_times),
            **m.hyperparameters(),
        }
