"""The README's commands, recipes and Python snippet run as written, with short horizons.

Every ``python -m flockgp.run ...`` line of the README's bash blocks is run with
``sim.T=0.2 figures=false`` appended (a later override wins), except those that need a cluster;
every python block runs as written.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import _forkcli as forkcli
import pytest

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()
BLOCKS = re.findall(r"```(\w+)\n(.*?)```", README, flags=re.S)
SHORT = ["sim.T=0.2", "figures=false", "gp.fit.iters=3", "gp.fit.warm_iters=1"]


def _commands() -> list[str]:
    out = []
    for _lang, body in BLOCKS:
        for line in body.splitlines():
            line = line.split(" # ")[0].strip()
            # a cluster or an optional launcher (tests/cli/test_launchers.py runs those), a study
            # preset of 12-72 jobs (tests/benchmarks/test_ablation.py runs one, narrowed); --help
            skip = ("submitit", "slurm", "ray_cluster", "optuna", "experiment=ablation_", "--help")
            runs = not any(w in line for w in skip)
            if line.startswith("python -m flockgp.run") and runs:
                out.append(line)
    return out


COMMANDS = _commands()
PYTHON = [body for lang, body in BLOCKS if lang == "python"]


def test_the_readme_has_the_examples_it_promises():
    assert len(COMMANDS) >= 8 and PYTHON
    assert any("experiment=" in c for c in COMMANDS) and any(" -m " in c for c in COMMANDS)
    assert any("disturbance.agents=" in c for c in COMMANDS)
    assert any("graph.shape=" in c for c in COMMANDS)


def test_the_python_example_binds_its_shapes_once():
    """The README's first Python example names each shape once: n and d come from the graph,
    B from the run, and nothing passes them again (the learner and the controller bind)."""
    code = PYTHON[0]
    assert "simulate(graph, ctrl, force" in code and "GPLearner(budget=" in code
    for again in ("graph.n", "graph.dim", "sim.batch", "n=", "dim=", "dtype="):
        assert again not in code.replace("henneberg(n=6, dim=3", ""), again
    assert code.count("batch=") == 1


@pytest.mark.slow
@pytest.mark.parametrize("command", COMMANDS)
def test_readme_command_runs(command, tmp_path):
    args = shlex.split(command)[3:]  # after `python -m flockgp.run`
    if "--config-dir" in args:  # the README's yaml recipe, saved where it says
        (yaml,) = [b for lang, b in BLOCKS if lang == "yaml" and "mine.yaml" in b]
        (tmp_path / "myconf" / "disturbance").mkdir(parents=True)
        (tmp_path / "myconf" / "disturbance" / "mine.yaml").write_text(yaml)
    multirun = "-m" in args or "--multirun" in args
    where = f"hydra.sweep.dir={tmp_path / 'sweep'}" if multirun else f"hydra.run.dir={tmp_path}"
    proc = forkcli.cli(tmp_path, *args, *SHORT, where, timeout=600)  # python -m, forked
    assert proc.returncode == 0, proc.stderr
    found = list(tmp_path.rglob("metrics.json"))
    assert found, "no metrics.json"
    if "disturbance=" in command:  # a custom disturbance keeps its name
        name = "mine" if "disturbance=mine" in command else "custom"
        assert json.loads(found[0].read_text())["disturbance"] == name


@pytest.mark.slow
@pytest.mark.parametrize("code", PYTHON, ids=[f"python-{i}" for i in range(len(PYTHON))])
def test_readme_python_runs(code, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr


def _table_rows(text: str) -> list[str]:
    """The rows of the benchmark table (the one headed ``| benchmark | case |``)."""
    lines = text.splitlines()
    start = lines.index("| benchmark | case | flockgp | peer | ratio | target | met |")
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        rows.append(line)
    return rows


def test_readme_performance_table_is_results_md():
    """The README's Performance table is benchmarks/results.md's, row for row, but for the
    scaling curves' points (drawn in scaling.png instead)."""
    results = (Path(__file__).resolve().parents[1] / "benchmarks" / "results.md").read_text()
    want = [r for r in _table_rows(results) if not r.startswith("| scaling | ")]
    assert want and _table_rows(README) == want
