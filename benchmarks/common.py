"""What every benchmark shares: the result row, the machine description and the timers.

A benchmark module exposes ``run(size) -> list[Row]``, with ``size`` one of ``"tiny"`` (the
tests: seconds, numbers meaningless), ``"quick"`` and ``"full"``
(the figures of docs/performance.md).
``python -m benchmarks`` collects every module's rows into ``benchmarks/results.json`` and
``benchmarks/results.md``.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import torch

SIZES = ("tiny", "quick", "full")


@dataclass
class Row:
    """One measurement, beside the peer measured in the same run where there is one.

    ``ratio`` is how many times faster (or smaller) flockgp is than the peer: above 1 means
    flockgp wins, whichever way the metric points.
    """

    benchmark: str
    case: str
    metric: str  # the unit, e.g. "steps/s", "agent-steps/s", "ms/step", "s", "MiB"
    flockgp: float
    higher_is_better: bool
    peer: str | None = None
    peer_value: float | None = None
    target: str | None = None  # e.g. ">= 100x", "< 1 s"
    met: bool | None = None
    notes: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def ratio(self) -> float | None:
        if self.peer_value is None or not self.peer_value or not self.flockgp:
            return None
        r = self.flockgp / self.peer_value
        return r if self.higher_is_better else 1.0 / r

    def as_dict(self) -> dict:
        return {**asdict(self), "ratio": self.ratio}


def unavailable(benchmark: str, case: str, peer: str, exc: Exception, target: str | None = None,
                higher_is_better: bool = True) -> Row:  # fmt: skip
    """The row of a peer that could not be run here (its extra is missing, or it fails on
    import): it says so, with the install line, instead of a crash; no comparison is made."""
    return Row(
        benchmark=benchmark,
        case=case,
        metric="-",
        flockgp=float("nan"),
        higher_is_better=higher_is_better,
        peer=peer,
        target=target,
        notes=f"{peer} not available here: {type(exc).__name__}: {exc} "
        "(pip install -e '.[bench]'); no comparison made.",
    )


def check_size(size: str) -> str:
    if size not in SIZES:
        raise ValueError(f"size={size!r}: must be one of {', '.join(SIZES)}")
    return size


def pick(size: str, tiny, quick, full):
    """The value for this size."""
    return {"tiny": tiny, "quick": quick, "full": full}[check_size(size)]


def machine() -> dict:
    """What the numbers were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    info = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "platform": platform.platform(),
    }
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def median_time(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in seconds over ``repeats`` calls, after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def rk4_rate(field, x0: torch.Tensor, steps: int, repeats: int = 3, dt: float = 1e-3) -> float:
    """Median RK4 steps/s of ``field`` from x0, in inference mode as simulate() runs a loop."""
    from flockgp.integrate import rk4_step

    def loop():
        y = x0.clone()
        for k in range(steps):
            y = rk4_step(field, k * dt, y, dt)

    with torch.inference_mode():
        return steps / median_time(loop, repeats)


def spawn(module: str, *args) -> dict:
    """``python -m benchmarks.<module> --point ARGS...`` in its own process (so that its
    memory peak is its own), and the JSON object that its last line of output prints."""
    cmd = [sys.executable, "-m", f"benchmarks.{module}", "--point", *map(str, args)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def peak_rss_mib() -> float:
    """This process's own peak resident memory so far, in MiB.

    Linux's high-water mark of the process's address space (``VmHWM`` in /proc/self/status),
    which starts afresh at exec. Not ``getrusage``'s ``ru_maxrss``: Linux carries it across
    exec from the forking process, so that a point spawned by a runner that once held 5 GB
    reported 5 GB whatever its own peak (``tests/benchmarks/test_common.py``). Where there is
    no /proc (macOS), ``ru_maxrss`` (bytes there), which may include the parent's.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024.0


def fmt(value: float | None) -> str:
    """A number as a table shows it: 3 significant digits, exponents as 3.2e6."""
    if value is None:
        return ""
    if value != 0 and (abs(value) >= 1e6 or abs(value) < 1e-3):
        mant, exp = f"{value:.2e}".split("e")
        return f"{float(mant):.3g}e{int(exp)}"
    return f"{value:.0f}" if abs(value) >= 1000 else f"{value:.3g}"


def markdown(rows: list[Row]) -> str:
    """The rows as one markdown table."""
    out = ["| benchmark | case | flockgp | peer | ratio | target | met |", "|---" * 7 + "|"]
    for r in rows:
        peer = f"{r.peer}: {fmt(r.peer_value)}" if r.peer else ""
        ratio = f"{r.ratio:.3g}x" if r.ratio is not None else ""
        met = {True: "yes", False: "no", None: ""}[r.met]
        out.append(
            f"| {r.benchmark} | {r.case} | {fmt(r.flockgp)} {r.metric} | {peer} | {ratio} | "
            f"{r.target or ''} | {met} |"
        )
    return "\n".join(out) + "\n"


def print_rows(rows: list[Row]) -> None:
    print(markdown(rows))
    for r in rows:
        if r.notes:
            print(f"- {r.benchmark}, {r.case}: {r.notes}")
