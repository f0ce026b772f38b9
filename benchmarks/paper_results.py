"""The result tables, recomputed: the paper's scenarios and the tetrahedron ablations.

Runs through the public Python API (``flockgp.run.run``) at the defaults (T = 20 s, dt = 1e-3,
exact GP, RBF, velocity inputs, budget 200, seed 0), one thread, and prints the numbers that
the README and docs/results.md quote, as JSON lines and as markdown tables.

    python benchmarks/paper_results.py [--quick] [--unit] [--json out.json]

``--quick`` runs T = 5 s and skips the ablations (a smoke test of the script);
``--unit`` runs the scenarios at the paper's unit gains instead (the ``*_unit`` presets), no
ablations.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import torch

from flockgp.run import run

SCENARIOS = [
    "tetra",
    "six",
    "triangle_cohesion",
    "triangle_alignment",
    "triangle_alignment200",
    "triangle_separation",
]
KEYS = (
    "shape_error_final",
    "velocity_disagreement_final",
    "mean_velocity_drift",
    "force_rmse_disturbed",
    "force_rms_disturbed",
    "min_distance",
)


def _pick(m: dict) -> dict:
    return {k: m.get(k) for k in KEYS}


def one(overrides: list[str]) -> dict:
    t0 = time.perf_counter()
    m = run([*overrides, "figures=false", "progress=false"])
    out = {"learning": _pick(m), "wall_s": time.perf_counter() - t0}
    for name, sub in m.get("compare", {}).items():
        out[name] = _pick(sub)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--unit", action="store_true", help="the *_unit presets, no ablations")
    ap.add_argument("--json", default=None, help="also write all numbers to this file")
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")
    horizon = ["sim.T=5"] if args.quick else []
    rows: dict[str, dict] = {}
    for name in SCENARIOS:
        name = f"{name}_unit" if args.unit else name
        rows[f"experiment={name}"] = one([f"experiment={name}", *horizon])
        print(json.dumps({"case": f"experiment={name}", **rows[f"experiment={name}"]}))
    if not (args.quick or args.unit):
        ablations = [["gp.model.inputs=state"], ["gp.model.inputs=position"]]
        ablations += [
            [f"gp.budget={b}", f"kernel={k}"]
            for k in ("rbf", "matern")
            for b in (25, 50, 100, 200)
            if (b, k) != (200, "rbf")
        ]
        for extra in ablations:
            key = " ".join(extra)
            rows[key] = one(["experiment=tetra", "compare=[nominal]", *extra])
            print(json.dumps({"case": key, **rows[key]}))
    print(
        "\n| scenario | |e| nominal -> learning | |delta| nominal -> learning | drift nominal ->"
        " learning | force error | min. distance nominal / learning |"
    )
    print("|---|---|---|---|---|---|")
    for name in SCENARIOS:
        name = f"{name}_unit" if args.unit else name
        r = rows[f"experiment={name}"]
        lrn, nom = r["learning"], r["nominal"]
        rel = lrn["force_rmse_disturbed"] / lrn["force_rms_disturbed"]
        print(
            f"| {name} | {nom['shape_error_final']:.3g} -> {lrn['shape_error_final']:.3g} "
            f"| {nom['velocity_disagreement_final']:.3g} -> "
            f"{lrn['velocity_disagreement_final']:.3g} | {nom['mean_velocity_drift']:.3g} -> "
            f"{lrn['mean_velocity_drift']:.3g} | {100 * rel:.2g}% "
            f"| {nom['min_distance']:.3g} / {lrn['min_distance']:.3g} |"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
