"""Run every benchmark and write ``results.json`` and ``results.md``.

    python -m benchmarks [--size tiny|quick|full] [--only core,gp,...] [--out benchmarks]
                         [--threads 1] [--merge]

Each module's ``run(size)`` returns rows (:class:`benchmarks.common.Row`); a module whose
optional extra is missing (``pip install -e ".[bench]"``) or that fails is recorded with its
error, and the others still run; the exit status is then 1. The Performance page
(docs/performance.md) includes ``results.md`` of a ``--size full`` run. ``--merge`` reruns the
``--only`` modules into an existing results.json and keeps the other modules' entries as they
were measured (each entry records when and at what size it ran; results.md names the modules
rerun).
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import os
import sys
import time
import traceback
from dataclasses import fields
from datetime import datetime, timezone
from pathlib import Path

import torch

from benchmarks.common import SIZES, Row, machine, markdown

#: in the order they run; each is benchmarks/<name>.py
MODULES = ("core", "fused", "gp", "sklearn_peer", "ode_peers", "vmas_peer", "learning", "seeds",
           "ablation", "graph_build", "float32", "scaling", "big_learning")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n")[0])
    ap.add_argument("--size", choices=SIZES, default="quick")
    ap.add_argument("--only", default=None, help="comma-separated modules: " + ",".join(MODULES))
    ap.add_argument("--out", default=str(Path(__file__).parent), help="output directory")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    ap.add_argument("--merge", action="store_true",
                    help="keep the other modules' entries of an existing results.json")  # fmt: skip
    args = ap.parse_args(argv)
    names = MODULES if args.only is None else tuple(n for n in args.only.split(",") if n)
    unknown = [n for n in names if n not in MODULES]
    if unknown or not names:
        what = f"unknown module(s) {', '.join(unknown)}" if unknown else "no module named"
        ap.error(f"--only={args.only!r}: {what}; choose from {','.join(MODULES)}")
    os.environ["OMP_NUM_THREADS"] = str(args.threads)  # for the subprocesses
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    report = {"machine": machine(), "size": args.size, "started": started, "modules": {}}
    if args.merge:
        try:
            report = _merge_base(out / "results.json", report)
        except ValueError as exc:
            ap.error(str(exc))
    for name in names:
        t0 = time.perf_counter()
        print(f"benchmarks: {name} ...", file=sys.stderr, flush=True)
        entry: dict = {"measured": started, "size": args.size}
        try:
            mod = importlib.import_module(f"benchmarks.{name}")
            kwargs = {"out_dir": out} if "out_dir" in inspect.signature(mod.run).parameters else {}
            entry["rows"] = [r.as_dict() for r in mod.run(args.size, **kwargs)]
        except ImportError as exc:
            entry["error"] = f"{exc} (install the extra: pip install -e '.[bench]')"
        except Exception as exc:  # a failing benchmark is reported, and the others still run
            entry["error"] = f"{type(exc).__name__}: {exc}"
            entry["traceback"] = traceback.format_exc()
        entry["seconds"] = round(time.perf_counter() - t0, 2)
        report["modules"][name] = entry
        status = entry.get("error", f"{len(entry.get('rows', []))} rows")
        print(f"benchmarks: {name}: {status} ({entry['seconds']:.0f} s)", file=sys.stderr)
    report["modules"] = {n: report["modules"][n] for n in MODULES if n in report["modules"]}
    failed = {n: e["error"] for n, e in report["modules"].items() if "error" in e}
    (out / "results.json").write_text(json.dumps(report, indent=1) + "\n")
    rows = [_row(d) for e in report["modules"].values() for d in e.get("rows", [])]
    m = report["machine"]
    head = (f"Measured {report['started']} on {m['cpu']} ({m['cores']} cores), Python "
            f"{m['python']}, torch {m['torch']}, {args.threads} thread(s), float64 unless stated; "
            f"`python -m benchmarks --size {report['size']}`")  # fmt: skip
    later = [f"{n} at {e['measured']} (--size {e['size']})"
             for n, e in report["modules"].items()
             if e.get("measured", report["started"]) != report["started"]]  # fmt: skip
    head += (f"; rerun alone with --merge: {', '.join(later)}" if later else "") + ".\n\n"
    notes = "".join(f"- {r.benchmark}, {r.case}: {r.notes}\n" for r in rows if r.notes)
    errors = "".join(f"- {n}: {e}\n" for n, e in failed.items())
    text = head + markdown(rows) + ("\n" + notes if notes else "")
    text += ("\nNot measured:\n" + errors) if errors else ""
    (out / "results.md").write_text(text)
    print(text)
    return 1 if failed else 0


def _merge_base(path: Path, report: dict) -> dict:
    """The existing report at ``path`` (its size, start and module entries), which this run's
    modules will replace; ``report`` itself where there is none (a fresh report). ValueError
    where it was measured on another machine, torch or thread count: its rows would not
    compare."""
    if not path.is_file():
        return report
    old = json.loads(path.read_text())
    mine, theirs = report["machine"], old.get("machine", {})
    differ = [f"{k}={theirs.get(k)!r} there, {mine.get(k)!r} here"
              for k in sorted(set(mine) | set(theirs)) if mine.get(k) != theirs.get(k)]  # fmt: skip
    if differ:
        raise ValueError(f"--merge: {path} was measured elsewhere ({'; '.join(differ)}); "
                         "rerun every module instead")  # fmt: skip
    for entry in old.get("modules", {}).values():
        entry.setdefault("measured", old["started"])
        entry.setdefault("size", old["size"])
    return {**report, "size": old["size"], "started": old["started"], "modules": old["modules"]}


def _row(d: dict) -> Row:
    """A row back from its results.json form."""
    return Row(**{f.name: d[f.name] for f in fields(Row) if f.name in d})


if __name__ == "__main__":
    sys.exit(main())
