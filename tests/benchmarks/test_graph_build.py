"""benchmarks/graph_build.py at its tiny size: it runs and returns well-formed rows (no speed
is asserted: benchmarks are not timed tests)."""

from __future__ import annotations

import json
import math

from benchmarks import graph_build
from benchmarks.common import Row


def test_graph_build_tiny_rows_are_well_formed():
    rows = graph_build.run("tiny")
    assert [r.case for r in rows] == [
        "henneberg 2D, n = 200, built and checked",
        "henneberg 3D, n = 200, built and checked",
        "sparse rank test 2D, n = 200",
        "sparse rank test 3D, n = 200",
    ]
    for r in rows:
        assert isinstance(r, Row) and r.benchmark == "graph_build"
        assert r.metric == "s" and r.higher_is_better is False
        assert math.isfinite(r.flockgp) and r.flockgp > 0
        assert r.peer is None and r.ratio is None
        assert r.target == "< 1 s" and r.met == (r.flockgp < 1.0)
        assert r.extra["n"] == 200 and r.extra["dim"] in (2, 3)
        json.dumps(r.as_dict())  # plain data
    for r in rows[:2]:
        assert "before the vectorized build" in r.notes and r.extra["unchecked_s"] > 0
    for r in rows[2:]:
        assert r.extra["margin"] > 1e-8  # the built frameworks are rigid, with room to spare
