"""Docstrings state contracts (Google style): every public callable of flockgp (outside
flockgp/cli/, which has its own owner) has a docstring with a one-line summary, ``Args:``
naming each parameter, ``Returns:`` (or ``Yields:``) where it returns a value and ``Raises:``
naming the ParameterError, NumericalError or ValueError that its own body raises; no docstring
or comment holds a measured number or history (those live in benchmarks/, the README and docs/).

Public: the names in a module's ``__all__``; for a class, the methods and properties defined
in the class itself whose names do not start with an underscore. A class documents its
constructor's parameters in the class docstring (``Args:``; a dataclass may use
``Attributes:``).
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import io
import pkgutil
import re
import textwrap
import tokenize
from pathlib import Path

import pytest

import flockgp

SKIPPED_PACKAGE = "flockgp.cli"  # the CLI's docstrings are another engineer's work
ROOT = Path(flockgp.__file__).parent


def _module_names() -> list[str]:
    names = ["flockgp"]

    def walk(package) -> None:
        for info in pkgutil.iter_modules(package.__path__, package.__name__ + "."):
            if info.name == SKIPPED_PACKAGE or info.name.startswith(SKIPPED_PACKAGE + "."):
                continue
            names.append(info.name)
            if info.ispkg:
                walk(importlib.import_module(info.name))

    walk(flockgp)
    return sorted(names)


MODULES = _module_names()


def _ours(obj) -> bool:
    module = getattr(obj, "__module__", None) or ""
    own = module == "flockgp" or module.startswith("flockgp.")
    return own and not (module == SKIPPED_PACKAGE or module.startswith(SKIPPED_PACKAGE + "."))


def _members(cls) -> list[tuple[str, object, str]]:
    """(name, function or property, kind) of the public members defined in ``cls`` itself."""
    out = []
    for name, raw in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(raw, property):
            out.append((name, raw, "property"))
        elif isinstance(raw, staticmethod):
            out.append((name, raw.__func__, "staticmethod"))
        elif isinstance(raw, classmethod):
            out.append((name, raw.__func__, "classmethod"))
        elif inspect.isfunction(raw):
            out.append((name, raw, "method"))
    return out


def _callables() -> dict[str, tuple[object, str]]:
    """{qualified name: (object, kind)} of every public callable, each once."""
    found: dict[str, tuple[object, str]] = {}
    for module_name in MODULES:
        module = importlib.import_module(module_name)
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if not callable(obj) or not _ours(obj):
                continue
            key = f"{obj.__module__}.{obj.__qualname__}"
            if inspect.isclass(obj):
                found[key] = (obj, "class")
                for member, fn, kind in _members(obj):
                    found[f"{key}.{member}"] = (fn, kind)
            else:
                found[key] = (obj, "function")
    return found


CALLABLES = _callables()

# ------------------------------------------------------------------ reading the sections
#: an entry of an Args-like section: ``name:``, ``name (type):``, ``*args:``, ``x, y:``
_NAME = r"\*{0,2}[A-Za-z_]\w*"
_ENTRY = re.compile(rf"^({_NAME}(?:\s*,\s*{_NAME})*)\s*(?:\([^)]*\))?:(\s|$)")


def _section(doc: str, *titles: str) -> list[str] | None:
    """The lines of the first section titled one of ``titles`` (dedented), or None."""
    lines = doc.splitlines()
    for i, line in enumerate(lines):
        head = line.strip()
        if head.rstrip(":") in titles and head.endswith(":"):
            indent = len(line) - len(line.lstrip())
            body = []
            for nxt in lines[i + 1 :]:
                if nxt.strip() and len(nxt) - len(nxt.lstrip()) <= indent:
                    break
                body.append(nxt)
            return textwrap.dedent("\n".join(body)).splitlines()
    return None


def _entries(doc: str, *titles: str) -> set[str] | None:
    """The names a section's entries document (``x:``, ``x (int):``, ``x, y:``), or None."""
    body = _section(doc, *titles)
    if body is None:
        return None
    names: set[str] = set()
    for line in body:
        if line[:1].isspace():  # an entry's continuation
            continue
        m = _ENTRY.match(line)
        if m:
            names |= {n.strip().lstrip("*") for n in m.group(1).split(",")}
    return names


#: what may stand before the colon of a Returns section's first line: a type (``dict: ...``)
_TYPE = re.compile(r"^[A-Za-z_][\w.]*(\[[^\]]*\])?$")


#: roles and literals, inside which napoleon does not split a field on its colon
_XREF = re.compile(r"(:(?:[a-zA-Z0-9]+[-_+:.])*[a-zA-Z0-9]+:`.+?`)|(``.+?``)|(`.+?`)")


def _type_head(line: str) -> str | None:
    """The text before the first colon outside roles and literals (napoleon's type), or None."""
    plain = _XREF.sub(lambda m: "x" * len(m.group(0)), line)
    i = plain.find(":")
    return None if i < 0 else line[:i].strip()


def _parameters(fn, skip_first: bool) -> list[str]:
    params = list(inspect.signature(fn).parameters.values())
    if skip_first and params:
        params = params[1:]
    variadic = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    return [p.name for p in params if p.kind not in variadic]


def _body(fn) -> ast.AST | None:
    """The function's own definition (no nested functions), or None without source."""
    try:
        source = textwrap.dedent(inspect.getsource(fn))
    except (OSError, TypeError):
        return None
    tree = ast.parse(source)
    return next((n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.Lambda)), None)


def _own_nodes(fn_node) -> list[ast.AST]:
    """The nodes of a function body, less those of nested functions and classes."""
    out, todo = [], list(ast.iter_child_nodes(fn_node))
    while todo:
        node = todo.pop()
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda | ast.ClassDef):
            continue
        out.append(node)
        todo.extend(ast.iter_child_nodes(node))
    return out


def _returns_value(fn) -> tuple[bool, bool]:
    """(whether ``fn`` returns a value, whether it yields), from its annotation and body."""
    node = _body(fn)
    nodes = _own_nodes(node) if node is not None else []
    yields = any(isinstance(n, ast.Yield | ast.YieldFrom) for n in nodes)
    annotation = inspect.signature(fn).return_annotation
    if annotation is not inspect.Signature.empty:
        return annotation not in (None, "None", "NoReturn"), yields
    returns = any(isinstance(n, ast.Return) and n.value is not None for n in nodes)
    return returns, yields


#: the exceptions a ``Raises:`` section must name where the body raises them itself
CHECKED_RAISES = ("ParameterError", "NumericalError", "ValueError")


def _raised(fn) -> set[str]:
    node = _body(fn)
    if node is None:
        return set()
    out = set()
    for n in _own_nodes(node):
        if isinstance(n, ast.Raise) and n.exc is not None:
            exc = n.exc.func if isinstance(n.exc, ast.Call) else n.exc
            name = exc.id if isinstance(exc, ast.Name) else getattr(exc, "attr", None)
            if name in CHECKED_RAISES:
                out.add(name)
    return out


def _constructor(cls):
    """The class's ``__init__`` (its own, an inherited one, or the one @dataclass writes) where
    flockgp defines it; None for Enum's, an exception's builtin one, a base library's."""
    init = cls.__init__
    if not _ours(init) or not inspect.isfunction(init):
        return None
    return init


# ------------------------------------------------------------------ the checks
@pytest.mark.parametrize("name", sorted(CALLABLES))
def test_docstring_states_the_contract(name: str) -> None:
    obj, kind = CALLABLES[name]
    doc = obj.__doc__
    if kind == "class":
        doc = obj.__dict__.get("__doc__")  # not a base class's
        if dataclasses.is_dataclass(obj) and (doc or "").startswith(f"{obj.__name__}("):
            doc = None  # the signature that @dataclass writes where the class has no docstring
    assert doc and doc.strip(), f"{name}: no docstring"
    doc = inspect.cleandoc(doc)
    lines = doc.splitlines()
    assert len(lines) == 1 or not lines[1].strip(), f"{name}: the summary is not one line"
    if kind == "property":
        return
    if kind == "class":
        init = _constructor(obj)
        if init is None:
            return
        params = _parameters(init, skip_first=True)
        titles = ("Args", "Attributes") if dataclasses.is_dataclass(obj) else ("Args",)
        raised = _raised(init)
        post = getattr(obj, "__post_init__", None)
        if dataclasses.is_dataclass(obj) and post is not None and _ours(post):
            raised |= _raised(post)
    else:
        params = _parameters(obj, skip_first=kind in ("method", "classmethod"))
        titles = ("Args",)
        raised = _raised(obj)
        returns, yields = _returns_value(obj)
        if returns or yields:
            want = ("Yields", "Returns") if yields else ("Returns",)
            section = _section(doc, *want)
            assert section is not None, f"{name}: no {want[0]}: section"
            first = next((line for line in section if line.strip()), "")
            head = _type_head(first)
            assert head is None or _TYPE.match(head), (
                f"{name}: {want[0]}: napoleon reads {head!r} as the type (before the colon)"
            )
    if params:
        documented = _entries(doc, *titles)
        assert documented is not None, f"{name}: no {titles[0]}: section for {params}"
        missing = [p for p in params if p not in documented]
        assert not missing, f"{name}: {titles[0]}: does not name {missing}"
    if raised:
        section = _section(doc, "Raises")
        assert section is not None, f"{name}: raises {sorted(raised)} but has no Raises:"
        text = "\n".join(section)
        missing = [e for e in sorted(raised) if e not in text]
        assert not missing, f"{name}: Raises: does not name {missing}"


# ------------------------------------------------------------------ no measurements, no history
_UNIT = r"(?:x|×|times|ns|µs|us|ms|s|sec|seconds?|min|minutes?|h|hours?|[KMGT]i?B|%)"
_TIME = r"(?:ns|µs|us|ms|s|sec|seconds?|min|minutes?|h|hours?|[KMGT]i?B)"
_NUMBER = r"\d+(?:\.\d+)?(?:\s*[-–]\s*\d+(?:\.\d+)?)?"
MEASURED = re.compile(
    "|".join(
        [
            # a quantity of time, memory or speed-up after a word that reports a measurement
            rf"\b(?:faster|slower|took|takes|taking|about|around|roughly|approximately|was|were"
            rf"|costs?|spends?|here)\b[^.;\n]{{0,40}}?(?<![\w.^/*])~?{_NUMBER}\s*{_UNIT}(?!\w)",
            r"\b(?:about|around|roughly)\s+a\s+(?:few\s+)?[KMGT]i?B\b",  # about a GB
            rf"~\s*{_NUMBER}\s*{_UNIT}(?!\w)",  # ~35 us, ~0.2 s, ~94%
            # a range of times or sizes (5-8 s, 1-2 minutes, 3-10 s): what a run took
            rf"(?<![\w.^/*])\d+(?:\.\d+)?\s*[-–]\s*\d+(?:\.\d+)?\s*{_TIME}(?!\w)",
            rf"(?<![\w.^/*]){_NUMBER}\s*{_TIME}\s+here\b",  # 1.6 s here
            r"\b(?:milli|micro|nano)seconds\b",
            rf"(?<![\w.^/*]){_NUMBER}x\s+(?:faster|slower|eager|fewer|more)\b",  # 3.7x eager
            rf"(?<![\w.^/*]){_NUMBER}\s*x\s+(?:faster|slower)\b",  # 5-15 x slower
            r"\bmeasured\b",
            r"\(was\b",
            r"\bused to\b",
            r"\bno longer\b",
            r"\bpreviously\b",
            r"\bformerly\b",
            r"\bpy-spy\b",
            r"\bon this machine\b",
        ]
    ),
    re.IGNORECASE,
)

#: (where, the flagged text) pairs that are not measurements; none so far
ALLOWED: set[tuple[str, str]] = set()


def _texts() -> list[tuple[str, str]]:
    """(where, text) of every docstring and comment of the checked modules."""
    out = []
    for module_name in MODULES:
        module = importlib.import_module(module_name)
        path = Path(module.__file__)
        source = path.read_text()
        where = path.relative_to(ROOT.parent).as_posix()
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
                doc = ast.get_docstring(node, clean=False)
                if doc:
                    out.append((f"{where}:{getattr(node, 'lineno', 1)}", doc))
        for tok in tokenize.generate_tokens(io.StringIO(source).readline):
            if tok.type == tokenize.COMMENT:
                out.append((f"{where}:{tok.start[0]}", tok.string))
    return out


def test_the_walk_finds_the_package() -> None:
    assert "flockgp.gp.model" in MODULES and "flockgp.bound.guarantee" in MODULES
    assert not any(m.startswith(SKIPPED_PACKAGE) for m in MODULES)
    assert len(CALLABLES) > 300


@pytest.mark.parametrize(
    "text",
    [
        "3.5x slower at 768 GPs",
        "about 0.8 GB",
        "compiled in 3-10 s (measured, tetrahedron)",
        "took 92 s",
        "(was 6.0 ms)",
        "~35 us",
        "1 step 3.7x eager",
        "the loop used to recompile",
        "a slow (subnormal) path, 5-15x slower",
        "one thread: 5-8 s to grow, 1-3 s for its rank test",
        "imports torch._dynamo, 1.6 s here",
        "up to 1-2 minutes for a new one",
        "the factors take about a GB",
        "adds milliseconds of bookkeeping",
    ],
)
def test_the_pattern_flags_measurements(text: str) -> None:
    assert MEASURED.search(text)


@pytest.mark.parametrize(
    "text",
    [
        "beta = sqrt(2 B^2 + 300 gamma ln^3((m + 1) / delta))",
        "a line every 10%, 5 s apart",
        "T: horizon [s]; dt: the RK4 step [s]",
        "(n x B) agent states",
        "seconds between measurements (the data set (10))",
        "about k/8 new ones (one while k < 16)",
        "eq. (11), Lemma 1, Theorem 1, Section 5",
    ],
)
def test_the_pattern_spares_math(text: str) -> None:
    assert not MEASURED.search(text)


def test_no_measured_numbers_or_history() -> None:
    found = []
    for where, text in _texts():
        for m in MEASURED.finditer(text):
            if (where.split(":")[0], m.group(0)) not in ALLOWED:
                found.append(f"{where}: {m.group(0)!r}")
    assert not found, "measurements or history in docstrings/comments:\n" + "\n".join(found)
