"""A run directory read back (flockgp.artifacts): the results are the saved arrays, and the
figures' titles are the ones the run kept in metrics.json (built from metrics.json alone, less
the kernel, for a run dir that has none)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from flockgp import artifacts
from flockgp.cli.messages import label
from flockgp.run import compose, run

#: one worker runs the module: its module fixture is made once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("artifacts")

#: the paper's 3D scenario, short: learning with known and nominal beside it (51 records)
OVERRIDES = ["experiment=tetra", "sim.T=0.5", "gp.budget=20", "gp.fit.iters=10"]
OVERRIDES += ["gp.fit.warm_iters=3"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A run's artifacts as the CLI writes them, without the figures (faster)."""
    out = tmp_path_factory.mktemp("run")
    run([*OVERRIDES, "progress=false", "figures=false"], out)
    return out


def _labels(fw) -> dict[str, str]:
    """The run's labels (flockgp.cli.messages.label): each variant's and the comparison's."""
    cfg = compose(OVERRIDES)
    return {"learning": label(cfg, fw, "tetra", True, variant="learning"),
            "known": label(cfg, fw, "tetra", False, variant="known"),
            "nominal": label(cfg, fw, "tetra", False, variant="nominal"),
            "compare": label(cfg, fw, "tetra")}  # fmt: skip


def test_loaded_results_are_the_saved_arrays(run_dir):
    results = artifacts.load_runs(run_dir)
    assert list(results) == ["learning", "known", "nominal"]  # the run's order
    for name, res in results.items():
        folder = run_dir if name == "learning" else run_dir / "compare" / name
        with np.load(folder / "trajectory.npz") as z:
            for key in artifacts.PER_AGENT:
                assert np.array_equal(getattr(res, key).numpy(), z[key]), (name, key)
            assert np.array_equal(res.framework.edges.numpy(), z["edges"])
            assert np.array_equal(res.framework.shape.numpy(), z["shape"])
        assert res.controller == name and res.status == "ok"
        assert (res.framework.name, res.framework.n, res.framework.dim) == ("tetra", 4, 3)


def test_the_titles_are_kept_once_in_metrics_json(run_dir):
    """metrics.json's ``titles``: the run's label of each variant and of the comparison, the
    titles of its figures; the variants' own metrics.json files hold none."""
    results = artifacts.load_runs(run_dir)
    want = _labels(results["learning"].framework)
    assert json.loads((run_dir / "metrics.json").read_text())["titles"] == want
    assert artifacts.load_titles(run_dir, results) == want
    for name in ("known", "nominal"):
        variant = json.loads((run_dir / "compare" / name / "metrics.json").read_text())
        assert "titles" not in variant


def test_titles_of_a_run_without_them_lack_only_the_kernel(run_dir, tmp_path):
    """A run dir whose metrics.json has no ``titles`` (written before they were kept there):
    titles from metrics.json, which does not name the kernel; everything else is the label
    (a run dir older still, whose ``gp`` names no optimizer, lacks that too)."""
    old = tmp_path / "old"
    shutil.copytree(run_dir, old)
    metrics = json.loads((old / "metrics.json").read_text())
    del metrics["titles"]
    (old / "metrics.json").write_text(json.dumps(metrics))
    results = artifacts.load_runs(old)
    want = _labels(results["learning"].framework)
    titles = artifacts.load_titles(old, results)
    assert titles["learning"] == want["learning"].replace("rbf kernel, ", "")
    assert titles["compare"] == want["compare"].replace("rbf kernel, ", "")
    for name in ("known", "nominal"):
        assert titles[name] == want[name]
    del metrics["gp"]["optimizer"]
    (old / "metrics.json").write_text(json.dumps(metrics))
    titles = artifacts.load_titles(old, results)
    assert titles["learning"] == want["learning"].replace("rbf kernel, ", "").replace(
        "adam fit, ", ""
    )
