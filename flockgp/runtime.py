"""How a run uses the machine: the intra-op thread policy and the memory checks (what a run
says is :mod:`flockgp.cli.messages`)."""

from __future__ import annotations

import os
import threading

import torch

from flockgp.errors import ParameterError

__all__ = [
    "AUTO_THREADS_MIN_STATES",
    "NUMBERS_PER_STATE",
    "STOP",
    "apply_threads",
    "available_bytes",
    "check_run_memory",
    "resolve_threads",
]

#: set while a run's loop is stopping after a SIGINT or SIGTERM
#: (:func:`flockgp.monitor.stop_on_interrupt`): work within a step that may run long, a
#: hyperparameter fit, ends at it, so that the loop stops within an iteration of the signal
STOP = threading.Event()

#: ``threads=auto`` takes every core from this many agent states (n x B) on, one thread
#: below: OpenMP's threads only pay for themselves on large tensors (docs/performance.md,
#: "Threads").
AUTO_THREADS_MIN_STATES = 65536


def resolve_threads(threads, states: int) -> int:
    """The intra-op thread count for ``threads`` and a run of ``states`` agent states.

    Args:
        threads: ``"auto"`` or a positive int; ``auto`` is every core from
            :data:`AUTO_THREADS_MIN_STATES` states on, else 1.
        states: n x B, the run's agent states.

    Returns:
        The thread count, >= 1.

    Raises:
        ParameterError: ``threads``, for anything but "auto" or a positive int.
    """
    if threads == "auto":
        return (os.cpu_count() or 1) if states >= AUTO_THREADS_MIN_STATES else 1
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ParameterError("threads", threads, "must be 'auto' or a positive integer")
    return threads


def apply_threads(threads, states: int) -> int:
    """Set torch's intra-op thread count by :func:`resolve_threads` (where it differs).

    Args:
        threads: ``"auto"`` or a positive int (:func:`resolve_threads`).
        states: n x B, the run's agent states.

    Returns:
        The thread count set.
    """
    count = resolve_threads(threads, states)
    if torch.get_num_threads() != count:
        torch.set_num_threads(count)
    return count


def available_bytes(device=None) -> int:
    """The memory of ``device``: the GPU's total memory, or the machine's physical memory.

    Args:
        device: a torch device or its name (``"cpu"``, ``"cuda:0"``); None: the CPU.

    Returns:
        The size in bytes.
    """
    device = torch.device(device or "cpu")
    if device.type == "cuda":
        return torch.cuda.get_device_properties(device).total_memory
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


#: the fewest numbers a run holds per agent state while it steps: the state, RK4's stages and
#: the law's intermediates over the edges (docs/performance.md has a nominal run's count); a
#: learner's GPs hold more
NUMBERS_PER_STATE = 64


def check_run_memory(sim, n: int, dim: int, variants: int) -> None:
    """Refuse a run whose states and records together would not fit in memory.

    Called before anything is built. A run of B scenarios of n agents holds at least
    :data:`NUMBERS_PER_STATE` numbers per agent state while it steps, and 8 arrays of
    (records, B, n, d) per variant (q, v, u, f, f_pred, f_std and the integrator's states).
    Where their sum is more than 80% of the device's memory
    (:func:`available_bytes`) the run is refused, naming ``record_every`` where two records
    (the first and last state) would fit, else ``batch``. A learner's GP matrices come on top
    (:func:`flockgp.gp.learner.check_memory`, as the learner is built).

    Args:
        sim: the run's :class:`flockgp.simulate.SimConfig` (steps, record_every, batch, dtype,
            device).
        n: the number of agents.
        dim: d, the space dimension.
        variants: the controller variants recorded in one process.

    Raises:
        ParameterError: ``batch`` or ``record_every``, where the run would not fit.
    """
    from flockgp.integrate import record_count

    records = record_count(sim.steps, sim.record_every)
    size = torch.finfo(sim.torch_dtype).bits // 8

    def need(records: int) -> int:  # bytes
        return size * sim.batch * n * (NUMBERS_PER_STATE + 8 * records * dim * variants)

    have = available_bytes(sim.device)
    if need(records) > 0.8 * have:
        few = need(min(records, 2)) <= 0.8 * have  # the first and last state only: it fits
        param, fix = ("record_every", "record less often") if few else ("batch", "lower the batch")
        runs = f"{variants} variants" if variants > 1 else "1 variant"
        fix += " or compare fewer variants" if variants > 1 else ""
        why = (
            f"{records} records of {runs} of {sim.batch} x {n} agents and their states would "
            f"need at least {need(records) / 2**30:.3g} GiB of {have / 2**30:.3g} GiB: {fix}"
        )
        raise ParameterError(param, getattr(sim, param), why)
