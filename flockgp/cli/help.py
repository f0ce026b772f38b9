"""``python -m flockgp.run --help`` and the documentation's command-line reference: the config
groups, their options and what each key means, read from the packaged configs' own comments
(``key: value  # what it is``, nested keys included), each key with its default value as the
default config resolves it, or, for a key that only some options have, that option's value.

:func:`reference` reads it once, as data; :func:`help_text` prints it for a terminal and
:func:`reference_markdown` writes it as the documentation's page (``docs/conf.py``)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from importlib.resources import files

__all__ = [
    "GROUPS",
    "Group",
    "Key",
    "defaults",
    "help_text",
    "key_comments",
    "reference",
    "reference_markdown",
]

#: the config groups, in the order of the help, each with what it chooses
GROUPS = {
    "graph": "the framework: its edges, initial state and desired shape (Assumption 1)",
    "disturbance": "the unknown forces f_i of eq. (6); terms given as disturbance.agents=... "
    "make any option a custom disturbance (no disturbance=custom needed)",
    "controller": "the law: learning (eq. (17)), nominal, or the known model",
    "kernel": "the kernel of every (agent, output) GP",
    "gp": "the learner: its budget, GP kind, data policy, schedule and fits",
    "gp/model": "the GP kind: exact, or inducing-point sparse (SGPR, SVGP)",
    "gp/data": "the data policy: which samples each GP keeps (the data set (10))",
    "sim": "the simulation: horizon, step, batch, device, dtype, compilation",
    "bound": "Theorem 1's guarantee, computed after a learning run (~bound skips it)",
    "viz": "the animation",
    "experiment": "presets: the paper's scenarios, with known and nominal beside learning, "
    "and the studies (multirun presets)",
}
#: usage examples of the help's head
EXAMPLES = (
    ("python -m flockgp.run", "the tetrahedron under its disturbance, learning"),
    ("python -m flockgp.run experiment=six", "a paper scenario: learning, known, nominal"),
    ("python -m flockgp.run graph=tetra kernel=matern", "another kernel"),
    ("python -m flockgp.run gp/data=variance gp.budget=25", "25 points, event-triggered"),
    ("python -m flockgp.run -m gp.budget=25,50,100 kernel=rbf,matern", "a sweep (multirun)"),
    ("python -m flockgp.run -m hydra/launcher=joblib_cores gp.budget=50,200", "one job a core"),
    ("python -m flockgp.plot outputs/<date>/<run>", "redraw a run's figures"),
)


@dataclass(frozen=True)
class Key:
    """One config key of the reference.

    Attributes:
        path: the dotted key as given on the command line (``gp.schedule.sample_every``).
        comment: what it is, from the yaml's comment ("" where it has none).
        value: its default, as printed (None: a node, or no value to show).
        option: None where ``value`` is the default config's; otherwise the option of the group
            whose own value it is (a key that only some options have: ``graph.n`` of henneberg).
    """

    path: str
    comment: str
    value: str | None = None
    option: str | None = None


@dataclass(frozen=True)
class Group:
    """One config group: its options (name, description) and keys, the default's first."""

    name: str
    what: str
    default: str
    options: list[tuple[str, str]] = field(default_factory=list)
    keys: list[Key] = field(default_factory=list)


_LINE = re.compile(r"^(\s*)([A-Za-z_][\w]*):\s*(.*?)\s*(?:#\s*(.*))?$")
_MORE = re.compile(r"^(\s+)#\s*(.*)$")


def _doc(text: str) -> str:
    """The first comment paragraph of a yaml file (its description), as one line."""
    lines = []
    for line in text.splitlines():
        if line.startswith("# @package"):
            continue
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("# ").strip())
    return " ".join(lines)


def key_comments(text: str) -> dict[str, str]:
    """{dotted key: comment} of the keys of a yaml text that carry a comment, nested keys by
    their path (``schedule.sample_every``), a comment continued on the lines below joined."""
    out: dict[str, str] = {}
    stack: list[tuple[int, str]] = []
    last = None
    for line in text.splitlines():
        more = _MORE.match(line)
        if more and last is not None and len(more.group(1)) > last[1]:
            out[last[0]] += " " + more.group(2).strip()
            continue
        m = _LINE.match(line)
        if not m or line.lstrip().startswith("-"):
            last = None if not more else last
            continue
        indent, key, _, comment = len(m.group(1)), m.group(2), m.group(3), m.group(4)
        while stack and stack[-1][0] >= indent:
            stack.pop()
        path = ".".join([*(k for _, k in stack), key])
        stack.append((indent, key))
        if key == "defaults":
            last = None
            continue
        if comment:
            out[path] = comment.strip()
            last = (path, indent)
        else:
            last = None
    return out


#: nodes shown as one value: their keys are data (a disturbance's agents), not settings
_DATA = ("agents",)


def _flat(node, prefix: str = "") -> dict[str, object]:
    """{dotted key: value} of a plain config tree (lists, scalars and data nodes are leaves)."""
    if not isinstance(node, dict):
        return {prefix: node}
    out: dict[str, object] = {}
    for key, value in node.items():
        if key in ("_target_", "_partial_", "defaults"):
            continue
        path = f"{prefix}.{key}" if prefix else str(key)
        leaf = not isinstance(value, dict) or key in _DATA
        out.update({path: value} if leaf else _flat(value, path))
    return out


def _show(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    text = str(getattr(value, "value", value))
    if isinstance(value, (list, dict)):  # as yaml writes it: [nominal], not ['nominal']
        text = text.replace("'", "")
    return text if len(text) <= 60 else text[:56] + " ..."


def _is_node(key: str, flat: dict) -> bool:
    """Whether ``key`` is a node of the flat config ``flat`` (it has keys below it)."""
    return any(k.startswith(f"{key}.") for k in flat)


def _option_values(text: str) -> dict[str, object]:
    """{dotted key: value} of one option's yaml, as written (interpolations unresolved)."""
    import yaml

    node = yaml.safe_load(text) or {}
    return _flat(node) if isinstance(node, dict) else {}


def defaults(cfg) -> dict:
    """A composed config (:func:`flockgp.cli.app.compose`) as plain data, resolved where it
    resolves. The controller's learner is shown as ``${gp}``, the node it names, not as the
    whole learner."""
    from omegaconf import OmegaConf

    cfg = cfg.copy()
    cfg.controller.learner = "\\${gp}" if cfg.controller.get("learner") is not None else None
    return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)


def reference(defaults: dict | None = None) -> tuple[list[Key], list[Group]]:
    """The top-level keys and the groups, read from the packaged configs.

    Args:
        defaults: the composed default config (:func:`defaults`), which gives each key its
            default value; None: no values.

    Returns:
        (top-level keys, groups in the order of :data:`GROUPS`).
    """
    defaults = defaults or {}
    conf = files("flockgp.conf")
    top = (conf / "config.yaml").read_text()
    choices = dict(re.findall(r"^\s+- (\w+): (\S+)", top, flags=re.M))
    flat_top = {k: v for k, v in defaults.items() if not isinstance(v, dict)}
    top_keys = [
        Key(key, comment, _show(flat_top[key]) if key in flat_top else None)
        for key, comment in key_comments(top).items()
        if "." not in key and key != "hydra"
    ]
    groups = []
    for group, what in GROUPS.items():
        folder = conf / group
        options = sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))
        parent, _, sub = group.rpartition("/")
        if parent:  # a nested group (gp/data): its default is in the parent's default option
            text = (conf / parent / f"{choices.get(parent, '')}.yaml").read_text()
            default = dict(re.findall(r"^\s*- (\w+): (\S+)", text, flags=re.M)).get(sub, "")
        else:
            default = choices.get(group, "")
        chosen = default
        if default == "${graph}":  # the disturbance: the graph's own
            chosen = choices.get("graph", "")
            default = f"the graph's own: {chosen} under graph={chosen}"
        node_of = defaults
        for part in group.split("/"):
            node_of = node_of.get(part) if isinstance(node_of, dict) else None
        node_of = node_of if isinstance(node_of, dict) else {}
        values = _flat(node_of)
        prefix = group.replace("/", ".")
        texts = {name: (folder / f"{name}.yaml").read_text() for name in options}
        if group == "experiment":  # presets of other groups' keys, no keys of their own
            groups.append(Group(group, what, default, [(n, _doc(texts[n])) for n in options]))
            continue
        comments: dict[str, str] = {}  # every option's comments, the default's first
        for name in sorted(options, key=lambda o: o != chosen):
            for key, comment in key_comments(texts[name]).items():
                comments.setdefault(key, comment)
        subgroups = {g.split("/")[-1] for g in GROUPS if g.startswith(f"{group}/")}
        # the default's keys, each with its value; then those that only other options have,
        # with the first such option's own value
        shown = {k: Key(f"{prefix}.{k}", comments.get(k, ""), _show(v)) for k, v in values.items()}
        for name in options:
            own = _option_values(texts[name])
            for key in [*own, *key_comments(texts[name])]:
                if key in shown or _is_node(key, values) or _is_node(key, own) or key[0] == "_":
                    continue
                value = _show(own[key]) if key in own else None
                # a node of the default's that the yaml interpolates (gp.model.kernel: ${kernel})
                mine = None if isinstance(node_of.get(key), dict) else name
                shown[key] = Key(f"{prefix}.{key}", comments.get(key, ""), value, mine)
        shown = [k for key, k in shown.items() if key.split(".")[0] not in subgroups]
        groups.append(Group(group, what, default, [(n, _doc(texts[n])) for n in options], shown))
    return top_keys, groups


def _key_line(key: Key) -> str:
    value = "" if key.value is None else f" = {key.value}"
    where = f" ({key.option})" if key.option else ""
    return f"{key.path}{value}{where}" + (f": {key.comment}" if key.comment else "")


def help_text(defaults: dict | None = None) -> str:
    """The help; ``defaults`` (the composed default config, resolved where it resolves) gives
    each key's default value."""
    top_keys, groups = reference(defaults)
    out = [
        "flockgp: rigidity-based flocking control with Gaussian processes.",
        "",
        "usage: python -m flockgp.run [group=option ...] [key=value ...] [-m for a sweep]",
        *(f"  {cmd:66s} # {what}" for cmd, what in EXAMPLES),
        "",
        "A key is shown with its default; (option) marks a key that only that option has.",
        "",
        "top-level keys:",
        *(f"  {_key_line(k)}" for k in top_keys),
    ]
    for g in groups:
        out += ["", f"{g.name} (default: {g.default}): {g.what}"]
        out += [f"  {name:14s} {doc}" if len(name) < 15 else f"  {name}\n{'':17s}{doc}"
                for name, doc in g.options]  # fmt: skip
        out += [f"    {_key_line(k)}" for k in g.keys]
    out += ["", "Hydra's own options: python -m flockgp.run --hydra-help"]
    return "\n".join(out)


def _md(text: str) -> str:
    """Plain text as MyST markdown: HTML's angle brackets and emphasis markers escaped."""
    return re.sub(r"([<>*_\[\]|$])", r"\\\1", text)


def reference_markdown(cfg) -> str:
    """The command line's reference as a MyST markdown page, from the configs as the help
    reads them: every group with its options and keys, each key with its default.

    Args:
        cfg: the composed default config (:func:`flockgp.cli.app.compose`), whose values are
            the defaults shown.
    """
    top_keys, groups = reference(defaults(cfg))

    def key_item(k: Key) -> str:
        value = "" if k.value is None else f" = `{k.value}`"
        where = f" (`{k.option}` only)" if k.option else ""
        return f"- `{k.path}`{value}{where}" + (f": {_md(k.comment)}" if k.comment else "")

    out = [
        "# Command-line reference",
        "",
        "Generated from the packaged configs at each build of these pages, as "
        "`python -m flockgp.run --help` reads them: every group, its options and its keys, "
        "each key with its default value (or, marked *only*, the value of the one option that "
        "has it). Override a key as `key=value`, choose an option as `group=option`.",
        "",
        "Usage: `python -m flockgp.run [group=option ...] [key=value ...] [-m for a sweep]`, e.g.",
        "",
        *(f"- `{cmd}`: {what}" for cmd, what in EXAMPLES),
        "",
        "## Top-level keys",
        "",
        *(key_item(k) for k in top_keys),
    ]
    for g in groups:
        out += ["", f"## `{g.name}`", "", f"{_md(g.what[0].upper() + g.what[1:])}.", ""]
        out += [f"Default: {_md(g.default)}.", "", "Options:", ""]
        out += [f"- `{name}`: {_md(doc)}" for name, doc in g.options]
        if g.keys:
            out += ["", "Keys:", ""] + [key_item(k) for k in g.keys]
    return "\n".join(out) + "\n"
