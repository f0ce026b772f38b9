"""The package's structure: what the core imports, the import graph, and the matplotlib
backend left alone."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from _tiers import quick_sample

PACKAGE = Path(__file__).resolve().parents[1] / "flockgp"
CORE = [
    "flockgp",
    "flockgp.graphs",
    "flockgp.control",
    "flockgp.simulate",
    "flockgp.metrics",
    "flockgp.disturbances",
    "flockgp.gp",
    "flockgp.bound",
    "flockgp.viz",
    "flockgp.artifacts",
    "flockgp.study",
    "flockgp.study.sweep",
    "flockgp.study.report",
]


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(path: Path) -> set[str]:
    """Every module named by an import statement anywhere in the file (lazy ones included)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


@pytest.mark.parametrize("module", quick_sample(CORE, 3, single=True))
def test_core_imports_no_hydra_or_matplotlib(module):
    code = (
        f"import sys, {module}; "
        "bad = [m for m in ('hydra', 'matplotlib', 'omegaconf') if m in sys.modules]; "
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"{module} pulls in {out.stdout.strip()}"


def _cli(module: str) -> bool:
    """The CLI layer: the flockgp.cli package and its entry module flockgp.run."""
    return module in ("flockgp.cli", "flockgp.run") or module.startswith("flockgp.cli.")


@pytest.mark.parametrize("module", sorted(MODULES))
def test_only_the_cli_imports_hydra_or_omegaconf(module):
    """Hydra and OmegaConf are the CLI layer's: the app, its multirun callback, its help, the
    config schema; no other module names them, even lazily."""
    found = {m for m in _imports(MODULES[module]) if m.split(".")[0] in ("hydra", "omegaconf")}
    assert not found or _cli(module), f"{module} imports {found}"


def test_import_graph_has_no_cycles():
    graph = {m: {n for n in _imports(p) if n in MODULES and n != m} for m, p in MODULES.items()}
    # a package's __init__ re-exports its modules; an edge into a package is an edge to it
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            if m.startswith(n + "."):  # a submodule importing its own package's name
                continue
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*stack, m, n]))
            if n not in state:
                visit(n, [*stack, m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


@pytest.mark.slow  # every figure drawn in a fresh interpreter
@pytest.mark.parametrize("backend", ["svg", "pdf"])
def test_plots_leave_the_backend_alone(backend):
    """Importing flockgp.viz.figures and making every figure keeps the backend a notebook chose."""
    code = f"""
import matplotlib
matplotlib.use({backend!r})
from flockgp.viz import figures as plots
from flockgp.run import compose, run_variants
runs = run_variants(compose(["graph=triangle", "sim.T=0.2", "compare=[nominal]",
                             "gp.fit.iters=2", "gp.fit.warm_iters=1", "gp.budget=4"]))
res = {{k: r.result for k, r in runs.items()}}
figs = {{**plots.run_figures(res["learning"], "t"), **plots.compare_figures(res, "t")}}
assert set(figs) >= {{"trajectories", "metrics", "forces", "compare_metrics"}}, set(figs)
print(matplotlib.get_backend())
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == backend


def test_targets_resolve_through_the_package():
    """Re-exports must not shadow the modules that the configs' _target_ paths walk."""
    from hydra.utils import get_class, get_method

    assert get_class("flockgp.simulate.SimConfig").__name__ == "SimConfig"
    assert callable(get_method("flockgp.graphs.framework"))
    assert callable(get_method("flockgp.graphs.henneberg"))
    assert callable(get_method("flockgp.gp.kernels.rbf"))
    assert get_class("flockgp.gp.learner.GPLearner").__name__ == "GPLearner"


#: what the GP layer must not import: the loop and the layers above it
NOT_FOR_GP = ("flockgp.simulate", "flockgp.integrate", "flockgp.monitor", "flockgp.fused",
              "flockgp.control", "flockgp.cli", "flockgp.run", "flockgp.viz", "flockgp.study",
              "flockgp.artifacts", "flockgp.bound")  # fmt: skip


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m.startswith("flockgp.gp")))
def test_a_gp_module_imports_nothing_of_the_loop(module):
    """The GP kinds, their data and fits know nothing of the loop that uses them."""
    bad = sorted(n for n in _imports(MODULES[module])
                 if any(n == p or n.startswith(p + ".") for p in NOT_FOR_GP))  # fmt: skip
    assert not bad, f"{module} imports {bad}"
