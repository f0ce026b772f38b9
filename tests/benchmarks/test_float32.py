"""benchmarks/float32.py at size "tiny" (T = 0.2 s): a row per preset of conf/experiment/ and
controller, with the float32-against-float64 errors, and the loop's two speed rows (no speed is
asserted: benchmarks are not timed tests)."""

from __future__ import annotations

import json
import math

import pytest

from benchmarks import float32
from benchmarks.common import Row


@pytest.fixture(scope="module")
def rows():
    return float32.run("tiny")


@pytest.mark.slow  # 24 short runs and 6 more at dt/2: ~10-20 s on 2 cores
def test_rows_well_formed(rows):
    scenario_rows = [r for r in rows if ":" in r.case]
    assert len(scenario_rows) == 2 * len(float32.SCENARIOS) and len(rows) == len(scenario_rows) + 2
    assert {r.extra["scenario"] for r in scenario_rows} == set(float32.SCENARIOS)
    for r in rows:
        assert isinstance(r, Row) and r.benchmark == "float32" and r.peer == "float64"
        assert math.isfinite(r.flockgp) and r.flockgp > 0 and r.peer_value > 0 and r.ratio > 0
        json.dumps(r.as_dict())
    for r in scenario_rows:
        x = r.extra
        assert r.metric == "s" and not r.higher_is_better and isinstance(r.met, bool)
        assert x["status_float64"] == x["status_float32"] == "ok"
        for key in ("max_dq_rel", "max_dv_rel", "max_dz_rel", "final_dq", "final_dv"):
            assert math.isfinite(x[key]) and x[key] >= 0, (r.case, key)
        # 0.2 s of float32 rounding: far below the 1e-3 target, and not zero (it is float32)
        assert 0 < x["max_dq_rel"] < 1e-4 and r.met, r.case
        for key in float32.METRICS[:3]:
            assert x[f"{key}_float32"] == pytest.approx(x[f"{key}_float64"], rel=1e-3), key
        if x["controller"] == "nominal":
            assert 0 < x["u_rel_err"] < 1e-5 and 0 <= x["rk4_dq"] < 1e-3
        else:
            assert x["jitter_float64"] >= 0 and x["jitter_float32"] >= 0
    loop = [r for r in rows if ":" not in r.case]
    assert [r.metric for r in loop] == ["steps/s", "agent-steps/s"]
