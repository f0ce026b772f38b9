"""Time of one learning run on the tetrahedron: 20 s simulated at dt = 1e-3, budget 200, exact
GP (the defaults of `python -m flockgp.run`), beside the nominal run of the same scenario.

    python benchmarks/bench_learning.py [--repeats 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from flockgp.run import build, compose, make_controller
from flockgp.simulate import simulate


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = compose(["graph=tetra", "gp=exact", "gp.budget=200", "sim.T=20", "sim.dt=1e-3"])
    sim, graph, dist = build(cfg)
    rows = {}
    for variant in ("learning", "nominal"):
        walls, fits = [], []
        for _ in range(args.repeats):
            ctrl, learner = make_controller(cfg, variant, graph, dist, sim)
            t0 = time.perf_counter()
            simulate(graph, ctrl, dist, sim, learner=learner, progress=False)
            walls.append(time.perf_counter() - t0)
            fits.append(sum(learner.fit_times) if learner is not None else 0.0)
        rows[variant] = (statistics.median(walls), statistics.median(fits))
    print(f"torch {torch.__version__}, threads {args.threads}, float64, CPU, {sim.steps} steps")
    for variant, (wall, fit) in rows.items():
        print(f"{variant:9s} wall {wall:6.2f} s   of which hyperparameter fits {fit:5.2f} s")
    print(f"learning / nominal: {rows['learning'][0] / rows['nominal'][0]:.2f}x")


if __name__ == "__main__":
    main()
