"""A whole learning run of a large flock: 10,000 agents on a 3D Henneberg graph, each with its
own sparse GPs (SGPR, M = 50 inducing points, 3 GPs per agent: 30,000 GPs), 1,000 RK4 steps
at dt = 1e-3 (T = 1 s) with the default sampling (every 25 ms) and switches (every 50 ms).
At M = 50 the sparse kinds refit their hyperparameters and inducing points when the data grew
by 25% (``flockgp.gp.sparse.REFIT_GROWTH``), so the run's 20 switches are 10 fits of 30,000
GPs, in chunks of agents (``flockgp.gp.model.GPModel.chunks``); the others rebuild the
posterior at the last hyperparameters.
Reported: the process's peak resident memory (target: under 4 GB) and the run's wall time, of
which the fits.

The run is in its own process, so that its memory peak is its own.

    python -m benchmarks.big_learning [--size quick|full]    (full: about 8 minutes here)
"""

from __future__ import annotations

import json
import sys
import time

from benchmarks.common import Row, peak_rss_mib, pick, spawn

TARGET_MIB = 4096
TARGET_S = 500  # the whole 10,000-agent, 1,000-step run


def run_once(n: int, steps: int, model: str) -> dict:
    """A whole learning run (sampling, switches, fits) of n agents in 3D, ``steps`` RK4 steps,
    in this process."""
    from flockgp.run import compose, run_variants

    over = ["graph=henneberg", f"graph.n={n}", "graph.dim=3", "disturbance=none", f"gp={model}",
            f"sim.T={steps * 1e-3:g}", "sim.dt=1e-3", "compare=[]", "figures=false",
            "threads=1", "~bound"]  # fmt: skip
    t0 = time.perf_counter()
    runs = run_variants(compose(["controller=learning"] + over))
    wall = time.perf_counter() - t0
    m = runs["learning"].metrics
    return {"n": n, "steps": steps, "model": model, "wall_s": wall, "loop_s": m["wall_time_s"],
            "fit_time_s": m["gp"]["fit_time_s"], "fits": m["gp"]["fits"],
            "peak_mib": peak_rss_mib()}  # fmt: skip


def run(size: str) -> list[Row]:
    n, steps = pick(size, (50, 60), (10_000, 100), (10_000, 1000))
    p = spawn("big_learning", n, steps, "sgpr")
    case = f"learning run, n = {n} (3D), SGPR, {steps} steps"
    fits = f"{p['fits']} fit{'s' if p['fits'] != 1 else ''}"
    notes = f"{fits} of {3 * n} GPs, {p['fit_time_s']:.0f} s of the {p['wall_s']:.0f} s"
    return [
        Row("big_learning", f"{case}: peak memory", "MiB", p["peak_mib"], False,
            target=f"< {TARGET_MIB} MiB peak", met=p["peak_mib"] < TARGET_MIB, extra=p),
        Row("big_learning", f"{case}: wall time", "s", p["wall_s"], False, notes=notes,
            target=f"< {TARGET_S} s" if n == 10_000 and steps == 1000 else None,
            met=p["wall_s"] < TARGET_S if n == 10_000 and steps == 1000 else None),
    ]  # fmt: skip


if __name__ == "__main__":
    if "--point" in sys.argv:
        i = sys.argv.index("--point")
        n, steps, model = sys.argv[i + 1 : i + 4]
        print(json.dumps(run_once(int(n), int(steps), model)))
    else:
        from benchmarks.common import print_rows

        size = sys.argv[sys.argv.index("--size") + 1] if "--size" in sys.argv else "quick"
        print_rows(run(size))
