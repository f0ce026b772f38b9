"""Benchmark of the GP layer (a script, not a test).

(a) In-loop prediction cost: CachedPosterior.mean against gpytorch's eval-mode model, for
    12 GPs (B=1, n=4 agents, d=3 outputs) with m=200 points each: median time per call.
(b) Fit and prediction of exact GP, SGPR and SVGP at m = 1000, 2000, 5000 points per agent
    (B=1, n=2, d=2: 4 GPs), on the smooth synthetic force f(v) = 300 sin(0.2 v), with the force
    RMSE on a held-out set.

Usage: python benchmarks/bench_gp.py [--quick] [--threads N]
"""

from __future__ import annotations

import argparse
import statistics
import time

import gpytorch
import torch

from flockgp.gp import GPLearner

DT = torch.float64


def force(v: torch.Tensor) -> torch.Tensor:
    return 300.0 * torch.sin(0.2 * v)


def make_data(gen, B, n, d, m, noise=1.0):
    """Velocity inputs and noisy forces, agent-major: (n, B, m, d)."""
    v = 30.0 * torch.rand(n, B, m, d, generator=gen, dtype=DT) - 15.0
    return v, force(v) + noise * torch.randn(n, B, m, d, generator=gen, dtype=DT)


def median_per_call(fn, calls: int, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t0) / calls)
    return statistics.median(times)


def gpytorch_mean(learner: GPLearner, x: torch.Tensor, variance: bool = False):
    """gpytorch's own eval-mode prediction, with the same input/target normalization."""
    model = learner.model
    xn = model.x_norm(x).unsqueeze(-2).unsqueeze(-2)
    xn = xn.expand(*model.gp_shape, 1, x.shape[-1])
    with torch.no_grad(), gpytorch.settings.skip_posterior_variances(not variance):
        out = model.module(xn)
        mean = out.mean.squeeze(-1) * model.y_norm.scale + model.y_norm.loc
        if variance:
            return mean, out.variance.squeeze(-1).sqrt() * model.y_norm.scale
    return mean


def loop_case(kind, factory, gen, calls, repeats, B=1, n=4, d=3, m=200):
    """Median seconds per call: (cached mean, gpytorch mean, cached mean+std, gpytorch
    mean+var)."""
    learner = GPLearner(
        model=kind, kernel=factory, budget=m, inducing=50, iters=5, n=n, batch=B, dim=d
    )
    X, Y = make_data(gen, B, n, d, m)
    learner.fit_offline(X, Y)
    # gpytorch's eval-mode prediction breaks on a batch shape with a singleton inside it
    # ((n, 1, d) gives a view error), so the reference runs on the same 12 GPs, same data,
    # batched as (1, n, d)
    twin = GPLearner(
        model=kind, kernel=factory, budget=m, inducing=50, iters=5, n=B, batch=n, dim=d
    )
    twin.fit_offline(X.transpose(0, 1), Y.transpose(0, 1))
    v = 10.0 * torch.randn(n, B, d, generator=gen, dtype=DT)
    state = torch.stack((torch.zeros_like(v), v), -2)  # the loop's (n, B, 2, d)
    x = twin.features(state.transpose(0, 1))
    ref = gpytorch_mean(twin, x).transpose(0, 1)
    err = float((learner.mean(state) - ref).abs().max())
    assert err < 1e-6 * float(force(v).abs().max()), err
    few = max(calls // 10, 20)
    return (
        median_per_call(lambda: learner.mean(state), calls, repeats),
        median_per_call(lambda: gpytorch_mean(twin, x), few, repeats),
        median_per_call(lambda: learner.mean_std(state), calls, repeats),
        median_per_call(lambda: gpytorch_mean(twin, x, True), few, repeats),
    )


def bench_loop(args, gen) -> None:
    from flockgp.gp import kernels

    calls, repeats = (200, 5) if args.quick else (1000, 9)
    print(
        "\n(a) in-loop prediction, 12 GPs (B=1, n=4, d=3), m=200, velocity inputs; "
        f"median of {repeats} x {calls} calls"
    )
    print(
        f"{'model':6} {'kernel':9} {'cached mean':>12} {'gpytorch mean':>14} {'ratio':>7} "
        f"{'cached m+std':>13} {'gpytorch m+var':>15} {'ratio':>7}"
    )
    cases = [
        ("exact", "rbf", kernels.rbf),
        ("exact", "matern52", kernels.matern),
        ("sgpr", "rbf", kernels.rbf),
        ("svgp", "rbf", kernels.rbf),
    ]
    for kind, kname, factory in cases:
        ours, ref, ours_v, ref_v = loop_case(kind, factory, gen, calls, repeats)
        print(
            f"{kind:6} {kname:9} {ours * 1e6:10.1f}us {ref * 1e6:12.1f}us "
            f"{ref / ours:6.1f}x {ours_v * 1e6:11.1f}us {ref_v * 1e6:13.1f}us "
            f"{ref_v / ours_v:6.1f}x"
        )


def bench_scaling(args, gen) -> None:
    B, n, d = 1, 2, 2
    sizes = (1000,) if args.quick else (1000, 2000, 5000)
    iters = 5 if args.quick else 10
    inducing = 100
    n_test = 200
    print(
        f"\n(b) fit and prediction, {B * n * d} GPs (B={B}, n={n}, d={d}), f(v) = 300 sin(0.2 v),"
        f" noise std 1, adam {iters} iters, M={inducing} inducing, {n_test} held-out points"
    )
    print(
        f"{'model':6} {'m':>5} {'fit s':>8} {'s/iter':>8} {'cache s':>8} {'mean us':>8} "
        f"{'rmse':>7} {'fit vs exact':>13} {'rmse vs exact':>14}"
    )
    for m in sizes:
        X, Y = make_data(gen, B, n, d, m)
        vt = 24.0 * torch.rand(n_test, n, B, d, generator=gen, dtype=DT) - 12.0
        states = torch.stack((torch.zeros_like(vt), vt), -2)
        rows = {}
        for kind in ("exact", "sgpr", "svgp"):
            learner = GPLearner(
                model=kind,
                budget=m,
                inducing=inducing,
                iters=iters,
                lr=0.05,
                n=n,
                batch=B,
                dim=d,
            )
            t0 = time.perf_counter()
            fit_s = learner.fit_offline(X, Y)
            total = time.perf_counter() - t0
            cache_s = total - fit_s
            t0 = time.perf_counter()
            pred = torch.stack([learner.mean(states[k]) for k in range(n_test)])
            mean_us = (time.perf_counter() - t0) / n_test * 1e6
            rmse = float((pred - force(vt)).square().mean().sqrt())
            rows[kind] = (fit_s, rmse)
            rel = ""
            if kind != "exact":
                rel = f"{rows['exact'][0] / fit_s:12.1f}x {rmse / rows['exact'][1]:13.2f}x"
            print(
                f"{kind:6} {m:5d} {fit_s:8.2f} {fit_s / iters:8.3f} {cache_s:8.2f} "
                f"{mean_us:8.1f} {rmse:7.2f} {rel}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, under a minute")
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (default 1: tiny ops, small VMs)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    print(
        f"torch {torch.__version__}, gpytorch {gpytorch.__version__}, threads "
        f"{torch.get_num_threads()}, float64, CPU"
    )
    t0 = time.perf_counter()
    bench_loop(args, gen)
    bench_scaling(args, gen)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
