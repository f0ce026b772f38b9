"""The documentation site builds with warnings as errors, and covers what it promises: an API
page for every module of flockgp, the command-line reference generated from the configs, and
the notebooks."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# one worker builds the site: the build writes docs/_generated/ in the source tree
pytestmark = pytest.mark.xdist_group("docs")


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    pytest.importorskip("sphinx", reason="the [docs] extra builds the site")
    pytest.importorskip("myst_nb", reason="the [docs] extra builds the site")
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-E", "-b", "html",
         str(ROOT / "docs"), str(out)],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    return out


def _modules() -> list[str]:
    import flockgp

    out = []
    for info in pkgutil.walk_packages(flockgp.__path__, "flockgp."):
        if not info.name.split(".")[-1].startswith("_") and "conf" not in info.name.split("."):
            out.append(info.name)
    return out


@pytest.mark.slow
def test_every_module_has_an_api_page_with_its_public_names(site):
    for name in ["flockgp", *_modules()]:
        page = site / "_generated" / "api" / f"{name}.html"
        assert page.exists(), name
        html = page.read_text()
        mod = importlib.import_module(name)
        exports = hasattr(mod, "__path__") or name in (
            "flockgp.run",
            "flockgp.plot",
            "flockgp.report",
        )
        for public in (n for n in getattr(mod, "__all__", []) if not n.startswith("_")):
            # a module documents each of its names (its anchor); a package links each to the
            # module that defines it
            obj = getattr(mod, public)
            home = getattr(obj, "__module__", None) or name
            target = f"{home}.{getattr(obj, '__qualname__', public)}"
            if not exports:  # documented here, re-exports too
                assert f'id="{name}.{public}"' in html, (name, public)
            elif home != name:  # a link to where it is documented
                assert f'#{target}"' in html, (name, public, target)
            else:
                assert public in html, (name, public)


@pytest.mark.slow
def test_the_cli_reference_names_every_group_and_key_with_its_default(site):
    assert (site / "_generated" / "cli_reference.html").exists()
    page = (ROOT / "docs" / "_generated" / "cli_reference.md").read_text()  # as built
    for text in ("- `gp.budget` = `200`:", "- `gp.schedule.refit_growth` = `null`:",
                 "- `graph.n` = `6` (`henneberg` only):", "- `sim.compile` = `auto`:",
                 "## `experiment`", "- `ablation_budget_kernel`:"):  # fmt: skip
        assert text in page, text


@pytest.mark.slow
def test_the_notebooks_and_pages_are_rendered(site):
    for nb in (ROOT / "notebooks").glob("*.ipynb"):
        assert (site / "_generated" / "notebooks" / f"{nb.stem}.html").exists(), nb.name
    for page in (ROOT / "docs").glob("*.md"):
        assert (site / f"{page.stem}.html").exists(), page.name
