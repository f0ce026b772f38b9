"""Sphinx configuration of flockgp's documentation site.

Build it with ``python -m sphinx -W -b html docs docs/_build/html`` (the ``[docs]`` extra);
``tests/test_docs.py`` builds it so, warnings as errors. Three kinds of page are generated at
each build into ``docs/_generated/`` (not committed), so that they cannot go stale:

- the API reference, one page per module of ``flockgp``, from the docstrings of its public names
  (its ``__all__``);
- the command line's reference, from the packaged configs, as ``python -m flockgp.run --help``
  reads them (``flockgp.cli.help.reference``);
- the notebooks, copied from ``notebooks/`` and rendered (committed without outputs, so they
  show as code).
"""

from __future__ import annotations

import importlib
import pkgutil
import re
import shutil
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
GENERATED = DOCS / "_generated"
sys.path.insert(0, str(ROOT))

project = "flockgp"
author = "the flockgp developers"
copyright = "2026, the flockgp developers"  # noqa: A001 (Sphinx's name)
release = importlib.import_module("flockgp").__version__

extensions = [
    "myst_nb",  # markdown pages (MyST) and the notebooks
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",  # the docstrings' Args / Returns sections
    "sphinx.ext.viewcode",
]
source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "**.ipynb_checkpoints"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
nb_execution_mode = "off"  # the notebooks are executed by tests/test_notebooks.py
html_theme = "furo"
html_title = f"flockgp {release}"

autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
# the docstrings name torch, gpytorch and numpy types; without their inventories (no network in
# CI, so no intersphinx) these stay plain text, which is not an error
nitpicky = False
suppress_warnings = ["myst.header"]  # pages included into others start below level 1

#: packages whose modules the API reference covers, in the order of the reference's index
PACKAGES = ("flockgp", "flockgp.gp", "flockgp.bound", "flockgp.viz", "flockgp.study",
            "flockgp.cli")  # fmt: skip
#: entry-point modules, documented by their docstring alone (they re-export or run)
ENTRY_POINTS = {"flockgp.run", "flockgp.plot", "flockgp.report"}


def _modules() -> list[str]:
    names = []
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        names.append(pkg)
        for info in pkgutil.iter_modules(mod.__path__, prefix=f"{pkg}."):
            if not info.ispkg and not info.name.split(".")[-1].startswith("_"):
                names.append(info.name)
    return names


def _module_page(name: str) -> str:
    mod = importlib.import_module(name)
    title = f"`{name}`"
    lines = [f"# {title}", "", "```{eval-rst}"]
    if hasattr(mod, "__path__") or name in ENTRY_POINTS:
        # a package or an entry point: its docstring, and links to where its names live
        lines += [f".. automodule:: {name}", "   :no-members:", ""]
        exported = [n for n in getattr(mod, "__all__", []) if not n.startswith("_")]
        if exported:
            lines += ["**Names it exports** (documented where they are defined):", ""]
            for n in exported:
                obj = getattr(mod, n)
                home = getattr(obj, "__module__", None) or name
                target = f"{home}.{getattr(obj, '__qualname__', n)}"
                lines.append(f"- :py:obj:`{n} <{target}>`")
            lines.append("")
    else:
        lines += [f".. automodule:: {name}", ""]
    lines += ["```", ""]
    return "\n".join(lines)


def _write(path: Path, text: str) -> None:
    """Write only a changed file, so that Sphinx rebuilds only what changed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def _generate() -> None:
    api = GENERATED / "api"
    names = _modules()
    for name in names:
        _write(api / f"{name}.md", _module_page(name))
    toc = "\n".join(names)
    _write(
        api / "index.md",
        "# API reference\n\nEvery module of `flockgp`, from the docstrings of its public names "
        "(its `__all__`). A package's page names what it re-exports and links each name to the "
        "module that defines it.\n\n"
        f"```{{toctree}}\n:maxdepth: 1\n\n{toc}\n```\n",
    )
    from flockgp.cli.help import reference_markdown
    from flockgp.run import compose

    _write(GENERATED / "cli_reference.md", reference_markdown(compose()))
    notebooks = GENERATED / "notebooks"
    notebooks.mkdir(parents=True, exist_ok=True)
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        target = notebooks / nb.name
        if not target.exists() or target.read_bytes() != nb.read_bytes():
            shutil.copyfile(nb, target)
    stale = {p.name for p in notebooks.glob("*.ipynb")} - {
        p.name for p in (ROOT / "notebooks").glob("*.ipynb")
    }
    for name in stale:
        (notebooks / name).unlink()


_generate()

_LITERAL = re.compile(r"(``.*?``|`[^`]*`_?|:\w+:`[^`]*`)")
_MARKUP = re.compile(r"(?<!\\)([|*])|(?<=\w)_(?=[\s,.;:)\]]|$)")


def _plain_maths(app, what, name, obj, options, lines: list[str]) -> None:
    """The docstrings write maths as plain text (|e|, n*B, k_v, sum_): escape reST's markup
    characters outside literals, roles and literal blocks, so that they read as written."""
    block = None  # the indent of the paragraph that opened a literal block (``::``)
    for i, line in enumerate(lines):
        indent = len(line) - len(line.lstrip())
        if block is not None:
            if not line.strip() or indent > block:
                continue
            block = None
        if line.rstrip().endswith("::"):
            block = indent
        if line.lstrip().startswith(">>>"):
            continue
        parts = _LITERAL.split(line)
        parts[::2] = [_MARKUP.sub(lambda m: "\\" + m.group(0), p) for p in parts[::2]]
        lines[i] = "".join(parts)


def setup(app):
    app.connect("autodoc-process-docstring", _plain_maths)
