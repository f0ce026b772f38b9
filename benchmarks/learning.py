"""Whole learning runs on the tetrahedron (exact GP), beside the nominal run of the same
scenario.

(a) The 20 s run at B = 1 (20,000 RK4 steps, budget 200): its wall time and its ratio to the
    nominal run.
(c) The same B = 1 run compiled (``sim.compile=true``: the loop in torch.compile'd chunks, the
    posterior padded to the budget so that no switch recompiles): its loop beside the eager
    loop, its compile with inductor's cache warm and cold (a fresh cache in a subprocess), and
    the run length from which each compile pays (``sim.compile=auto``'s threshold).
(b) A large batch, B = 1024 scenarios (12,288 GPs), budget 100, T = 6 s: the whole run (fill
    phase: posterior switches every 50 ms, hyperparameter fits at each doubling of the data)
    and the loop's speed once the budget is full, in agent-steps/s. With ``gp.fit.members=1``
    the fits run on member 0's data only and every member takes its hyperparameters; with
    ``sim.record_std=false`` the records skip the posterior std (O(m^2) per GP).

    python -m benchmarks.learning [--size quick]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

from benchmarks.common import Row, pick, rk4_rate
from flockgp.control import closed_loop
from flockgp.layout import to_agent_major
from flockgp.run import build, compose, run_variants

TETRA = ["graph=tetra", "controller=learning", "gp=exact", "figures=false", "sim.dt=1e-3"]
EAGER = ["sim.compile=false"]  # the rows of (a) and (b): the eager loop


def _single(T: float, budget: int, repeats: int) -> list[Row]:
    cfg = compose(TETRA + EAGER + [f"sim.T={T}", f"gp.budget={budget}", "compare=[nominal]"])
    walls: dict[str, list[float]] = {"learning": [], "nominal": []}
    fits = []
    for _ in range(repeats):
        runs = run_variants(cfg)
        for name, r in runs.items():
            walls[name].append(r.metrics["wall_time_s"])
        fits.append(runs["learning"].metrics["gp"]["fit_time_s"])
    learn, nom = sorted(walls["learning"])[repeats // 2], sorted(walls["nominal"])[repeats // 2]
    fit = sorted(fits)[repeats // 2]
    case = f"tetra learning run, B = 1, T = {T:g} s, budget {budget}"
    notes = f"of which hyperparameter fits {fit:.2f} s"
    return [
        Row("learning", case, "s", learn, False, "nominal run", nom, "<= 1.5x the nominal run",
            learn <= 1.5 * nom, notes=notes, extra={"fit_time_s": fit, "repeats": repeats}),
        Row("learning", case, "s", learn, False, target="< 10 s" if T == 20 else None,
            met=learn < 10 if T == 20 else None),
    ]  # fmt: skip


def _cold_compile_s(args: list[str]) -> float:
    """The compile time of a run in a fresh process with an empty inductor cache."""
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache}
        cmd = [sys.executable, "-m", "flockgp.run", *args, f"hydra.run.dir={out}"]
        subprocess.run(cmd, env=env, check=True, capture_output=True, timeout=1800)
        with open(os.path.join(out, "metrics.json")) as f:
            return float(json.load(f)["compile_time_s"])


def _compiled(T: float, budget: int, repeats: int, cold: bool) -> list[Row]:
    base = TETRA + [f"sim.T={T}", f"gp.budget={budget}", "threads=1"]
    walls: dict[str, list[float]] = {"false": [], "true": []}
    compile_s = []
    for _ in range(repeats + 1):  # the first compiled run warms inductor's cache
        for mode in ("false", "true"):
            r = run_variants(compose(base + [f"sim.compile={mode}"]))["learning"]
            walls[mode].append(r.metrics["wall_time_s"])
            if mode == "true":
                compile_s.append(r.metrics["compile_time_s"])
    mid = repeats // 2
    eager, comp = sorted(walls["false"][1:])[mid], sorted(walls["true"][1:])[mid]
    compiles = {"warm": sorted(compile_s[1:])[mid]}
    if cold:
        compiles["cold"] = _cold_compile_s(base + ["sim.compile=true", "~bound"])
    saving = (eager - comp) / round(T / 1e-3)  # s per step
    pays = {k: c / saving if saving > 0 else float("inf") for k, c in compiles.items()}
    case = f"tetra learning run, B = 1, T = {T:g} s, budget {budget}, compiled"
    extra = {f"compile_{k}_s": c for k, c in compiles.items()}
    extra.update({f"pays_from_steps_{k}": p for k, p in pays.items()})
    extra["saving_ms_per_step"] = 1e3 * saving
    paid = ", ".join(f"{p:,.0f} steps {k}" for k, p in pays.items())
    rows = [
        Row("learning", case + ": the loop", "s", comp, False, "eager loop", eager,
            ">= 2x eager", eager >= 2 * comp, extra=extra, notes=f"the compile pays from {paid}"),
    ]  # fmt: skip
    for k, c in compiles.items():
        rows.append(
            Row(
                "learning",
                f"{case}: loop and compile, inductor's cache {k}",
                "s",
                comp + c,
                False,
                "eager loop",
                eager,
                ">= 3x eager",
                eager >= 3 * (comp + c),
                notes=f"compile {c:.1f} s",
            )  # fmt: skip
        )
    return rows


def _batch(B: int, T: float, budget: int, fit_members, steps: int) -> list[Row]:
    over = [f"sim.batch={B}", f"sim.T={T}", f"gp.budget={budget}", "compare=[nominal]",
            f"gp.fit.members={'null' if fit_members is None else fit_members}",
            "sim.record_std=false"]  # fmt: skip
    cfg = compose(TETRA + EAGER + over)
    t0 = time.perf_counter()
    runs = run_variants(cfg)
    total = time.perf_counter() - t0
    learn, nom = runs["learning"], runs["nominal"]
    gp = learn.metrics["gp"]
    res = learn.result
    x = to_agent_major(res.q[-1], res.v[-1]).contiguous()
    rate = rk4_rate(closed_loop(learn.controller, build(cfg)[2]), x, steps) * B * res.framework.n
    share = "per-member fits" if fit_members is None else f"fit_members={fit_members}"
    case = f"tetra learning, B = {B}, budget {budget}, T = {T:g} s, {share}, no std records"
    full = B == 1024 and T == 6
    extra = {"fit_time_s": gp["fit_time_s"], "fits": gp["fits"], "switches": gp["switches"],
             "nominal_wall_s": nom.metrics["wall_time_s"], "whole_s": total}  # fmt: skip
    return [
        Row("learning", case + ": whole learning run", "s", learn.metrics["wall_time_s"], False,
            "nominal run", nom.metrics["wall_time_s"], "< 60 s" if full else None,
            learn.metrics["wall_time_s"] < 60 if full else None,
            notes=f"fits {gp['fit_time_s']:.1f} s in {gp['fits']} fits, "
            f"{gp['switches']} switches", extra=extra),
        Row("learning", case + ": once the budget is full", "agent-steps/s", rate, True,
            notes="the 1e6 target is retired on one CPU core: the roofline rows of gp measure "
            "its ceiling" if full else ""),
    ]  # fmt: skip


def run(size: str) -> list[Row]:
    rows = _single(pick(size, 0.5, 5.0, 20.0), pick(size, 20, 200, 200), pick(size, 1, 1, 3))
    rows += _compiled(pick(size, 0.2, 5.0, 20.0), pick(size, 20, 200, 200), pick(size, 1, 1, 3),
                      cold=size != "tiny")  # fmt: skip
    steps = pick(size, 5, 50, 100)
    T, budget = pick(size, (0.3, 10), (3.0, 100), (6.0, 100))
    # one fit shared by the batch at the B = 1024; every member its own fit, a slower
    # path, at a batch 4x smaller
    for B, share in pick(size, [(8, 1), (8, None)], [(256, 1), (64, None)],
                         [(1024, 1), (256, None)]):  # fmt: skip
        rows += _batch(B, T, budget, share, steps)
    return rows


if __name__ == "__main__":
    from benchmarks.common import print_rows

    print_rows(run(sys.argv[sys.argv.index("--size") + 1] if "--size" in sys.argv else "quick"))
