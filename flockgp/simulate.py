"""The run loop: integrate the closed loop, sample the learner's data, record, watch bounds.

One call simulates a batch of B scenarios at once: member 0 starts at the framework's
(q0, v0); members 1..B-1 start from seeded perturbations of it. The learner, if any, is the
controller's: the loop reaches it only through the controller.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from dataclasses import dataclass
from enum import Enum

import torch
from torch import Tensor

from flockgp.control import FlockingController, closed_loop
from flockgp.disturbances import Disturbance
from flockgp.errors import (
    ParameterError,
    check_choice,
    check_count,
    check_device,
    check_nonnegative,
    check_positive,
)
from flockgp.fused import compile_pays, loop_stepper
from flockgp.graphs import Framework
from flockgp.integrate import odeint_rk4, record_count
from flockgp.layout import batch_major, to_agent_major
from flockgp.monitor import Monitor, signal_held, stop_on_interrupt

__all__ = ["DType", "SimConfig", "SimResult", "check_initial_state", "initial_state", "simulate"]

log = logging.getLogger(__name__)


class DType(str, Enum):
    """Floating-point precision of a run."""

    float64 = "float64"
    float32 = "float32"


MAX_STEPS = 1e12  # RK4 steps of one run: far beyond any run, short of overflows


@dataclass
class SimConfig:
    """Horizon and numerics of a run (the ``sim`` config group).

    Attributes:
        T: horizon [s], a whole number of steps dt.
        dt: RK4 step [s], at most T.
        record_every: steps between records.
        batch: B, the number of scenarios simulated in one tensor batch.
        perturb_q: std of the initial positions' perturbation of members 1..B-1 [position].
        perturb_v: std of the initial velocities' perturbation of members 1..B-1 [velocity].
        max_state: a |q| or |v| beyond this marks the run diverged.
        device: "cpu" or "cuda[:k]".
        dtype: float64 or float32 (:class:`DType`).
        compile: run the steps as torch.compile'd chunks (:mod:`flockgp.fused`): true, false,
            or "auto", which compiles where even a cold compile pays
            (:func:`flockgp.fused.compile_pays`: long runs, fewer steps at large n*B).
        record_std: record the posterior std of mu (O(m^2) per GP and record, against the
            mean's O(m)); false leaves f_std zero and makes large learning batches cheaper.

    Raises:
        ParameterError: naming the field at fault (a value out of range, a device that is not
            cpu or an available cuda, a T that is not a whole number of steps).
    """

    T: float = 20.0
    dt: float = 1e-3
    record_every: int = 10
    batch: int = 1
    perturb_q: float = 20.0
    perturb_v: float = 2.0
    max_state: float = 1e8
    device: str = "cpu"
    dtype: DType = DType.float64
    compile: bool | str = "auto"
    record_std: bool = True

    def __post_init__(self):
        self.T = check_positive("T", self.T)
        self.dt = check_positive("dt", self.dt)
        self.max_state = check_positive("max_state", self.max_state)
        self.record_every = check_count("record_every", self.record_every)
        self.batch = check_count("batch", self.batch)
        self.perturb_q = check_nonnegative("perturb_q", self.perturb_q)
        self.perturb_v = check_nonnegative("perturb_v", self.perturb_v)
        self.dtype = check_choice("dtype", self.dtype, DType)
        if not isinstance(self.compile, bool) and self.compile != "auto":
            raise ParameterError("compile", self.compile, "must be true, false or auto")
        if not isinstance(self.record_std, bool):
            raise ParameterError("record_std", self.record_std, "must be true or false")
        check_device("device", self.device)
        if self.dt > self.T:
            raise ParameterError("dt", self.dt, f"is longer than T={self.T}")
        if self.T / self.dt > MAX_STEPS:  # a count of steps no run reaches, or inf
            key, value = ("dt", self.dt) if self.dt < 1e-6 else ("T", self.T)
            raise ParameterError(
                key, value, f"gives {self.T / self.dt:.3g} steps of dt (at most {MAX_STEPS:.0e})"
            )
        if abs(self.T / self.dt - round(self.T / self.dt)) > 1e-9 * max(1e3, self.T / self.dt):
            raise ParameterError("T", self.T, f"must be a whole number of steps dt={self.dt}")

    @property
    def steps(self) -> int:
        """The number of RK4 steps, T / dt."""
        return int(round(self.T / self.dt))

    def compiles(self, states: int) -> bool:
        """Whether a run of n*B ``states`` compiles its steps (``compile``; "auto" resolved).

        Args:
            states: n*B, the agents times the batch members.

        Returns:
            ``compile`` itself, or for "auto" :func:`flockgp.fused.compile_pays` of the run's
            steps and ``states``.
        """
        if self.compile == "auto":
            return compile_pays(self.steps, states)
        return bool(self.compile)

    @property
    def torch_dtype(self) -> torch.dtype:
        """``dtype`` as a torch dtype."""
        return getattr(torch, self.dtype.value)


@dataclass
class SimResult:
    """Recorded trajectory, batch-major: t (R,) and q, v, u, f_true, f_pred, f_std (R, B, n, d).

    f_pred = f_hat + mu and f_std (the std of mu) are zero where no model runs (f_std also
    where ``sim.record_std`` is false). Either stop ("diverged", "failed") keeps the records
    up to ``stopped_at``.

    Attributes:
        t: record times (R,) [s].
        q: positions (R, B, n, d).
        v: velocities (R, B, n, d).
        u: the control (R, B, n, d).
        f_true: the plant's force f (R, B, n, d).
        f_pred: the compensation f_hat + mu (R, B, n, d).
        f_std: the posterior std of mu (R, B, n, d).
        framework: the run's :class:`flockgp.graphs.Framework`.
        controller: the controller's name.
        status: "ok", "diverged" (NaN, inf or a state beyond max_state), "failed" (a
            numerical failure, described by ``error``) or "interrupted" (a SIGINT, which
            stops the loop after its step).
        stopped_at: the time of the stop [s], or None.
        error: what stopped the run, or None.
        steps: the RK4 steps taken.
        wall_time_s: the loop's wall time [s] (a compile's excluded).
        compiled: whether the loop ran compiled steps (:mod:`flockgp.fused`).
        compile_time_s: the compile's wall time [s]; 0.0 where none ran.
    """

    t: Tensor
    q: Tensor
    v: Tensor
    u: Tensor
    f_true: Tensor
    f_pred: Tensor
    f_std: Tensor
    framework: Framework
    controller: str
    status: str = "ok"
    stopped_at: float | None = None
    error: str | None = None
    steps: int = 0
    wall_time_s: float = 0.0
    compiled: bool = False
    compile_time_s: float = 0.0

    @property
    def diverged(self) -> bool:
        """Whether the run stopped at divergence."""
        return self.status == "diverged"

    @property
    def diverged_at(self) -> float | None:
        """The time of the divergence [s], None where the run did not diverge."""
        return self.stopped_at if self.diverged else None

    @property
    def steps_per_s(self) -> float:
        """Steps per second of wall time (NaN without a wall time)."""
        return self.steps / self.wall_time_s if self.wall_time_s > 0 else math.nan


def initial_state(fw: Framework, sim: SimConfig, seed: int = 0) -> Tensor:
    """The initial state of a batch, members >= 1 seeded perturbations of member 0's.

    Member 0 starts at the framework's (q0, v0); the others add Gaussians of std
    ``sim.perturb_q`` and ``sim.perturb_v``.

    Args:
        fw: the framework (its q0, v0 (n, d)).
        sim: the run's settings (batch, perturbations, dtype, device).
        seed: of the perturbations.

    Returns:
        Agent-major x0 = [q0, v0] (n, B, 2, d) of ``sim``'s dtype on its device.
    """
    q0 = fw.q0.to(torch.float64).expand(sim.batch, -1, -1).clone()
    v0 = fw.v0.to(torch.float64).expand(sim.batch, -1, -1).clone()
    if sim.batch > 1:
        g = torch.Generator().manual_seed(int(seed))
        shape = (sim.batch - 1, fw.n, fw.dim)
        q0[1:] += sim.perturb_q * torch.randn(shape, generator=g, dtype=torch.float64)
        v0[1:] += sim.perturb_v * torch.randn(shape, generator=g, dtype=torch.float64)
    return to_agent_major(q0, v0).to(dtype=sim.torch_dtype, device=sim.device)


def check_initial_state(framework: Framework, sim: SimConfig, seed: int = 0) -> None:
    """Refuse a ``max_state`` that the initial state already exceeds.

    Such a run would stop, diverged, at its first step: bad input, known before the run.

    Args:
        framework: the framework (its q0, v0).
        sim: the run's settings (its ``max_state``, batch and perturbations).
        seed: of the batch members' perturbations.

    Raises:
        ParameterError: ``max_state``, naming the initial state's largest |q| or |v| entry.
    """
    _check_max_state(initial_state(framework, sim, seed), sim)


def _check_max_state(x0: Tensor, sim: SimConfig) -> None:
    """:func:`check_initial_state` on the initial state x0 already made."""
    top = float(x0.abs().amax())
    if not top <= sim.max_state:
        raise ParameterError(
            "max_state",
            sim.max_state,
            f"is below the initial state's largest |q| or |v| entry, {top:.4g}: the run would "
            "stop, diverged, at its first step",
        )


def simulate(
    framework: Framework,
    controller: FlockingController,
    disturbance: Disturbance | None = None,
    sim: SimConfig | None = None,
    *,
    seed: int = 0,
    progress: bool | None = None,
    **settings,
) -> SimResult:
    """Simulate eq. (6) under ``controller`` with the true force ``disturbance``.

    Args:
        framework: the graph, its desired distances and the initial state.
        controller: the law; bound here to the run's batch, dtype and device (and its learner
            with it, :meth:`flockgp.control.FlockingController.bind`).
        disturbance: the plant's unknown force f; None: f = 0.
        sim: the run's :class:`SimConfig`; or give its fields as keywords (``T=5, batch=2``).
        seed: of the batch members' initial perturbations.
        progress: True shows a bar on a terminal and otherwise logs a line every 10% of the
            run (logger ``flockgp.simulate``, level INFO); None shows the bar only on a
            terminal and for a long run; False shows nothing.
        **settings: the fields of a :class:`SimConfig`, where ``sim`` is None.

    Returns:
        The recorded :class:`SimResult`, batch-major; its ``status`` tells how the run ended
        (a divergence or a numerical failure stops it, but raises nothing).

    Raises:
        ParameterError: ``sim`` and its fields both given, a field out of range, a framework
            that is not a Framework, a controller made for another framework, or a
            ``max_state`` below the initial state (:func:`check_initial_state`).
    """
    if sim is None:
        sim = SimConfig(**settings)
    elif settings:
        raise ParameterError(
            next(iter(settings)),
            settings[next(iter(settings))],
            "give either sim or its fields, not both",
        )
    if not isinstance(framework, Framework):
        raise ParameterError("framework", framework, "must be a Framework")
    same = controller.graph is framework or (
        (controller.graph.n, controller.graph.dim) == (framework.n, framework.dim)
        and torch.equal(controller.graph.edges, framework.edges)
        and torch.equal(controller.graph.distances, framework.distances)
    )
    if not same:
        raise ParameterError("controller", controller.name, "was made for another framework")
    learner = controller.learner
    if learner is not None and getattr(learner, "sample_times", None):
        raise ParameterError(
            "controller",
            controller.name,
            "its learner holds the data of an earlier run: make a new GPLearner for this one",
        )
    x0 = initial_state(framework, sim, seed)
    _check_max_state(x0, sim)  # before anything binds
    controller.bind(sim.batch, sim.torch_dtype, sim.device)
    steps = sim.steps
    n_rec = record_count(steps, sim.record_every)
    tty = sys.stderr.isatty()
    if progress is None:
        progress = "bar" if tty and steps >= 2000 else None
    elif progress:
        progress = "bar" if tty else "log"
    shape = (framework.n, sim.batch, framework.dim)
    mon = Monitor(controller, disturbance, sim, n_rec, shape, progress)
    field = closed_loop(controller, disturbance)
    stepper, compile_s = None, 0.0
    # compiled (and logged) before the clock starts; not for a loop that a held signal stops
    if sim.compiles(framework.n * sim.batch) and not signal_held():
        t0 = time.perf_counter()
        with torch.inference_mode():
            stepper = loop_stepper(field, controller, x0, sim.dt, mon.periods())
        compile_s = time.perf_counter() - t0
        mon.start_clock()
    t0 = time.perf_counter()
    # inference_mode is a little lighter per op than no_grad; a learner leaves it to refit and
    # stores samples in place into tensors it made outside.
    with torch.inference_mode(), stop_on_interrupt(mon):
        mon.record(x0)
        ts, xs = odeint_rk4(field, x0, 0.0, sim.dt, steps, None, sim.record_every, mon, stepper)
    wall = time.perf_counter() - t0
    if mon.bar is not None:
        mon.bar.close()
    r = min(mon.r, len(ts))
    # the steps taken: to the stop where the run stopped early (past its last record)
    done = steps if mon.stopped_at is None else int(round(mon.stopped_at / sim.dt))
    if mon.status == "diverged":  # keep what was recorded before the bound was crossed
        good = torch.isfinite(xs).flatten(1).all(1) & (xs.abs().flatten(1).amax(1) <= sim.max_state)
        # the initial record is always kept (within the bound: check_initial_state)
        r = max(1, min(r, int(good.long().cumprod(0).sum())))

    def out(buf: Tensor) -> Tensor:  # (R, n, B, d) -> (R, B, n, d)
        return batch_major(buf[:r], dim=1).contiguous()

    return SimResult(
        t=ts[:r],
        q=out(xs[:, :, :, 0]),
        v=out(xs[:, :, :, 1]),
        u=out(mon.u),
        f_true=out(mon.f_true),
        f_pred=out(mon.f_pred),
        f_std=out(mon.f_std),
        framework=framework,
        controller=controller.name,
        status=mon.status,
        stopped_at=mon.stopped_at,
        error=mon.error,
        steps=done,
        wall_time_s=wall,
        compiled=stepper is not None,
        compile_time_s=compile_s,
    )
