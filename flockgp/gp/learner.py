"""GPLearner: the online learning that the control loop talks to, through the controller.

A learner is composed of typed parts, each a Hydra node of the ``gp`` group:

- ``model``: the GP kind (:class:`flockgp.gp.exact.Exact`, :class:`flockgp.gp.sparse.SGPR`,
  :class:`flockgp.gp.sparse.SVGP`) with its kernel, inputs and noise, as a factory of the
  batch shape (a Hydra partial, or the class itself);
- ``data``: the data policy of the online data sets D_{i,m(t)} of eq. (10)
  (:mod:`flockgp.gp.data`: ``first``, ``window``, ``variance``), a factory likewise;
- ``schedule``: when it samples, switches and refits (:class:`Schedule`, Assumption 2);
- ``fit``: how the hyperparameters are fitted (:class:`flockgp.gp.fit.FitOptions`).

Its shapes bind once, when a run starts (:meth:`GPLearner.bind`, called by the controller):
one GP per (agent, batch member, output), a batch of shape (n, B, d) in the loop's agent-major
layout (:mod:`flockgp.layout`), so the hot path transposes nothing.

Schedule (Assumption 2, finitely many switches): the loop calls :meth:`GPLearner.measure`
every ``sample_every`` s (it adds measurement noise and offers the sample to the data policy)
and then :meth:`GPLearner.maybe_switch`. A switch (a new data set for the posterior) happens at
``first_update`` and then every ``update_every`` s, but only if new data were stored since the
last one; the hyperparameters are refitted when a data set took ``refit_growth - 1`` times the
data count of the last fit in new samples (for ``first``: the data grew by ``refit_growth``),
when the budget first is full, and at the last switch before the policy stops acquiring. Once
the policy stores nothing more (``first``: the budget is full; ``window`` and ``variance``: past
``acquire_until``; ``variance``: also once no sample passes its rule), no switch happens again:
with ``first``, m(t) switches at most ``budget - 1`` times.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from flockgp.errors import (
    ParameterError,
    check_choice,
    check_count,
    check_device,
    check_positive,
    check_seed,
)
from flockgp.gp.data import OnlineDataset, check_partial, make_dataset
from flockgp.gp.exact import Exact
from flockgp.gp.fit import FitOptions, Optimizer
from flockgp.gp.model import GPModel, ModelKind
from flockgp.gp.posterior import FrozenPosterior
from flockgp.runtime import available_bytes

__all__ = ["GPLearner", "Schedule", "check_memory", "sample_steps"]


def _torch_dtype(dtype) -> torch.dtype:
    value = dtype if isinstance(dtype, torch.dtype) else getattr(torch, str(dtype), None)
    if not isinstance(value, torch.dtype) or not value.is_floating_point:
        raise ParameterError("dtype", dtype, "must be a floating torch dtype like float64")
    return value


BUDGET_WHY = "a GP needs 2 points: with fewer the law never switches from its prior"
#: A switch advances the next due time by ``update_every`` as often as it has passed; beyond
#: this many additions (an ``update_every`` far below the time step), the next switch is due
#: at the next time offered instead
MAX_UPDATE_STEPS = 1_000_000


def check_memory(kind, gps: int, budget: int, inducing: int, p: int, dtype, device) -> None:
    """Refuse a budget whose GP matrices would not fit in the device's memory.

    The exact GP factors m x m matrices, the sparse kinds m x M ones, a few at a time, for
    each GP; more than 80% of the memory (:func:`flockgp.runtime.available_bytes`) is refused.

    Args:
        kind: the GP kind (:class:`flockgp.gp.model.ModelKind` or its value).
        gps: the number of GPs, n B d.
        budget: m, the most samples per data set.
        inducing: M, the inducing points of the sparse kinds (ignored for the exact GP).
        p: the number of GP input columns.
        dtype: of the matrices.
        device: of the matrices.

    Raises:
        ParameterError: naming ``budget``.
    """
    exact = check_choice("model", kind, ModelKind) is ModelKind.exact
    per_gp = budget * (budget if exact else min(inducing, budget))
    size = torch.finfo(dtype).bits // 8
    need = size * gps * (4 * per_gp + budget * (p + 1))
    have = available_bytes(device)
    if need > 0.8 * have:
        raise ParameterError(
            "budget",
            budget,
            f"{gps} GPs would need about {need / 2**30:.3g} GiB, more than the "
            f"{have / 2**30:.3g} GiB here (lower the budget or the batch, or use sgpr / svgp)",
        )


@dataclass
class Schedule:
    """When a learner samples, switches its data set and refits (Assumption 2).

    Args:
        sample_every: seconds between measurements (the data set (10)).
        update_every: seconds between data switches while new data arrive.
        first_update: seconds of the first switch; None: ``update_every``.
        refit_growth: refit the hyperparameters when the data grew by this factor (1: at every
            switch); the other switches recompute the posterior only. None: the kind's
            (:attr:`flockgp.gp.model.GPModel.refit_growth`: 2 for the exact GP; 1.25 for the
            sparse kinds from M = 50 inducing points on, 1 below).
        refit_every: refit at every ``refit_every``-th switch instead (counted from the last
            fit), whatever the data's growth; None: by ``refit_growth``. The budget's first
            filling and the last switch refit under either rule.

    Raises:
        ParameterError: naming the field at fault: periods that are not positive, a
            first_update < 0, a refit_growth < 1, a refit_every that is not an integer >= 1,
            or both refit_growth and refit_every given.
    """

    sample_every: float = 0.025
    update_every: float = 0.05
    first_update: float | None = 0.05
    refit_growth: float | None = None
    refit_every: int | None = None

    def __post_init__(self):
        self.sample_every = check_positive("sample_every", self.sample_every)
        self.update_every = check_positive("update_every", self.update_every)
        first = self.update_every if self.first_update is None else self.first_update
        number = isinstance(first, int | float) and not isinstance(first, bool)
        if not (number and 0 <= first < math.inf):
            raise ParameterError("first_update", self.first_update, "must be >= 0 or null")
        self.first_update = float(first)
        if self.refit_growth is not None:
            self.refit_growth = check_positive("refit_growth", self.refit_growth)
            if self.refit_growth < 1.0:
                raise ParameterError("refit_growth", self.refit_growth, "must be >= 1 or null")
        if self.refit_every is not None:
            k = self.refit_every
            if isinstance(k, bool) or not isinstance(k, int) or k < 1:
                raise ParameterError("refit_every", k, "must be an integer >= 1 or null")
            if self.refit_growth is not None:
                raise ParameterError(
                    "refit_every", k, "sets the refits by switches: leave refit_growth null"
                )


def sample_steps(sample_every: float, dt: float) -> int:
    """The steps of ``dt`` between measurements: ``sample_every`` / dt, a whole number.

    Args:
        sample_every: seconds between measurements.
        dt: the integrator's time step [s].

    Returns:
        int: the steps; 1 where ``sample_every`` is shorter than dt (every step).

    Raises:
        ParameterError: ``sample_every`` of dt or more that is no whole number of steps
            (the data would arrive at another period than the one configured).
    """
    steps = sample_every / dt
    if steps < 1.0 - 1e-9:
        return 1
    if abs(steps - round(steps)) > 1e-6 * steps:
        near = ", ".join(f"{k * dt:.6g}" for k in (math.floor(steps), math.ceil(steps)))
        raise ParameterError(
            "sample_every",
            sample_every,
            f"must be a whole number of steps of dt={dt:g} ({steps:.6g} steps): {near}",
        )
    return max(1, round(steps))


def _scoped(prefix: str, factory, **kwargs):
    """``factory(**kwargs)``, a ParameterError it raises renamed ``<prefix>.<param>`` (but for
    a parameter already named by its part, ``fit.<param>``), a keyword the factory's partial
    gives that its target does not take refused as ``<prefix>.<key>``."""
    check_partial(prefix, factory, kwargs)
    try:
        return factory(**kwargs)
    except ParameterError as exc:
        param = exc.param if exc.param.startswith("fit.") else f"{prefix}.{exc.param}"
        raise ParameterError(param, exc.value, exc.why) from None


class GPLearner:
    """Online GP model of the unknown forces f_i of eq. (6) for a batch of flocks.

    Args:
        budget: the most samples per agent (the data sets' capacity).
        model: the GP kind, a factory ``model(batch_shape=(n, B, d), fit=..., seed=...)`` of a
            :class:`flockgp.gp.model.GPModel` (the class, or a partial with its kernel, inputs,
            noise and inducing count); default :class:`flockgp.gp.exact.Exact`.
        data: the data policy, a factory ``data(batch_shape, input_dim, output_dim, budget,
            dtype, device)`` of an :class:`flockgp.gp.data.OnlineDataset` (``first``,
            ``window``, ``variance``); None: ``first``.
        schedule: :class:`Schedule`; None: its defaults.
        fit: :class:`flockgp.gp.fit.FitOptions`; None: its defaults.
        seed: of the measurement noise and the fits.
        offline: :meth:`measure` and :meth:`maybe_switch` do nothing; call :meth:`fit_offline`.

    The shapes come later, once: :meth:`bind` (the controller calls it when a run starts).

    Raises:
        ParameterError: naming the argument at fault: a budget that is not a positive
            integer, a model that is not callable, a schedule or fit of another type, a seed
            that is not an integer, an offline that is not a bool.
    """

    def __init__(
        self,
        budget: int = 200,
        model: Callable[..., GPModel] = Exact,
        data: Callable[..., OnlineDataset] | None = None,
        schedule: Schedule | None = None,
        fit: FitOptions | None = None,
        seed: int = 0,
        offline: bool = False,
    ):
        self.budget = check_count("budget", budget, 2, BUDGET_WHY)
        if not callable(model):
            raise ParameterError("model", model, "must be a GP kind or a factory of one")
        self._model_factory, self._data_factory = model, data
        self.schedule = Schedule() if schedule is None else schedule
        self.fit = FitOptions() if fit is None else fit
        for name, part, kind in (
            ("schedule", self.schedule, Schedule),
            ("fit", self.fit, FitOptions),
        ):
            if not isinstance(part, kind):
                raise ParameterError(name, part, f"must be a {kind.__name__}")
        seed = check_seed("seed", seed)
        if not isinstance(offline, bool):
            raise ParameterError("offline", offline, "must be true or false")
        self.seed, self.offline = seed, offline
        self._given = False  # fit_offline's data replaced the policy's
        self.model: GPModel | None = None
        self.data: OnlineDataset | None = None

    # ----------------------------------------------------------- binding
    @property
    def bound(self) -> bool:
        """Whether :meth:`bind` has given the learner its shapes."""
        return self.model is not None

    def bind(self, n: int, batch: int, dim: int, dtype=torch.float64, device=None) -> GPLearner:
        """Build the GPs and the data sets for n agents, ``batch`` members in R^dim, once.

        Binding again to the same shapes does nothing; to other shapes it is refused (a
        learner holds the data of its flock: make a new one).

        Args:
            n: the number of agents.
            batch: B, the batch members.
            dim: d, the space dimension (one GP per output).
            dtype: a floating torch dtype or its name ("float64").
            device: the device; None: the CPU.

        Returns:
            self.

        Raises:
            ParameterError: a shape, dtype or device that is not valid, a model or data
                policy that refuses its settings (named ``model.<param>``, ``data.<param>``),
                a budget that does not fit in memory, or a second binding to other shapes.
        """
        n, batch, dim = check_count("n", n), check_count("batch", batch), check_count("dim", dim)
        dtype = _torch_dtype(dtype)
        device = check_device("device", device)  # "cuda" is "cuda:0"
        shape = (n, batch, dim, dtype, device)
        if self.model is not None:
            if shape != self._shape:
                n0, b0, d0, dtype0, device0 = self._shape
                raise ParameterError(
                    "learner",
                    f"bound to n, B, d = {(n0, b0, d0)}, {dtype0}, {device0}",
                    f"cannot bind to n, B, d = {(n, batch, dim)}, {dtype}, {device}: make a new "
                    "GPLearner for another flock",
                )
            return self
        model = _scoped(
            "model", self._model_factory, batch_shape=(n, batch, dim), fit=self.fit, seed=self.seed
        )
        if not isinstance(model, GPModel):
            raise ParameterError("model", self._model_factory, "did not make a GP model")
        model = model.to(dtype=dtype, device=device)
        inducing = getattr(model, "inducing_count", 0)
        check_memory(
            model.kind, n * batch * dim, self.budget, inducing, model.input_dim, dtype, device
        )
        self.data = make_dataset(
            self._data_factory,
            batch_shape=(n, batch),
            input_dim=model.input_dim,
            output_dim=dim,
            budget=self.budget,
            dtype=dtype,
            device=device,
        )
        self.model, self._shape = model, shape
        self._gen = torch.Generator(device=device).manual_seed(self.seed)
        self.sample_times: list[float] = []  # times at which any data set stored a sample
        self.switch_times: list[float] = []
        self._next_update = float(self.schedule.first_update)
        self._v_switched = 0  # data version at the last switch
        self._m_fitted = 0  # data width at the last hyperparameter fit
        self._accepted_at_fit = self.data.accepted.clone()
        self._fitted_full = self._fitted_final = False
        self._switches_at_fit = 0  # switches done at the last hyperparameter fit
        self._t_last: float | None = None  # time of the last measurement
        return self

    def _bound_model(self) -> GPModel:
        if self.model is None:
            raise RuntimeError("GPLearner: not bound yet (bind(n, batch, dim) or simulate it)")
        return self.model

    @property
    def n(self) -> int:
        """The number of agents (a bound learner)."""
        return self._bound_model().batch_shape[0]

    @property
    def batch(self) -> int:
        """B, the batch members (a bound learner)."""
        return self._bound_model().batch_shape[1]

    @property
    def dim(self) -> int:
        """d, the outputs per agent (a bound learner)."""
        return self._bound_model().batch_shape[2]

    @property
    def inputs(self):
        """The GP inputs (:class:`flockgp.gp.features.Inputs`) of the model."""
        return self._bound_model().inputs

    @property
    def input_dim(self) -> int:
        """p, the number of GP input columns (a bound learner)."""
        return self._bound_model().input_dim

    @property
    def noise_std(self) -> float:
        """The std of the measurement noise added to the targets (the model's)."""
        return self._bound_model().noise_std

    @property
    def sample_every(self) -> float:
        """Seconds between measurements (the schedule's)."""
        return self.schedule.sample_every

    # ----------------------------------------------------------- the loop's calls
    @property
    def frozen(self) -> FrozenPosterior:
        """The model's posterior, frozen for the loop."""
        return self._bound_model().frozen

    def fix_shapes(self, fixed: bool = True) -> None:
        """Give the loop's posterior one shape for the whole run, or the data's own again.

        Fixed, :attr:`frozen` pads its points to the most the budget allows
        (:meth:`flockgp.gp.model.GPModel.point_capacity`), so that every switch leaves the
        shapes as they were: the loop's compiled steps (:mod:`flockgp.fused`) then take each new
        posterior as inputs and are not compiled again. The values are the same either way.

        Args:
            fixed: pad (True) or not (False) (a bound learner).
        """
        model = self._bound_model()
        model.frozen_capacity = model.point_capacity(self.budget) if fixed else 0

    @property
    def switches(self) -> int:
        """Number of data-set switches so far."""
        return len(self.switch_times)

    def features(self, x: Tensor) -> Tensor:
        """The GP inputs of a state.

        Args:
            x: agent-major state (n, B, 2, d).

        Returns:
            The raw GP inputs (n, B, p).
        """
        return self._bound_model().features(x)

    def mean(self, x: Tensor) -> Tensor:
        """mu(rho | p, D_m) of eq. (17) at a state. The hot path.

        Args:
            x: agent-major state (n, B, 2, d).

        Returns:
            mu (n, B, d), in force units.
        """
        model = self.model
        return model.frozen.mean(model.features(x))

    def mean_std(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Posterior mean and std of the latent force (as in Lemma 1) at a state.

        Args:
            x: agent-major state (n, B, 2, d).

        Returns:
            tuple: (mu, sigma), each (n, B, d), in force units.
        """
        model = self.model
        return model.frozen.mean_std(model.features(x))

    def measure(self, t: float, x: Tensor, y: Tensor) -> bool:
        """Offer one noisy sample per agent and member to the data policy.

        The sample is the target y of the data set (10) at the state x, plus ``noise_std``
        N(0, 1) (seeded); nothing happens in an offline learner.

        Args:
            t: the time [s].
            x: agent-major state (n, B, 2, d).
            y: the target (n, B, d): the residual rho at x
                (:meth:`flockgp.control.FlockingController.learning_target`).

        Returns:
            Whether any data set stored it.
        """
        if self.offline:
            return False
        self._t_last = float(t)
        noise = torch.randn(y.shape, generator=self._gen, dtype=y.dtype, device=y.device)
        p, data, std, loo = self.model.features(x), self.data, None, None
        if data.needs_posterior and self.switch_times and data.acquiring(t):
            # the rule of the variance policy: latent std, max over outputs, in noise stds
            std = self.model.frozen.mean_std(p)[1].amax(-1) / self.noise_std
            loo = self.model.loo_variance
        stored = data.add(p, y + self.noise_std * noise, t=t, std=std, loo=loo)
        if stored:
            self.sample_times.append(round(float(t), 9))
        return stored

    @property
    def refit_growth(self) -> float:
        """The data growth that refits the hyperparameters: the schedule's, else the kind's."""
        growth = self.schedule.refit_growth
        return self.model.refit_growth if growth is None else growth

    def maybe_switch(self, t: float) -> bool:
        """Switch the data set (and refit where due) if a switch is due at time t.

        A switch is due from ``first_update`` on, every ``update_every``, where at least 2
        points and new data since the last switch are held (the module docstring). A due time
        that finds no new data passes: switches happen only on the ``update_every`` grid.

        Args:
            t: the time [s].

        Returns:
            Whether it switched.

        Raises:
            NumericalError: a fit or Cholesky that fails
                (:meth:`flockgp.gp.model.GPModel.condition`).
        """
        if self.offline or t < self._next_update - 1e-9 * max(1.0, abs(t)):
            return False
        data = self.data
        m = data.m
        if m < 2 or data.version == self._v_switched:
            self._advance_schedule(t)  # nothing new: the switch waits for the grid's next time
            return False
        new = int((data.accepted - self._accepted_at_fit).max())
        final = not data.acquiring(t + self.schedule.sample_every)  # the data change no more
        every = self.schedule.refit_every
        grown = (
            self._m_fitted + new >= self.refit_growth * self._m_fitted
            if every is None
            else len(self.switch_times) + 1 - self._switches_at_fit >= every
        )
        hyper = (
            self._m_fitted == 0
            or grown
            or (data.full and not self._fitted_full)
            or (final and not self._fitted_final)
        )
        fits = len(self.model.fit_times)
        self.model.condition(data.X, data.Y, refit=hyper, mask=data.mask)
        if len(self.model.fit_times) > fits:
            self._m_fitted, self._accepted_at_fit = m, data.accepted.clone()
            self._fitted_full, self._fitted_final = data.full, final
            self._switches_at_fit = len(self.switch_times) + 1
        _ = self.model.frozen  # the new posterior, built before the loop's next (compiled) step
        self._v_switched = data.version
        data.mark_switched()
        self.switch_times.append(round(float(t), 9))
        self._advance_schedule(t)
        return True

    def _advance_schedule(self, t: float) -> None:
        """Move the next due switch to the first time of the ``update_every`` grid after t."""
        now, every = t + 1e-9 * max(1.0, abs(t)), self.schedule.update_every
        if (now - self._next_update) / every < MAX_UPDATE_STEPS:
            while self._next_update <= now:  # the schedule's own sums
                self._next_update += every
        else:  # update_every far below the time step (even below the clock's resolution at t,
            # where the sum would never move): the next switch is due at the next time
            self._next_update = math.nextafter(now, math.inf)

    def fit_offline(self, X: Tensor, Y: Tensor) -> float:
        """Fit once to given data: no noise added, no budget (a bound learner).

        The data are then final: the learner is offline (:meth:`measure` and
        :meth:`maybe_switch` do nothing), its summary's policy reads ``given`` and its switching
        has stopped. A sample with a NaN or infinite value is dropped, as online.

        Args:
            X: raw GP inputs (n, B, m, p).
            Y: raw targets (n, B, m, d).

        Returns:
            The fit's wall time [s] (0.0 where nothing was fitted).

        Raises:
            ValueError: X or Y of another shape than the bound learner's.
        """
        want = (self.n, self.batch, X.shape[-2])
        if tuple(X.shape) != (*want, self.input_dim) or tuple(Y.shape) != (*want, self.dim):
            raise ValueError(
                f"fit_offline: expected X {(*want, self.input_dim)} and Y {(*want, self.dim)}, "
                f"got {tuple(X.shape)} and {tuple(Y.shape)}"
            )
        self.data = OnlineDataset(
            want[:2], self.input_dim, self.dim, max(want[2], 1), self.model.dtype, self.model.device
        )
        self.data.extend(X, Y)
        fits = len(self.model.fit_times)
        self.model.condition(self.data.X, self.data.Y, refit=True)
        self._m_fitted, self._v_switched = self.data.m, self.data.version
        self.switch_times.append(0.0)
        self.offline, self._given = True, True
        return self.model.fit_times[-1] if len(self.model.fit_times) > fits else 0.0

    @property
    def switching_stopped(self) -> bool:
        """Whether no further switch can happen (Assumption 2).

        True where the policy stores nothing more (``first``: the budget is full; ``window``,
        ``variance``: past ``acquire_until``) and the last data are switched in.
        ``variance`` without ``acquire_until`` gives False: ``last_switch_time`` then tells
        when its switching ceased. An offline learner never switches: True.
        """
        self._bound_model()
        if self.offline:
            return True
        t = self._t_last if self._t_last is not None else 0.0
        return not self.data.acquiring(t) and self.data.version == self._v_switched

    def summary(self) -> dict:
        """The schedule's facts, plain Python (for metrics.json).

        Returns:
            The model, the fits' optimizer, inputs and policy (``given`` after
            :meth:`fit_offline`); ``m``, the data width (the most samples a data set holds);
            ``budget``; ``stored``, the samples
            accepted (replacements included) in total over the (agent, member) data sets, each
            counted once for its d output GPs; ``dropped``; the switch count and first and last
            switch times; the fit count, total fit time and the data widths of the fits.
        """
        fits, data = self._bound_model().fit_times, self.data
        return {
            "model": self.model.kind.value,
            "optimizer": Optimizer(self.fit.optimizer).value,
            "inputs": self.inputs.value,
            "policy": "given" if self._given else data.policy.value,
            "m": data.m,
            "budget": self.budget,
            "stored": int(data.accepted.sum()),
            "dropped": data.dropped,
            "switches": self.switches,
            "switching_stopped": self.switching_stopped,
            "first_switch_time": self.switch_times[0] if self.switch_times else None,
            "last_switch_time": self.switch_times[-1] if self.switch_times else None,
            "fits": len(fits),
            "fit_time_s": sum(fits),
            "fit_at_m": list(self.model.fit_at),
        }

    def tensors(self) -> dict[str, Tensor]:
        """The learner's final state as tensors (for gp.npz), agent-major.

        Returns:
            dict: the data X (n, B, m, p) and Y (n, B, m, d); their sample times t, (m,) (or
            for ``variance`` (n, B, m), NaN at invalid slots, and ``mask`` (n, B, m));
            ``fit_times`` and ``switch_times``; the normalization (x_loc, x_scale (n, B, p);
            y_loc, y_scale (n, B, d)); and the model's hyperparameters
            (:meth:`flockgp.gp.model.GPModel.hyperparameters`).
        """
        m, data = self._bound_model(), self.data
        times = functools.partial(torch.tensor, dtype=torch.float64)
        return {
            "X": data.X,
            "Y": data.Y,
            "t": data.times.to(torch.float64),
            **({} if data.mask is None else {"mask": data.mask}),
            "x_loc": m.transform.x.loc,
            "x_scale": m.transform.x.scale,
            "y_loc": m.transform.y.loc,
            "y_scale": m.transform.y.scale,
            "fit_times": times(m.fit_times),
            "switch_times": times(self.switch_times),
            **m.hyperparameters(),
        }
