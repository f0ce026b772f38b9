"""The guarantee's tables, recomputed: Theorem 1's radii on the paper's six scenarios.

Runs the learning law of every scenario through the public Python API (``flockgp.run.run``) at
T = 20 s, seed 0, one thread, with the bound's defaults, and once more with ``bound.hull=all``;
prints JSON lines and the markdown tables that docs/guarantee.md quotes.

    python -m benchmarks.guarantee [--quick] [--kernel matern matern32] [--json out.json]

``--kernel`` adds the kernel study (Assumption 3): every scenario under each kernel, its
coverage, radii and late error. ``--quick`` runs T = 5 s, the default Omega only (a smoke test
of the script, not the quoted numbers).
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import torch

from benchmarks.paper_results import SCENARIOS
from flockgp.run import run

RULES = ("srinivas", "chowdhury", "fiedler")


def one(overrides: list[str]) -> dict:
    """The bound of one learning run (no compare variants, no figures)."""
    t0 = time.perf_counter()
    m = run([*overrides, "compare=[]", "figures=false", "progress=false"])
    return {"bound": m.get("bound", {}), "wall_s": time.perf_counter() - t0}


def _g(x, fmt: str = ".3g") -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return format(x, fmt)


def _radius(rule: dict, key: str) -> str:
    """A radius of one rule with whether the late |(e, delta)| lies inside it: '287 yes'."""
    if key == "b_law17":
        law = rule.get("law17") or {}
        return f"{_g(law.get('b'))} {_g(law.get('holds'))}"
    holds = {"b": "bound_holds", "b_gain_aware": "bound_holds_gain_aware"}[key]
    return f"{_g(rule.get(key))} {_g(rule.get(holds))}"


def _per_rule(rules: dict, fn) -> str:
    return " / ".join(fn(rules.get(r, {})) for r in RULES)


def table(rows: dict) -> str:
    """The quoted table, one row per scenario, each cell srinivas / chowdhury / fiedler."""
    lines = [
        "| scenario | late \\|(e, delta)\\| | b, eq. (18) | b, Omega of the whole run | b_gain |"
        " b_law17 (fiedler: its ratio to the late error) | max Delta_bar, certified over"
        " ascent | median gamma bound (data's own) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, row in rows.items():
        bound, whole = row["late"]["bound"], row.get("all", {}).get("bound", {})
        rules, wrules = bound.get("rules", {}), whole.get("rules", {})
        fied = (rules.get("fiedler", {}).get("law17") or {}).get("ratio")
        gap = max((r.get("certified_gap") or 0.0) for r in rules.values()) if rules else None
        gam = bound.get("gamma", {})
        lines.append(
            f"| {name} | {_g(bound.get('error_late'))}"
            f" | {_per_rule(rules, lambda r: _radius(r, 'b'))}"
            f" | {_per_rule(wrules, lambda r: _radius(r, 'b')) if wrules else '-'}"
            f" | {_per_rule(rules, lambda r: _radius(r, 'b_gain_aware'))}"
            f" | {_per_rule(rules, lambda r: _radius(r, 'b_law17'))} ({_g(fied, '.0f')}x)"
            f" | +{100 * gap:.2g}% | {_g((gam.get('upper') or {}).get('median'))}"
            f" ({_g((gam.get('data') or {}).get('median'))}) |"
        )
    return "\n".join(lines)


def kernel_table(rows: dict) -> str:
    """The kernel study: per scenario and kernel, Assumption 3, coverage, b, late error."""
    lines = [
        "| scenario | kernel | RKHS holds the force | late \\|(e, delta)\\| | coverage"
        " (fiedler, traj. / random) | b fiedler | b_law17 fiedler |",
        "|---|---|---|---|---|---|---|",
    ]
    for (name, kernel), row in rows.items():
        bound = row["bound"]
        r = bound.get("rules", {}).get("fiedler", {})
        a3 = bound.get("assumption_3") or {}
        cov = [(r.get(k) or {}).get("output") for k in ("coverage_trajectory", "coverage_random")]
        lines.append(
            f"| {name} | {kernel} | {_g(a3.get('holds'))} | {_g(bound.get('error_late'))} |"
            f" {_g(cov[0], '.3f')} / {_g(cov[1], '.3f')} | {_radius(r, 'b')} |"
            f" {_radius(r, 'b_law17')} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--kernel", nargs="*", default=[], help="kernels of the Assumption 3 study")
    ap.add_argument("--json", default=None, help="also write all numbers to this file")
    args = ap.parse_args()
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")
    horizon = ["sim.T=5"] if args.quick else ["sim.T=20"]
    rows: dict[str, dict] = {}
    for name in SCENARIOS:
        base = [f"experiment={name}", "seed=0", *horizon]
        rows[name] = {"late": one(base)}
        if not args.quick:
            rows[name]["all"] = one([*base, "bound.hull=all"])
        print(json.dumps({"case": name, **rows[name]}), flush=True)
    study: dict[tuple, dict] = {}
    for kernel in args.kernel:
        for name in SCENARIOS:
            study[name, kernel] = one([f"experiment={name}", f"kernel={kernel}", *horizon])
            print(json.dumps({"case": f"{name} kernel={kernel}", **study[name, kernel]}))
    if study and "rbf" not in args.kernel:  # the default kernel's rows are the scenarios'
        study = {**{(n, "rbf"): rows[n]["late"] for n in SCENARIOS}, **study}
        study = dict(sorted(study.items(), key=lambda kv: SCENARIOS.index(kv[0][0])))
    print()
    print(table(rows))
    if study:
        print()
        print(kernel_table(study))
    if args.json:
        with open(args.json, "w") as f:
            out = {"scenarios": rows, "kernels": {f"{a} {b}": v for (a, b), v in study.items()}}
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
