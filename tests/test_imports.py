"""The core (graphs, disturbances, control, integrate, simulate, metrics, gp) imports neither
hydra nor matplotlib: only run.py / report.py and plots.py do."""

import subprocess
import sys

import pytest

CORE = ["flockgp", "flockgp.graphs", "flockgp.control", "flockgp.simulate", "flockgp.gp"]


@pytest.mark.parametrize("module", CORE)
def test_core_imports_no_hydra_or_matplotlib(module):
    code = (
        f"import sys, {module}; "
        "bad = [m for m in ('hydra', 'matplotlib', 'omegaconf') if m in sys.modules]; "
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"{module} pulls in {out.stdout.strip()}"


def test_targets_resolve_through_the_package():
    """Re-exports must not shadow the modules that the configs' _target_ paths walk."""
    from hydra.utils import get_class, get_method

    assert get_class("flockgp.simulate.SimConfig").__name__ == "SimConfig"
    assert callable(get_method("flockgp.graphs.framework"))
    assert callable(get_method("flockgp.gp.kernels.rbf"))
