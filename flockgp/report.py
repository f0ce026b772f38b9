"""Sweep aggregation: one table row per job of a Hydra multirun directory.

    python -m flockgp.report multirun/2026-12-14/20-30-00 [--keys force_rmse,...] [--csv out.csv]

Each job dir holds .hydra/overrides.yaml and metrics.json; the table has the overrides that
vary across jobs and the chosen metrics, with the nominal law's value beside it where the job
ran `compare=[nominal]`.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import yaml

__all__ = ["collect", "format_table", "main"]

DEFAULT_KEYS = (
    "shape_error_final",
    "velocity_disagreement_final",
    "mean_velocity_drift",
    "force_rmse_disturbed",
    "wall_time_s",
)


def collect(sweep_dir: str | Path) -> list[dict]:
    """Rows {override: value, ..., metrics: {...}} for every finished job under sweep_dir."""
    rows = []
    for mfile in sorted(Path(sweep_dir).glob("**/metrics.json")):
        job = mfile.parent
        ov_file = job / ".hydra" / "overrides.yaml"
        if not ov_file.exists():  # a compare/<variant>/ sub-run, reported by its parent
            continue
        overrides = yaml.safe_load(ov_file.read_text()) or []
        row = dict(o.split("=", 1) for o in overrides if "=" in o)
        row["metrics"] = json.loads(mfile.read_text())
        rows.append(row)
    return rows


def format_table(rows: list[dict], keys=DEFAULT_KEYS) -> tuple[list[str], list[list[str]]]:
    """Header and body of the table: the overrides that vary, then the metrics."""
    if not rows:
        return [], []
    names = sorted({k for r in rows for k in r if k != "metrics"})
    varying = [k for k in names if len({r.get(k) for r in rows}) > 1] or names
    header = list(varying) + list(keys)
    nominal = any("nominal" in r["metrics"].get("compare", {}) for r in rows)
    if nominal:
        header += [f"{k} (nominal)" for k in keys[:3]]
    body = []
    for r in rows:
        m = r["metrics"]
        line = [str(r.get(k, "")) for k in varying]
        line += [_fmt(m.get(k)) for k in keys]
        if nominal:
            nm = m.get("compare", {}).get("nominal", {})
            line += [_fmt(nm.get(k)) for k in keys[:3]]
        body.append(line)
    return header, body


def _fmt(x) -> str:
    if isinstance(x, float):
        return f"{x:.3g}"
    return "" if x is None else str(x)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep_dir")
    ap.add_argument(
        "--keys",
        default=",".join(DEFAULT_KEYS),
        help="comma-separated metrics.json keys to tabulate (default: %(default)s); the first "
        "three are also shown for the nominal variant where the jobs ran compare=[nominal]",
    )
    ap.add_argument("--csv", default=None, help="also write the table as CSV")
    args = ap.parse_args(argv)
    if not Path(args.sweep_dir).is_dir():
        print(
            f"flockgp.report: error: sweep_dir={args.sweep_dir!r} is not a directory",
            file=sys.stderr,
        )
        return 2
    header, body = format_table(collect(args.sweep_dir), tuple(args.keys.split(",")))
    if not body:
        print(f"flockgp.report: error: no metrics.json under {args.sweep_dir}", file=sys.stderr)
        return 2
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for line in body:
        print("| " + " | ".join(line) + " |")
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            csv.writer(fh).writerows([header, *body])
    return 0


if __name__ == "__main__":
    sys.exit(main())
