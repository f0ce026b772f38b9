"""Core speed benchmark: RK4 steps/s of the flocking closed loop.

Prints, as medians over repeats:
  - RK4 steps/s for the tetrahedron under its disturbance at B = 1,
  - agent-steps/s at B = 1024,
  - the time of one RK4 step for a 10,000-agent 3D Henneberg graph,
each beside a straightforward torch reference loop (dense-free but unfused: separate q/v
tensors, per-call index gathers, a fresh tensor for every intermediate) measured in the
same run, with the ratio.

    python benchmarks/bench_core.py [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from omegaconf import OmegaConf

from flockgp.control import FlockingController, closed_loop
from flockgp.disturbances import Disturbance
from flockgp.graphs import framework, henneberg
from flockgp.integrate import rk4_step
from flockgp.simulate import SimConfig, initial_state

try:
    from importlib.resources import files

    CONF = files("flockgp.conf")
except Exception:  # pragma: no cover
    CONF = None


def load(group: str, name: str):
    cfg = OmegaConf.to_container(OmegaConf.load(str(CONF / group / f"{name}.yaml")))
    cfg.pop("_target_")
    return cfg


def reference_field(fw, dist, k_v, k_e):
    """A straightforward torch loop body: separate q, v; u = -k_v L v - k_e R^T e + f."""
    tail, head = fw.edges[:, 0], fw.edges[:, 1]
    ref_force = dist
    d2 = fw.distances**2

    def field(t, x, args=None):  # x: (B, 2, n, d)
        q, v = x[:, 0], x[:, 1]
        z = q[:, tail] - q[:, head]
        dv = v[:, tail] - v[:, head]
        e = (z**2).sum(-1) - d2
        w = k_v * dv + k_e * e.unsqueeze(-1) * z
        fb = torch.zeros_like(q)
        fb = fb.index_add(1, tail, w)
        fb = fb.index_add(1, head, -w)
        acc = -fb + ref_force(q, v)
        return torch.stack([v, acc], 1)

    return field


def time_steps(field, x, dt, steps, repeats):
    out = []
    with torch.inference_mode():  # as simulate() runs a loop without a learner
        for _ in range(repeats):
            y = x.clone()
            t0 = time.perf_counter()
            for k in range(steps):
                y = rk4_step(field, k * dt, y, dt)
            out.append((time.perf_counter() - t0) / steps)
    return statistics.median(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(torch.get_num_threads())
    reps = 3 if args.quick else 7
    fw = framework(**load("graph", "tetra"))
    dist = Disturbance(**load("disturbance", "tetra"))
    rows = []

    def bench(label, fw, dist, B, steps, per_agent):
        sim = SimConfig(batch=B, T=1.0, dt=1e-3)
        x0 = initial_state(fw, sim)
        ctrl = FlockingController(1.0, 2e-5, graph=fw, batch=B)
        ours = time_steps(closed_loop(ctrl, dist), x0, 1e-3, steps, reps)
        ref_dist = dist if dist is not None else (lambda q, v: torch.zeros_like(q))
        x0_ref = x0.permute(1, 2, 0, 3).contiguous()  # the reference's (B, 2, n, d) layout
        ref = time_steps(reference_field(fw, ref_dist, 1.0, 2e-5), x0_ref, 1e-3, steps, reps)
        rows.append((label, B, fw.n, ours, ref, per_agent))

    bench("tetra, B=1", fw, dist, 1, 500 if args.quick else 3000, False)
    bench("tetra, B=1024", fw, dist, 1024, 50 if args.quick else 300, True)
    big = henneberg(10_000, 3, seed=0)
    bench("henneberg 3D n=10000, B=1", big, None, 1, 5 if args.quick else 30, False)

    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, float64, CPU")
    print(f"{'case':30s} {'flockgp':>20s} {'reference':>20s} {'ratio':>7s}")

    def fmt(sec, B, n, per_agent):
        if per_agent:
            return f"{B * n / sec:.3g} agent-st/s"
        return f"{sec * 1e3:.2f} ms/step" if n > 1000 else f"{1 / sec:.0f} steps/s"

    for label, B, n, ours, ref, per_agent in rows:
        a, b = fmt(ours, B, n, per_agent), fmt(ref, B, n, per_agent)
        print(f"{label:30s} {a:>20s} {b:>20s} {ref / ours:6.2f}x")


if __name__ == "__main__":
    main()
