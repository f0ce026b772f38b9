"""The commands, recipes and Python snippets of the README and of the documentation's pages
(docs/*.md) run as written, with short horizons.

Every ``python -m flockgp.run ...`` line of their bash blocks is run with ``sim.T=0.2
figures=false`` appended (a later override wins), except those that need a cluster; every
python block runs as written.
"""

from __future__ import annotations

import importlib.util
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import _forkcli as forkcli
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
PAGES = {p.relative_to(ROOT).as_posix(): p.read_text() for p in sorted(ROOT.glob("docs/*.md"))}
BLOCKS = [
    b
    for text in (README, *PAGES.values())
    for b in re.findall(r"```(\w+)\n(.*?)```", text, flags=re.S)
]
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
            if line.startswith("python -m flockgp.run") and runs and line not in out:
                out.append(line)
    return out


def _installed(module: str) -> bool:
    """Whether ``module`` (dotted) can be imported, its parent packages included."""
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # a parent package is missing
        return False


COMMANDS = _commands()
PYTHON = list(dict.fromkeys(body for lang, body in BLOCKS if lang == "python"))
README_COMMANDS = [c for c in COMMANDS if c in README]


def test_the_readme_has_the_examples_it_promises():
    """The README: the main command, a paper scenario, a sweep and a Python example; the pages:
    every recipe the command line's page promises."""
    assert len(README_COMMANDS) >= 4 and PYTHON and re.search(r"```python\n", README)
    assert any("experiment=" in c for c in README_COMMANDS)
    assert any(" -m " in c for c in README_COMMANDS)
    assert len(COMMANDS) >= 12
    assert any("experiment=" in c for c in COMMANDS) and any(" -m " in c for c in COMMANDS)
    assert any("disturbance.agents=" in c for c in COMMANDS)
    assert any("graph.shape=" in c for c in COMMANDS)


def test_the_python_example_binds_its_shapes_once():
    """The README's first Python example names each shape once: n and d come from the graph,
    B from the run, and nothing passes them again (the learner and the controller bind)."""
    code = re.search(r"```python\n(.*?)```", README, flags=re.S).group(1)
    assert "simulate(graph, ctrl, force" in code and "GPLearner(budget=" in code
    for again in ("graph.n", "graph.dim", "sim.batch", "n=", "dim=", "dtype="):
        assert again not in code.replace("henneberg(n=6, dim=3", ""), again
    assert code.count("batch=") == 1


@pytest.mark.slow
@pytest.mark.parametrize("command", COMMANDS)
def test_readme_command_runs(command, tmp_path):
    if "joblib" in command and not _installed("hydra_plugins.hydra_joblib_launcher"):
        pytest.skip("Hydra's joblib launcher is the [cluster] extra: pip install -e '.[cluster]'")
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
    """The rows of every benchmark table (headed ``| benchmark | case |``) of a text."""
    lines, rows = text.splitlines(), []
    head = "| benchmark | case | flockgp | peer | ratio | target | met |"
    for start in (i for i, line in enumerate(lines) if line == head):
        for line in lines[start + 2 :]:
            if not line.startswith("|"):
                break
            rows.append(line)
    return rows


def test_the_readme_quotes_benchmark_rows_as_results_md_has_them():
    """The README's headline figures are rows of benchmarks/results.md, as written there (the
    Performance page includes results.md whole, so a rerun updates it)."""
    results = (ROOT / "benchmarks" / "results.md").read_text()
    quoted = _table_rows(README)
    assert quoted and set(quoted) <= set(_table_rows(results)), set(quoted) - set(
        _table_rows(results)
    )
    assert "```{include} ../benchmarks/results.md" in PAGES["docs/performance.md"]


@pytest.mark.parametrize("page", ["README.md", *sorted(PAGES)])
def test_links_between_pages_name_pages_that_exist(page):
    """A relative link of the README or a page ([text](other.md#anchor)) names a page of docs/,
    and an image a file of the repository."""
    text, base = (README, ROOT) if page == "README.md" else (PAGES[page], ROOT / "docs")
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" in target:
            continue
        if target.startswith("_generated/"):  # made by docs/conf.py at each build
            assert target.removeprefix("_generated/") in GENERATED, (page, target)
        else:
            assert (base / target).resolve().exists(), (page, target)


#: the pages docs/conf.py generates (tests/test_docs.py checks them in the built site)
GENERATED = {"cli_reference.md", "api/index.md"} | {
    f"notebooks/{nb.stem}" for nb in (ROOT / "notebooks").glob("*.ipynb")
}
