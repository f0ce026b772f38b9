"""The run loop's per-step callback (:func:`flockgp.simulate.simulate`): it samples the learner's
data, records the signals at the recorded states, shows progress and stops the run at divergence
or a numerical failure."""

from __future__ import annotations

import logging
import signal
import threading
import time
from contextlib import contextmanager

import torch
from torch import Tensor

from flockgp.errors import Interrupted, NumericalError
from flockgp.runtime import STOP

__all__ = [
    "STOP_SIGNALS",
    "Monitor",
    "hold_interrupts",
    "left_signal",
    "signal_held",
    "stop_on_interrupt",
]

log = logging.getLogger("flockgp.simulate")  # the run's progress lines, as simulate() documents


class Monitor:
    """The run loop's per-step callback: sampling, recording, stopping.

    It samples the learner's data, records u, f, f_hat + mu and its std at the recorded
    states, and stops the run at divergence or a numerical failure. ``monitor(k, t, x)``
    (the callback of :func:`flockgp.integrate.odeint_rk4`, after step k at time t on the
    agent-major state x (n, B, 2, d)) returns True to stop the loop. The records are
    agent-major buffers (R, n, B, d): ``u``, ``f_true``, ``f_pred``, ``f_std``; ``r`` counts
    those written. ``status`` ("ok", "diverged", "failed", "interrupted"), ``stopped_at`` and
    ``error`` describe how the run ended.

    Args:
        controller: the run's :class:`flockgp.control.FlockingController` (its learner, if
            any, is sampled every ``learner.sample_every`` s).
        disturbance: the plant's :class:`flockgp.disturbances.Disturbance`, or None (f = 0).
        sim: the run's :class:`flockgp.simulate.SimConfig`.
        n_rec: R, the number of records (:func:`flockgp.integrate.record_count`).
        shape: (n, B, d), the shape of one record.
        progress: "bar" (a tqdm bar), "log" (a log line every 10% of the run, at most one
            every 5 s) or None (nothing).
    """

    def __init__(self, controller, disturbance, sim, n_rec: int, shape, progress):
        self.c, self.dist, self.sim = controller, disturbance, sim
        z = dict(dtype=sim.torch_dtype, device=sim.device)
        # agent-major (R, n, B, d) buffers; the result is made batch-major once, at the end
        self.u, self.f_true, self.f_pred, self.f_std = (
            torch.zeros(n_rec, *shape, **z) for _ in range(4)
        )
        self.r = 0
        self.status, self.stopped_at, self.error = "ok", None, None
        self.interrupted: int | None = None  # the signal that stops the loop (SIGINT, SIGTERM)
        self.check_every = min(sim.record_every, 100)
        learner = controller.learner
        if learner is not None:  # a whole number of steps, or refused
            from flockgp.gp.learner import sample_steps

            self.sample_steps = sample_steps(learner.sample_every, sim.dt)
        else:
            self.sample_steps = 0
        self.bar, self.log_every = None, 0
        if progress == "bar":
            from tqdm.auto import tqdm

            self.bar = tqdm(total=sim.steps, desc=controller.name, unit="step", leave=False)
            self.bar_every = max(1, sim.steps // 200)
        elif progress == "log":  # a log, a notebook, a cluster job: a line every 10%, 5 s apart
            self.log_every, self.started = max(1, sim.steps // 10), time.perf_counter()
            self.logged = self.started

    def start_clock(self) -> None:
        """Time the progress lines from now (called after a compile: :mod:`flockgp.fused`)."""
        self.started = self.logged = time.perf_counter()
        if self.bar is not None:
            self.bar.reset(total=self.sim.steps)

    def _log_progress(self, k: int, t: float) -> None:
        now = time.perf_counter()
        if now - self.logged < 5.0:
            return
        self.logged = now
        rate = k / max(now - self.started, 1e-9)
        log.info(
            "%s: t = %.4g / %.4g s, %.0f steps/s, %.0f s left",
            self.c.name,
            t,
            self.sim.T,
            rate,
            (self.sim.steps - k) / rate,
        )

    def periods(self) -> tuple[int, ...]:
        """The step periods at whose multiples (and at the last step) the callback acts.

        A loop may call the callback only there (:mod:`flockgp.fused`).

        Returns:
            (record_every, check_every, sample_steps, bar_every, log_every), in steps; 0 for
            a period that does not apply (no learner, no bar, no log).
        """
        bar = self.bar_every if self.bar is not None else 0
        return (self.sim.record_every, self.check_every, self.sample_steps, bar, self.log_every)

    def force(self, x: Tensor) -> Tensor:
        """The plant's force f at the state.

        Args:
            x: agent-major state (n, B, 2, d).

        Returns:
            f (n, B, d), a new contiguous tensor (zeros without a disturbance).
        """
        if self.dist is None:
            return torch.zeros_like(x[:, :, 1], memory_format=torch.contiguous_format)
        return self.dist.from_state(x)

    def record(self, x: Tensor, f: Tensor | None = None) -> None:
        """Write the next record: u, f, f_hat + mu and its std at the state x.

        Args:
            x: agent-major state (n, B, 2, d).
            f: the plant's force at x (n, B, d) where the caller has it; None: computed.
        """
        f = self.force(x) if f is None else f
        u, comp, std = self.c.act(x, f, with_std=self.sim.record_std)
        r = self.r
        self.u[r], self.f_true[r] = u, f
        if comp is not None:
            self.f_pred[r] = comp
        if std is not None:
            self.f_std[r] = std
        self.r += 1

    def __call__(self, k: int, t: float, x: Tensor) -> bool:
        if self.interrupted is not None:
            self.status, self.stopped_at = "interrupted", round(t, 9)
            self.error = f"a {signal.Signals(self.interrupted).name}"
            return True
        sample = self.sample_steps and k % self.sample_steps == 0
        recorded = k % self.sim.record_every == 0 or k == self.sim.steps
        f = self.force(x) if sample or recorded else None
        if sample:
            learner = self.c.learner
            learner.measure(t, x, self.c.learning_target(x, f))
            try:
                learner.maybe_switch(t)
            except NumericalError as exc:
                self.status, self.stopped_at, self.error = "failed", round(t, 9), str(exc)
                return True
        if recorded:
            self.record(x, f)
        if recorded or k % self.check_every == 0:
            a = x.abs().max()
            if not bool(torch.isfinite(a)) or float(a) > self.sim.max_state:
                self.status, self.stopped_at = "diverged", round(t, 9)
                finite = bool(torch.isfinite(a))
                self.error = (
                    f"|q| or |v| > max_state={self.sim.max_state:g}"
                    if finite
                    else ("the state is not finite")
                )
                return True
        if self.bar is not None and k % self.bar_every == 0:
            self.bar.update(self.bar_every)
        if self.log_every and k % self.log_every == 0 and k < self.sim.steps:
            self._log_progress(k, t)
        return False


#: the signals that stop a run and keep what it recorded: Ctrl-C, and a scheduler's time limit
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def _on_signals(handler):
    """``handler`` for :data:`STOP_SIGNALS` while the block runs, the earlier handlers back and
    :data:`flockgp.runtime.STOP` clear after; in the main thread only (elsewhere Python
    delivers no signal, and nothing is installed)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        STOP.clear()  # after the handlers: a signal in between cannot set it for later runs


@contextmanager
def stop_on_interrupt(monitor: Monitor):
    """While the loop runs, a first SIGINT (Ctrl-C) or SIGTERM stops it after its step.

    The run then ends with status "interrupted" and keeps what it recorded; a hyperparameter
    fit in progress ends at its next iteration (:data:`flockgp.runtime.STOP`), so a long fit
    does not hold the stop back. A second signal raises :class:`flockgp.errors.Interrupted`
    at once. A signal that :func:`hold_interrupts` held before the loop stops it after its
    first step. Outside the main thread (where Python delivers no signal) this does nothing.

    Args:
        monitor: the loop's :class:`Monitor`, whose ``interrupted`` the handler sets to the
            signal's number.

    Yields:
        None, with the handlers installed; the earlier handlers are back after.
    """

    def handler(signum, frame):
        if monitor.interrupted is not None:
            raise Interrupted(signum)
        monitor.interrupted = signum
        STOP.set()  # a fit in progress ends at its next iteration

    if _HELD and threading.current_thread() is threading.main_thread():
        monitor.interrupted = _HELD.pop()  # held between loops: this loop stops at once
    with _on_signals(handler):
        yield


#: the signal that :func:`hold_interrupts` holds for the next loop (at most one)
_HELD: list[int] = []
#: a held signal that no loop took: the run finished first (:func:`left_signal`)
_LEFT: list[int] = []


def signal_held() -> bool:
    """Whether a signal is held for the next loop (:func:`hold_interrupts`).

    That loop stops after its first step, so a caller may skip work before it (a compile).

    Returns:
        True where a first SIGINT or SIGTERM is held.
    """
    return bool(_HELD)


def left_signal() -> int | None:
    """The signal that the last :func:`hold_interrupts` held and no loop took, once.

    The run had finished before a loop could stop on it (a signal in the last variant's
    guarantee); the caller keeps what the run made and then stops as the signal asks (a sweep
    is not to run its next job).

    Returns:
        The signal's number, or None; a second call returns None.
    """
    return _LEFT.pop() if _LEFT else None


class _Hold:
    """What :func:`hold_interrupts` yields: ``arm()`` starts holding."""

    def __init__(self):
        self.armed = False

    def arm(self) -> None:
        """Hold a first signal from now on (something finished that a stop must keep)."""
        self.armed = True


@contextmanager
def hold_interrupts():
    """Between the loops of a run, a first SIGINT or SIGTERM stops the next loop at once.

    Once armed (``arm()`` on the yielded object, after a first loop finished), a first signal
    between a run's loops (its variants, and the guarantee after a learning loop) is held for
    the next loop, which then stops after its first step with status "interrupted"
    (:func:`stop_on_interrupt`): the variants that finished before it are kept, not lost to a
    KeyboardInterrupt. Before ``arm()``, and for a second signal, it raises
    :class:`flockgp.errors.Interrupted` at once (nothing to keep, or a user who insists). A
    signal held when no loop follows is left for :func:`left_signal`: the run had finished,
    and its caller stops after keeping it. Outside the main thread (where Python delivers no
    signal) this does nothing.

    Yields:
        An object whose ``arm()`` starts holding, with the handlers installed; the earlier
        handlers are back after.
    """
    hold = _Hold()

    def handler(signum, frame):
        if _HELD or not hold.armed:
            raise Interrupted(signum)
        _HELD.append(signum)

    _LEFT.clear()
    try:
        with _on_signals(handler):
            yield hold
    finally:
        _LEFT[:] = _HELD[:1]
        _HELD.clear()
