"""Building the 10,000-agent Henneberg graph (issue 9): grown by the vectorized Henneberg
additions and checked rigid by the sparse rank test, in under 1 s on one thread.

Cases, median seconds: henneberg(n, d) for d = 2 and 3 with its default check
(check_rank="auto": the sparse rank test beyond DENSE_RANK_MAX_DOF degrees of freedom), and
that rank test alone (rigidity_full_rank at the built target shape). The Python loop that the
vectorized growth replaced is gone, so it is no peer: its time is in the notes.

    OMP_NUM_THREADS=1 python -m benchmarks.graph_build [--size quick]

(``python -m benchmarks`` runs it on one thread by default.)
"""

from __future__ import annotations

import sys

from benchmarks.common import Row, median_time, pick
from flockgp.graphs import henneberg
from flockgp.rigidity import rigidity_full_rank, rigidity_margin

#: henneberg(10_000, d, seed=0) by the Python loop, before the vectorized growth: 2 runs each,
#: one thread, on a shared 2-core machine at a load of ~3 (2D took 86-133 s at a load of ~5)
BEFORE = {2: "29 s", 3: "39-56 s"}
MEASURED = "2026-12-15"


def _row(case: str, seconds: float, notes: str = "", **extra) -> Row:
    return Row("graph_build", case, "s", seconds, False, target="< 1 s", met=seconds < 1.0,
               notes=notes, extra=extra)  # fmt: skip


def run(size: str) -> list[Row]:
    n = pick(size, 200, 10_000, 10_000)
    reps = pick(size, 1, 5, 9)
    rows = []
    for dim in (2, 3):
        built = median_time(lambda dim=dim: henneberg(n, dim, seed=0), reps)
        grown = median_time(lambda dim=dim: henneberg(n, dim, seed=0, check_rank=False), reps)
        note = f"was {BEFORE[dim]} at n = 10000 before the vectorized build, measured {MEASURED}"
        case = f"henneberg {dim}D, n = {n}, built and checked"
        rows.append(_row(case, built, note, n=n, dim=dim, unchecked_s=grown, repeats=reps))
    for dim in (2, 3):
        fw = henneberg(n, dim, seed=0, check_rank=False)
        q, e = fw.shape.numpy(), fw.edges.numpy()
        t = median_time(lambda q=q, e=e: rigidity_full_rank(q, e), reps)
        margin = rigidity_margin(q, e)
        rows.append(_row(f"sparse rank test {dim}D, n = {n}", t, n=n, dim=dim, margin=margin))
    return rows


if __name__ == "__main__":
    from benchmarks.common import print_rows

    print_rows(run(sys.argv[sys.argv.index("--size") + 1] if "--size" in sys.argv else "quick"))
