"""The GPU check: one prepared script for a machine with a CUDA device, under 10 minutes.

1. ``tests/test_gpu.py``: the GPU path against the CPU's trajectory, for every controller and
   GP kind, float64 and float32.
2. The tetrahedron's learning run at B = 1024 (exact GP, the default data policy and budget),
   the same steps on the GPU and on the CPU, one process each, in this run: the loop's
   agent-steps/s on each and their ratio, and each run's wall time.
3. The 10,000-agent learning run of ``benchmarks/big_learning.py`` (3D Henneberg, SGPR, 30,000
   GPs) on the GPU: wall time, fit time and the device's peak memory.

    python -m benchmarks.gpu_check [--size tiny|quick|full] [--device cuda] [--out DIR]

It writes ``DIR/gpu.json`` and ``DIR/gpu.md`` (rows as in ``benchmarks/results.md``) and exits 1
where a step failed (the others still run). ``--device cpu --size tiny`` runs the same code on
the CPU, which is how it is tested where no GPU is (``tests/benchmarks/test_gpu_check.py``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from benchmarks.common import SIZES, Row, machine, markdown, pick, spawn

#: the 10,000-agent run's peak device memory target [MiB], as the CPU run's
TARGET_MIB = 4096
#: the most seconds tests/test_gpu.py may take
TESTS_TIMEOUT_S = 300


def run_once(scene: str, device: str, n: int, batch: int, steps: int) -> dict:
    """One learning run in this process: ``scene`` "tetra" (the tetrahedron, exact GP, batch
    ``batch``) or "henneberg" (n agents in 3D, SGPR, as benchmarks/big_learning.py), ``steps``
    RK4 steps at dt = 1e-3, on ``device``."""
    import torch

    from flockgp.run import compose, run_variants

    if scene == "tetra":
        over = ["graph=tetra", f"sim.batch={batch}", "sim.record_std=false"]
    else:
        over = ["graph=henneberg", f"graph.n={n}", "graph.dim=3", "disturbance=none", "gp=sgpr"]
    over += [f"sim.device={device}", f"sim.T={steps * 1e-3:g}", "sim.dt=1e-3", "compare=[]",
             "figures=false", "threads=1", "~bound", "progress=false"]  # fmt: skip
    cuda = device.startswith("cuda")
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    t0 = time.perf_counter()
    runs = run_variants(compose(["controller=learning", *over]))
    if cuda:
        torch.cuda.synchronize()
    wall = time.perf_counter() - t0
    m = runs["learning"].metrics
    agents = (4 * batch) if scene == "tetra" else n
    peak = torch.cuda.max_memory_allocated() / 2**20 if cuda else None
    return {"scene": scene, "device": device, "agents": agents, "steps": steps,
            "wall_s": wall, "loop_s": m["wall_time_s"], "fit_time_s": m["gp"]["fit_time_s"],
            "fits": m["gp"]["fits"], "agent_steps_per_s": agents * steps / m["wall_time_s"],
            "peak_device_mib": peak, "status": m["status"]}  # fmt: skip


def gpu_tests(device: str) -> Row:
    """tests/test_gpu.py in its own process: passed, failed and skipped counts."""
    tests = Path(__file__).resolve().parent.parent / "tests" / "test_gpu.py"
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tests)]
    t0 = time.perf_counter()
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=TESTS_TIMEOUT_S)
        tail = (out.stdout + out.stderr).strip().splitlines()[-1:] or [""]
        code = out.returncode
    except subprocess.TimeoutExpired:
        tail, code = [f"timed out after {TESTS_TIMEOUT_S} s"], -1
    wall = time.perf_counter() - t0
    # 0: all passed; 5: none collected; the skips where no CUDA device is are expected on a CPU
    ok = code == 0 or (code == 5 and not device.startswith("cuda"))
    return Row("gpu", "tests/test_gpu.py", "s", wall, False, target="all pass", met=ok,
               notes=f"pytest exit {code}: {tail[0]}")  # fmt: skip


def run(size: str, device: str) -> list[Row]:
    """The three steps at ``size`` on ``device`` (the B = 1024 run also on the CPU)."""
    rows = [gpu_tests(device)]
    batch, steps = pick(size, (8, 60), (1024, 200), (1024, 1000))  # tiny: a switch at 50 ms
    here = spawn("gpu_check", "tetra", device, 4, batch, steps)
    cpu = spawn("gpu_check", "tetra", "cpu", 4, batch, steps)
    case = f"tetra learning, B = {batch}, {steps} steps, exact GP"
    rows.append(Row("gpu", f"{case}: loop on {device}", "agent-steps/s",
                    here["agent_steps_per_s"], True, peer="the CPU, one thread",
                    peer_value=cpu["agent_steps_per_s"],
                    notes=f"wall {here['wall_s']:.1f} s ({device}) and {cpu['wall_s']:.1f} s "
                    f"(CPU), fits {here['fit_time_s']:.1f} s and {cpu['fit_time_s']:.1f} s",
                    extra={"device": here, "cpu": cpu}))  # fmt: skip
    n, steps = pick(size, (50, 60), (10_000, 100), (10_000, 1000))
    big = spawn("gpu_check", "henneberg", device, n, 1, steps)
    case = f"learning run, n = {n} (3D), SGPR, {steps} steps, on {device}"
    rows.append(Row("gpu", f"{case}: wall time", "s", big["wall_s"], False,
                    notes=f"{big['fits']} fits of {3 * n} GPs, {big['fit_time_s']:.0f} s of "
                    f"the {big['wall_s']:.0f} s", extra=big))  # fmt: skip
    if big["peak_device_mib"] is not None:
        rows.append(Row("gpu", f"{case}: peak device memory", "MiB", big["peak_device_mib"],
                        False, target=f"< {TARGET_MIB} MiB",
                        met=big["peak_device_mib"] < TARGET_MIB))  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.gpu_check", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--size", choices=SIZES, default="full")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--out", default="benchmarks/gpu_check")
    args = ap.parse_args(argv)
    import torch

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        ap.error(f"--device={args.device!r}: no CUDA device here (try --device cpu)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    info = machine()
    try:
        rows, error = run(args.size, args.device), None
    except Exception as exc:  # reported, with what ran
        rows, error = [], f"{type(exc).__name__}: {exc}"
    failed = error is not None or any(r.met is False for r in rows if r.benchmark == "gpu")
    report = {"started": started, "size": args.size, "device": args.device, "machine": info,
              "rows": [r.as_dict() for r in rows], "error": error}  # fmt: skip
    (out / "gpu.json").write_text(json.dumps(report, indent=1) + "\n")
    where = info.get("gpu", info["cpu"])
    head = (f"Measured {started} on {where} (CPU: {info['cpu']}, {info['cores']} cores), torch "
            f"{info['torch']}; `python -m benchmarks.gpu_check --size {args.size} --device "
            f"{args.device}`.\n\n")  # fmt: skip
    notes = "".join(f"- {r.case}: {r.notes}\n" for r in rows if r.notes)
    text = head + markdown(rows) + ("\n" + notes if notes else "")
    text += f"\nFailed: {error}\n" if error else ""
    (out / "gpu.md").write_text(text)
    print(text)
    return 1 if failed else 0


if __name__ == "__main__":
    if "--point" in sys.argv:
        i = sys.argv.index("--point")
        scene, device, n, batch, steps = sys.argv[i + 1 : i + 6]
        print(json.dumps(run_once(scene, device, int(n), int(batch), int(steps))))
    else:
        sys.exit(main())
