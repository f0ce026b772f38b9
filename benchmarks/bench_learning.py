"""Time of one learning run on the tetrahedron: 20 s simulated at dt = 1e-3, budget 200, exact
GP (the defaults of `python -m flockgp.run`), beside the nominal run of the same scenario.

    python benchmarks/bench_learning.py [--repeats 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics

import torch

from flockgp.run import compose, run_variants


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = compose(
        ["graph=tetra", "gp=exact", "gp.budget=200", "sim.T=20", "sim.dt=1e-3"]
        + ["compare=[nominal]", "figures=false"]
    )
    walls: dict[str, list[float]] = {"learning": [], "nominal": []}
    fits: list[float] = []
    for _ in range(args.repeats):
        runs = run_variants(cfg)
        for name, run in runs.items():
            walls[name].append(run.metrics["wall_time_s"])
        fits.append(sum(runs["learning"].metrics["gp"]["fit_times"]))
    steps = runs["learning"].metrics["steps"]
    print(f"torch {torch.__version__}, threads {args.threads}, float64, CPU, {steps} steps")
    wall = {name: statistics.median(w) for name, w in walls.items()}
    print(
        f"learning  wall {wall['learning']:6.2f} s   of which hyperparameter fits "
        f"{statistics.median(fits):5.2f} s"
    )
    print(f"nominal   wall {wall['nominal']:6.2f} s")
    print(f"learning / nominal: {wall['learning'] / wall['nominal']:.2f}x")


if __name__ == "__main__":
    main()
