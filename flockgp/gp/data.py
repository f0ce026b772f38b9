"""Online training data D_{i,m(t)}, eq. (10), kept under a finite budget by a data policy, with
finitely many switches (Assumption 2).

Three policies (the config group ``gp/data``), one class each:

- :class:`OnlineDataset` (``first``): the first ``budget`` samples; then nothing is stored.
- :class:`Window` (``window``): the latest ``budget`` samples, a ring
  buffer: every data set replaces its oldest sample at the same time, so the batch stays
  rectangular; nothing is stored after ``acquire_until`` s.
- :class:`Variance` (``variance``): event-triggered, after Umlauft and
  Hirche (IEEE TAC 2020, the paper's reference for feedback linearization with event-triggered
  online learning): a sample of agent i in batch member b is stored only where the posterior
  std of that (agent, member)'s GPs at the sample's input (max over the d outputs, of the
  latent force) exceeds ``threshold`` times the measurement noise std. A full data set
  replaces the stored point that the others predict best: the smallest leave-one-out
  posterior variance of the latent force (Rasmussen and Williams, eq. (5.12):
  1 / [(K + s^2 I)^-1]_jj - s^2, in target units, max over the d outputs), the most redundant
  point. The decisions are per (agent, member), so the data sets are ragged: each fills its
  own slots from 0 and a validity mask marks the valid ones (the GP layer takes it,
  :meth:`flockgp.gp.model.GPModel.condition`).

All policies store (x, y) for every data set of the batch (n, B) in preallocated storage of
``budget`` samples and decide in batched tensor operations (no loop over agents or members). A
sample in which any value (of any agent, batch member or column) is NaN or infinite is dropped
for the whole batch, with a warning.

Assumption 2: ``first`` stops switching when the budget is full; ``window`` and ``variance`` at
``acquire_until``; ``variance`` with ``acquire_until`` null stops by itself once no sample
passes its rule (as the flock settles, its inputs stop moving and the posterior std there falls
below the threshold), which :meth:`flockgp.gp.learner.GPLearner.summary` reports
(``last_switch_time``).
"""

from __future__ import annotations

import functools
import inspect
import math
import warnings
from collections.abc import Callable
from enum import Enum

import torch
from torch import Tensor

from flockgp.errors import ParameterError, check_count, check_positive

__all__ = [
    "DataPolicy",
    "OnlineDataset",
    "Variance",
    "Window",
    "check_acquire_until",
    "check_partial",
    "make_dataset",
]


class DataPolicy(str, Enum):
    """The data policies (the ``gp/data`` config group), one class each."""

    first = "first"
    window = "window"
    variance = "variance"


def check_acquire_until(value: object) -> float:
    """Check an ``acquire_until`` setting.

    Args:
        value: a number of seconds >= 0, or None (never stop).

    Returns:
        The value as a float; inf for None.

    Raises:
        ParameterError: ``acquire_until``, for anything else.
    """
    if value is None:
        return math.inf
    if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 0:
        raise ParameterError("acquire_until", value, "must be a number of seconds >= 0, or null")
    return float(value)


class OnlineDataset:
    """Preallocated buffer of GP training data; the ``first`` policy (the first ``budget``).

    Args:
        batch_shape: leading shape, (n, B) in the loop's layout.
        input_dim: p, the number of GP input columns.
        output_dim: d, the number of outputs (one GP each).
        budget: the most samples held per data set.
        dtype: of the storage.
        device: of the storage; None: the CPU.
    """

    policy = DataPolicy.first
    #: whether :meth:`add` uses the posterior std (and the LOO variances) of the current GPs
    needs_posterior = False

    def __init__(
        self,
        batch_shape: tuple[int, ...] | torch.Size,
        input_dim: int,
        output_dim: int,
        budget: int,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        self.batch_shape = torch.Size(batch_shape)
        self.input_dim = check_count("input_dim", input_dim)
        self.output_dim = check_count("output_dim", output_dim)
        self.budget = check_count("budget", budget)
        z = dict(dtype=dtype, device=device)
        self._X = torch.zeros(*self.batch_shape, self.budget, self.input_dim, **z)
        self._Y = torch.zeros(*self.batch_shape, self.budget, self.output_dim, **z)
        self._t = torch.full((self.budget,), math.nan, dtype=torch.float64)
        self._m = 0
        #: number of samples dropped because they held NaN or inf
        self.dropped = 0
        #: samples accepted per data set (n, B), replacements included
        self.accepted = torch.zeros(self.batch_shape, dtype=torch.long, device=device)
        #: increments whenever a sample is stored in any data set
        self.version = 0

    # ----------------------------------------------------------- what the GP layer reads
    @property
    def m(self) -> int:
        """Width of the data: slots in use per data set (the GP matrices are m x m)."""
        return self._m

    @property
    def full(self) -> bool:
        """Every data set holds ``budget`` samples."""
        return self._m >= self.budget

    @property
    def X(self) -> Tensor:
        """Inputs, shape (*batch_shape, m, p) (a view of the storage)."""
        return self._X[..., : self.m, :]

    @property
    def Y(self) -> Tensor:
        """Targets, shape (*batch_shape, m, d) (a view of the storage)."""
        return self._Y[..., : self.m, :]

    @property
    def mask(self) -> Tensor | None:
        """Valid slots (*batch_shape, m) where the data sets are ragged; None: all valid."""
        return None

    @property
    def count(self) -> Tensor:
        """Valid samples per data set, (*batch_shape,)."""
        return torch.full(self.batch_shape, self.m, dtype=torch.long, device=self._X.device)

    @property
    def times(self) -> Tensor:
        """Sample time of each slot, (m,) (float64, CPU)."""
        return self._t[: self.m]

    def acquiring(self, t: float) -> bool:
        """Whether a sample at time t can still be stored (False: the data are final).

        Args:
            t: the sample's time [s].

        Returns:
            Whether the budget is not full yet (this policy's rule).
        """
        return not self.full

    # ----------------------------------------------------------- storing
    def _check(self, x: Tensor, y: Tensor) -> bool:
        """Shapes (ValueError), finiteness (False: dropped for the whole batch, a warning)."""
        want_x = (*self.batch_shape, self.input_dim)
        want_y = (*self.batch_shape, self.output_dim)
        if tuple(x.shape) != want_x or tuple(y.shape) != want_y:
            raise ValueError(
                f"OnlineDataset.add: expected x {want_x} and y {want_y}, "
                f"got {tuple(x.shape)} and {tuple(y.shape)}"
            )
        if not bool(torch.isfinite(x).all() & torch.isfinite(y).all()):
            self.dropped += 1
            warnings.warn(
                f"OnlineDataset: dropped a sample holding NaN/inf for the whole batch "
                f"({self.dropped} dropped so far)",
                RuntimeWarning,
                stacklevel=3,
            )
            return False
        return True

    def add(
        self,
        x: Tensor,
        y: Tensor,
        t: float = 0.0,
        std: Tensor | None = None,
        loo: Callable[[], Tensor] | None = None,
    ) -> bool:
        """Offer one sample per data set at time t.

        Args:
            x: the GP inputs (*batch_shape, p).
            y: the targets (*batch_shape, d).
            t: the sample's time [s].
            std: the current GPs' posterior std at x (*batch_shape,), max over the outputs,
                in units of the noise std; None before the GPs were conditioned on data.
                Only the ``variance`` policy uses it.
            loo: ``loo()`` -> the LOO variances of the stored points (*batch_shape, m)
                (:meth:`flockgp.gp.model.GPModel.loo_variance`); only ``variance`` uses it.

        Returns:
            True if a sample was stored in any data set, False if none was (the budget or
            time is up, the rule refused it, or it held a NaN/inf: then it is dropped for the
            whole batch, with a RuntimeWarning).

        Raises:
            ValueError: x or y of another shape.
        """
        if not self.acquiring(t) or not self._check(x, y):
            return False
        self._store(self._m, x, y, t)
        self._m += 1
        return True

    def _store(self, slot: int, x: Tensor, y: Tensor, t: float) -> None:
        self._X[..., slot, :] = x
        self._Y[..., slot, :] = y
        self._t[slot] = round(float(t), 9)
        self.accepted += 1
        self.version += 1

    def extend(self, X: Tensor, Y: Tensor) -> int:
        """Offer several samples in order, at time 0 (:meth:`add`).

        Args:
            X: GP inputs (*batch_shape, k, p).
            Y: targets (*batch_shape, k, d).

        Returns:
            How many were stored.
        """
        return sum(bool(self.add(X[..., j, :], Y[..., j, :])) for j in range(X.shape[-2]))

    def mark_switched(self) -> None:
        """The GPs were conditioned on the data as they are now (the learner calls this)."""


class Window(OnlineDataset):
    """The latest ``budget`` samples; nothing is stored after ``acquire_until`` s.

    A ring buffer: the k-th sample goes to slot k mod budget, the same slot in every data set.

    Args:
        batch_shape: leading shape, (n, B) in the loop's layout.
        input_dim: p, the number of GP input columns.
        output_dim: d, the number of outputs (one GP each).
        budget: the most samples held per data set.
        dtype: of the storage.
        device: of the storage; None: the CPU.
        acquire_until: the last sample time [s]; None: never stops (and switching then does
            not stop either).
    """

    policy = DataPolicy.window

    def __init__(
        self,
        batch_shape,
        input_dim: int,
        output_dim: int,
        budget: int,
        dtype: torch.dtype = torch.float64,
        device=None,
        acquire_until: float | None = 10.0,
    ):
        self.acquire_until = check_acquire_until(acquire_until)
        super().__init__(batch_shape, input_dim, output_dim, budget, dtype, device)
        self._k = 0  # samples stored so far

    @property
    def m(self) -> int:
        """Width of the data: min(samples stored, budget)."""
        return min(self._k, self.budget)

    @property
    def full(self) -> bool:
        """Whether ``budget`` samples were stored (later ones replace the oldest)."""
        return self._k >= self.budget

    def acquiring(self, t: float) -> bool:
        """Whether a sample at time t can still be stored.

        Args:
            t: the sample's time [s].

        Returns:
            Whether t <= ``acquire_until`` (to rounding).
        """
        return t <= self.acquire_until + 1e-9 * max(1.0, abs(t))

    def add(self, x, y, t=0.0, std=None, loo=None) -> bool:
        """Store one sample per data set in the oldest slot (:meth:`OnlineDataset.add`).

        Args:
            x: the GP inputs (*batch_shape, p).
            y: the targets (*batch_shape, d).
            t: the sample's time [s].
            std: unused.
            loo: unused.

        Returns:
            Whether the sample was stored (False past ``acquire_until`` or for NaN/inf).

        Raises:
            ValueError: x or y of another shape.
        """
        if not self.acquiring(t) or not self._check(x, y):
            return False
        self._store(self._k % self.budget, x, y, t)
        self._k += 1
        return True


class Variance(OnlineDataset):
    """Event-triggered data: store a sample where the GPs are uncertain (the module docstring).

    After Umlauft and Hirche (TAC 2020), per (agent, member) data set. Before the GPs have
    been conditioned on any data (``std`` None) every sample is stored. The posterior is the
    one of the last switch: samples stored since are not in it yet, and a slot written since
    the last switch is not replaced again before the next one (its LOO variance is not known).

    Args:
        batch_shape: leading shape, (n, B) in the loop's layout.
        input_dim: p, the number of GP input columns.
        output_dim: d, the number of outputs (one GP each).
        budget: the most samples held per data set.
        dtype: of the storage.
        device: of the storage; None: the CPU.
        threshold: store where the posterior std (latent, max over outputs) exceeds
            ``threshold`` times the measurement noise std.
        acquire_until: nothing is stored after it (seconds); None: the rule alone stops it.
        warmup: the first ``warmup`` samples of each data set (all of its first ``budget``,
            where ``warmup`` is larger) are stored whatever the rule says: hyperparameters
            fitted on a few nearly equal inputs can put the whole signal in the noise, and a
            posterior std that is then small everywhere would refuse every later sample.
        replace: which stored point a full data set replaces: ``"loo"``, the smallest
            leave-one-out variance (the point the others predict best, the most redundant);
            ``"oldest"``, the earliest sample; ``"largest_std"``, the largest leave-one-out
            variance (the point the others predict worst). Never a point written since the
            last switch.

    Raises:
        ParameterError: a threshold that is not positive, a bad ``acquire_until``, a warmup
            that is not an integer >= 0, an unknown ``replace`` (and :class:`OnlineDataset`'s).
    """

    #: the replacement rules of a full data set
    REPLACE = ("loo", "oldest", "largest_std")

    policy = DataPolicy.variance
    needs_posterior = True

    def __init__(
        self,
        batch_shape,
        input_dim: int,
        output_dim: int,
        budget: int,
        dtype: torch.dtype = torch.float64,
        device=None,
        threshold: float = 2.0,
        acquire_until: float | None = None,
        warmup: int = 5,
        replace: str = "loo",
    ):
        if replace not in self.REPLACE:
            raise ParameterError("replace", replace, f"must be one of {list(self.REPLACE)}")
        self.replace = replace
        self.threshold = check_positive("threshold", threshold)
        self.acquire_until = check_acquire_until(acquire_until)
        if isinstance(warmup, bool) or not isinstance(warmup, int) or warmup < 0:
            raise ParameterError("warmup", warmup, "must be an integer >= 0")
        self.warmup = warmup
        super().__init__(batch_shape, input_dim, output_dim, budget, dtype, device)
        self._count = torch.zeros(self.batch_shape, dtype=torch.long, device=self._X.device)
        self._tt = torch.full(
            (*self.batch_shape, self.budget), math.nan, dtype=torch.float64, device=self._X.device
        )
        # slots written since the last switch (their LOO variance is not known yet)
        self._fresh = torch.zeros(self._tt.shape, dtype=torch.bool, device=self._X.device)
        self._slots = torch.arange(self.budget, device=self._X.device)

    @property
    def m(self) -> int:
        """Width of the data: the most samples any data set holds."""
        return int(self._count.max())

    @property
    def full(self) -> bool:
        """Whether every data set holds ``budget`` samples."""
        return bool((self._count >= self.budget).all())

    @property
    def count(self) -> Tensor:
        """Valid samples per data set, (*batch_shape,) (a copy)."""
        return self._count.clone()

    @property
    def mask(self) -> Tensor | None:
        """Valid slots (*batch_shape, m): each data set's first count slots; None: all."""
        m = self.m
        valid = self._slots[:m] < self._count.unsqueeze(-1)
        return None if bool(valid.all()) else valid

    @property
    def times(self) -> Tensor:
        """Sample time of each slot, (*batch_shape, m); NaN at invalid slots."""
        return self._tt[..., : self.m]

    def acquiring(self, t: float) -> bool:
        """Whether a sample at time t can still be stored.

        Args:
            t: the sample's time [s].

        Returns:
            Whether t <= ``acquire_until`` (to rounding).
        """
        return t <= self.acquire_until + 1e-9 * max(1.0, abs(t))

    def add(self, x, y, t=0.0, std=None, loo=None) -> bool:
        """Store each data set's sample where its rule accepts it (:meth:`OnlineDataset.add`).

        A data set accepts where ``std`` exceeds ``threshold`` (or during its warmup, or
        without ``std``); a full one replaces the point that ``replace`` picks among those not
        written since the last switch (none such: it waits).

        Args:
            x: the GP inputs (*batch_shape, p).
            y: the targets (*batch_shape, d).
            t: the sample's time [s].
            std: the posterior std at x (*batch_shape,) in noise stds; None: accept all.
            loo: ``loo()`` -> the LOO variances (*batch_shape, m) of the stored points (not
                called where ``replace`` is ``"oldest"``).

        Returns:
            True if any data set stored its sample.

        Raises:
            ValueError: x or y of another shape, or a full data set without ``loo``.
        """
        if not self.acquiring(t) or not self._check(x, y):
            return False
        accept = torch.ones(self.batch_shape, dtype=torch.bool, device=self._X.device)
        if std is not None:
            warm = self._count < min(self.warmup, self.budget)
            accept = (std.to(self._X.device) > self.threshold) | warm
        full = self._count >= self.budget
        slot = self._count.clone()
        replace = accept & full
        if bool(replace.any()):
            # the lowest score goes: the LOO variance, the sample time, or minus the variance
            score = torch.full(self._tt.shape, math.inf, dtype=self._X.dtype, device=self._X.device)
            if self.replace == "oldest":
                score = self._tt.to(score).nan_to_num(math.inf)
            elif bool((replace.unsqueeze(-1) & ~self._fresh).any()):  # a slot that may go
                if loo is None:
                    raise ValueError("Variance.add: a full data set needs the LOO variances")
                known = loo().to(score)
                score[..., : known.shape[-1]] = known if self.replace == "loo" else -known
            score = score.masked_fill(self._fresh, math.inf)
            best, where = score.min(-1)
            accept = accept & ~(full & ~torch.isfinite(best))  # every slot is fresh: wait
            slot = torch.where(full, where, slot)
        if not bool(accept.any()):
            return False
        write = (self._slots == slot.unsqueeze(-1)) & accept.unsqueeze(-1)  # (n, B, budget)
        self._X[write] = x.unsqueeze(-2).expand_as(self._X)[write]
        self._Y[write] = y.unsqueeze(-2).expand_as(self._Y)[write]
        self._tt.masked_fill_(write, round(float(t), 9))
        self._fresh |= write
        self._count += accept & ~full
        self.accepted += accept
        self.version += 1
        return True

    def mark_switched(self) -> None:
        """The GPs were conditioned on the data as they are now: every slot's LOO is known."""
        self._fresh.zero_()


def check_partial(prefix: str, factory, given: dict) -> None:
    """Refuse a keyword of a partial that its target does not take or that the caller sets.

    A typo must not pass silently. A factory that is not a ``functools.partial``, or whose
    target takes ``**kwargs``, passes.

    Args:
        prefix: the config node's name, for the error (``data``, ``model``).
        factory: the factory, a ``functools.partial`` or anything else.
        given: the keywords the caller passes itself.

    Raises:
        ParameterError: ``<prefix>.<key>``, for such a keyword.
    """
    if not isinstance(factory, functools.partial):
        return
    params = inspect.signature(factory.func).parameters
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return
    name = getattr(factory.func, "__qualname__", factory.func)
    for key, value in factory.keywords.items():
        if key in given:
            raise ParameterError(f"{prefix}.{key}", value, "is set by the learner, not here")
        if key not in params:
            raise ParameterError(f"{prefix}.{key}", value, f"is not a parameter of {name}")


def make_dataset(factory, **kwargs) -> OnlineDataset:
    """The data set of the policy ``factory``.

    Args:
        factory: a data policy factory (a class of this module, or a Hydra partial of one);
            None: :class:`OnlineDataset` (``first``).
        **kwargs: the data set's shapes and storage (batch_shape, input_dim, output_dim,
            budget, dtype, device).

    Returns:
        The :class:`OnlineDataset`.

    Raises:
        ParameterError: ``data`` or ``data.<key>``: a non-callable factory, a keyword it does
            not take, a value it refuses, or a factory that makes something else.
    """
    if factory is None:
        return OnlineDataset(**kwargs)
    if not callable(factory):
        raise ParameterError("data", factory, "must be a data policy factory (Hydra `_partial_`)")
    check_partial("data", factory, kwargs)
    try:
        data = factory(**kwargs)
    except ParameterError as exc:
        raise ParameterError(f"data.{exc.param}", exc.value, exc.why) from None
    if not isinstance(data, OnlineDataset):
        raise ParameterError("data", factory, "did not make an OnlineDataset")
    return data
