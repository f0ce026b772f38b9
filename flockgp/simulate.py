"""The run loop: integrate the closed loop, sample GP data, refit at switches, record.

One call simulates a batch of B scenarios at once: member 0 starts at the framework's
(q0, v0); members 1..B-1 start from seeded perturbations of it.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import torch

from flockgp.control import FlockingController, closed_loop, from_agent_major, to_agent_major
from flockgp.disturbances import Disturbance
from flockgp.errors import FlockConfigError, check_positive
from flockgp.graphs import Framework
from flockgp.integrate import odeint_rk4, record_count

__all__ = ["SimConfig", "SimResult", "simulate", "initial_state"]

DTYPES = {"float64": torch.float64, "float32": torch.float32}


@dataclass
class SimConfig:
    """Horizon and numerics of a run (the `sim` config group).

    Attributes:
        T: horizon [s]. dt: RK4 step [s]. record_every: steps between records.
        batch: number of scenarios simulated in one tensor batch.
        perturb_q, perturb_v: std of the initial-state perturbation of members 1..B-1.
        max_state: a |q| or |v| beyond this marks the run diverged.
        device, dtype: "cpu" / "cuda", "float64" / "float32".
    """

    T: float = 20.0
    dt: float = 1e-3
    record_every: int = 10
    batch: int = 1
    perturb_q: float = 20.0
    perturb_v: float = 2.0
    max_state: float = 1e8
    device: str = "cpu"
    dtype: str = "float64"

    def __post_init__(self):
        self.T = check_positive("sim.T", self.T)
        self.dt = check_positive("sim.dt", self.dt)
        self.max_state = check_positive("sim.max_state", self.max_state)
        for key in ("record_every", "batch"):
            val = getattr(self, key)
            if int(val) != val or val < 1:
                raise FlockConfigError(f"sim.{key}", val, "must be a positive integer")
            setattr(self, key, int(val))
        for key in ("perturb_q", "perturb_v"):
            if not getattr(self, key) >= 0:
                raise FlockConfigError(f"sim.{key}", getattr(self, key), "must be >= 0")
        if self.dtype not in DTYPES:
            raise FlockConfigError("sim.dtype", self.dtype, f"must be one of {list(DTYPES)}")
        if str(self.device).startswith("cuda") and not torch.cuda.is_available():
            raise FlockConfigError("sim.device", self.device, "CUDA is not available here")
        if self.dt > self.T:
            raise FlockConfigError("sim.dt", self.dt, f"is longer than sim.T={self.T}")

    @property
    def steps(self) -> int:
        return int(round(self.T / self.dt))

    @property
    def torch_dtype(self) -> torch.dtype:
        return DTYPES[self.dtype]


@dataclass
class SimResult:
    """Recorded trajectory: t (R,) and q, v, u, f_true, f_pred, f_std of shape (R, B, n, d)."""

    t: torch.Tensor
    q: torch.Tensor
    v: torch.Tensor
    u: torch.Tensor
    f_true: torch.Tensor
    f_pred: torch.Tensor
    f_std: torch.Tensor
    framework: Framework
    controller: str
    diverged: bool = False
    diverged_at: float | None = None
    steps: int = 0
    wall_time_s: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.wall_time_s if self.wall_time_s > 0 else math.nan


def initial_state(fw: Framework, sim: SimConfig, seed: int = 0) -> torch.Tensor:
    """Agent-major x0 = [q0, v0] of shape (n, B, 2, d); members >= 1 are seeded perturbations."""
    dtype, dev = sim.torch_dtype, sim.device
    q0 = fw.q0.to(torch.float64).expand(sim.batch, -1, -1).clone()
    v0 = fw.v0.to(torch.float64).expand(sim.batch, -1, -1).clone()
    if sim.batch > 1:
        g = torch.Generator().manual_seed(int(seed))
        shape = (sim.batch - 1, fw.n, fw.dim)
        q0[1:] += sim.perturb_q * torch.randn(shape, generator=g, dtype=torch.float64)
        v0[1:] += sim.perturb_v * torch.randn(shape, generator=g, dtype=torch.float64)
    return to_agent_major(q0, v0).to(dtype=dtype, device=dev)


class _Observer:
    """Records u, f_true, f_pred, f_std at the recorded states; samples data; watches bounds."""

    def __init__(self, controller, disturbance, learner, sim, n_rec, shape, progress):
        self.c, self.dist, self.learner, self.sim = controller, disturbance, learner, sim
        z = dict(dtype=sim.torch_dtype, device=sim.device)
        self.u, self.f_true, self.f_pred, self.f_std = (
            torch.zeros(n_rec, *shape, **z) for _ in range(4)
        )
        self.r = 0
        self.diverged_at = None
        self.check_every = min(sim.record_every, 100)
        self.sample_steps = (
            max(1, int(round(learner.sample_every / sim.dt))) if learner is not None else 0
        )
        self.bar = None
        if progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=sim.steps, desc=controller.name, unit="step", leave=False)
            self.bar_every = max(1, sim.steps // 200)

    def observe(self, x: torch.Tensor, with_std: bool = True):
        """u, f, f_pred (= f_hat + mu) and f_std, each (n, B, d), at the state x (n, B, 2, d).

        The posterior variance is computed only ``with_std`` (at recorded steps)."""
        f = self.dist.from_state(x) if self.dist is not None else torch.zeros_like(x[:, :, 0])
        u = self.c.feedback(x)
        std = None
        if self.c.learn:
            q, v = from_agent_major(x)
            if with_std:
                mu, std = self.learner.mean_std(q, v)
                std = std.transpose(0, 1)
            else:
                mu = self.learner.mean(q, v)
            mu = mu.transpose(0, 1)
            pred = mu + f if self.c.model == "oracle" else mu
        else:
            pred = f if self.c.model == "oracle" else None
        if pred is not None:
            u = u - pred
        return u, f, pred, std

    def record(self, x: torch.Tensor):
        u, f, pred, std = self.observe(x)
        r = self.r
        self.u[r], self.f_true[r] = u.transpose(0, 1), f.transpose(0, 1)
        if pred is not None:
            self.f_pred[r] = pred.transpose(0, 1)
        if std is not None:
            self.f_std[r] = std.transpose(0, 1)
        self.r += 1

    def __call__(self, k: int, t: float, x: torch.Tensor) -> bool:
        if self.sample_steps and k % self.sample_steps == 0:
            u, f, _, _ = self.observe(x, with_std=False)
            acc = u + f  # v' of eq. (double)
            f_hat = f if self.c.model == "oracle" else 0.0
            y = (acc - f_hat - u).transpose(0, 1)  # eq. (for:dataset), (B, n, d)
            self.learner.measure(t, *from_agent_major(x), y)
            self.learner.maybe_switch(t)
        recorded = k % self.sim.record_every == 0 or k == self.sim.steps
        if recorded:
            self.record(x)
        if recorded or k % self.check_every == 0:
            a = x.abs().max()
            if not bool(torch.isfinite(a)) or float(a) > self.sim.max_state:
                self.diverged_at = t
                return True
        if self.bar is not None and k % self.bar_every == 0:
            self.bar.update(self.bar_every)
        return False


def simulate(
    framework: Framework,
    controller: FlockingController,
    disturbance: Disturbance | None,
    sim: SimConfig,
    learner=None,
    seed: int = 0,
    progress: bool | None = None,
) -> SimResult:
    """Simulate eq. (double) under ``controller`` with the true force ``disturbance``.

    ``progress=None`` shows a bar only when stderr is a terminal and the run is long.
    """
    dtype, dev = sim.torch_dtype, sim.device
    if disturbance is not None:
        disturbance.bind(framework.n, framework.dim, dtype, dev)
    x0 = initial_state(framework, sim, seed)
    steps = sim.steps
    n_rec = record_count(steps, sim.record_every)
    if progress is None:
        progress = sys.stderr.isatty() and steps >= 2000
    shape = (sim.batch, framework.n, framework.dim)
    obs = _Observer(controller, disturbance, learner, sim, n_rec, shape, progress)
    field = closed_loop(controller, disturbance)
    t0 = time.perf_counter()
    # inference_mode is a little lighter per op than no_grad; a learner leaves it to refit
    # (GPLearner._refit) and stores samples in place into tensors it made outside.
    with torch.inference_mode():
        obs.record(x0)
        ts, xs = odeint_rk4(field, x0, 0.0, sim.dt, steps, None, sim.record_every, obs)
    wall = time.perf_counter() - t0
    if obs.bar is not None:
        obs.bar.close()
    r = obs.r
    done = int(round(float(ts[-1]) / sim.dt))
    if obs.diverged_at is not None:  # keep what was recorded before the bound was crossed
        good = torch.isfinite(xs).flatten(1).all(1) & (xs.abs().flatten(1).amax(1) <= sim.max_state)
        r = int(good.long().cumprod(0).sum())
    ts, xs = ts[:r], xs[:r]
    return SimResult(
        t=ts,
        q=xs[:, :, :, 0].transpose(1, 2).contiguous(),
        v=xs[:, :, :, 1].transpose(1, 2).contiguous(),
        u=obs.u[:r],
        f_true=obs.f_true[:r],
        f_pred=obs.f_pred[:r],
        f_std=obs.f_std[:r],
        framework=framework,
        controller=controller.name,
        diverged=obs.diverged_at is not None,
        diverged_at=obs.diverged_at,
        steps=done,
        wall_time_s=wall,
    )
