"""What a run says: its start and end lines, and what it is in one line (:func:`label`, also
its figures' titles); the simulation loop logs its own progress.

The app logs them to the ``flockgp`` logger, which the CLI sends to stderr and run.log.
"""

from __future__ import annotations

import re

from flockgp.cli.help import GROUPS
from flockgp.rundir import NOT_IDENTITY

__all__ = ["RATIOS", "end_line", "label", "run_tag", "start_line"]

#: short names of the overrides most often changed, in a run dir's name
SHORT_KEYS = {"gp.budget": "b", "sim.T": "T", "sim.batch": "B", "seed": "seed",
              "gp.model.inducing": "M", "graph.n": "n", "graph.dim": "d"}  # fmt: skip
#: overrides that a run dir's name leaves out: its graph and controller are in it already,
#: and these change no result (Hydra's own keys neither)
UNNAMED = ("graph", "controller", *NOT_IDENTITY)
#: the longest tag; a longer one keeps its first parts and says how many it left out
TAG_LENGTH = 60


def run_tag(overrides, named=()) -> str:
    """What a run dir's name adds to its graph and controller: the command line's overrides,
    shortened (``kernel=matern gp.budget=25 gp/data=variance`` -> ``-matern-b25-variance``);
    the full list is in the run's ``.hydra/overrides.yaml``.

    Args:
        overrides: the overrides as given (``key=value`` strings, Hydra's task overrides).
        named: parts the name holds already (its graph and controller): left out.

    Returns:
        ``""`` (no override that names a difference), or ``-`` and the parts joined by ``-``.
    """
    parts: list[str] = []
    for item in overrides:
        key, sep, value = str(item).lstrip("+~").partition("=")
        if not sep or key.startswith("hydra") or key in UNNAMED:
            continue
        name = key.rsplit(".", 1)[-1].rsplit("/", 1)[-1]
        if key in SHORT_KEYS:
            part = f"{SHORT_KEYS[key]}{value}"
        elif value.lower() in ("true", "false"):  # viz.animate=true: animate
            part = name if value.lower() == "true" else f"no_{name}"
        elif "/" in key or key in GROUPS:  # a group's option (kernel=matern, gp/data=variance)
            part = value
        else:  # another key: its last name and value, or the name alone for a long value
            part = f"{name}{value}" if len(value) <= 12 else name
        part = re.sub(r"[^A-Za-z0-9_.+]+", "_", part).strip("_")
        if part and part not in parts and part not in named:
            parts.append(part)
    tag = ""
    for k, part in enumerate(parts):
        if len(tag) + len(part) + 1 > TAG_LENGTH:
            return f"{tag}-+{len(parts) - k}"
        tag += f"-{part}"
    return tag


def start_line(label: str, out_dir) -> str:
    """The line a run starts with: what runs, and where its artifacts go."""
    where = f"; artifacts in {out_dir}" if out_dir is not None else ""
    return f"start: {label}{where}"


#: the headline numbers by which the main run is compared with the nominal law: (label, key)
RATIOS = (("|delta|", "velocity_disagreement_final"), ("drift", "mean_velocity_drift"))


#: a ratio beyond this (or below its inverse) is one of round-off (the known model's drift,
#: 1e-13, against the nominal law's 49): the two values are given instead
ROUNDOFF_RATIO = 1e9


def _ratios(main: dict, nominal: dict) -> str:
    """``|delta| 321x lower, drift 17x lower``: nominal's over the main run's (or the inverse,
    ``higher``, where the main run's is the larger), where both runs ended ok; ``drift 1.79e-13
    against 49.2`` where one is round-off beside the other (:data:`ROUNDOFF_RATIO`)."""
    if main.get("status", "ok") != "ok" or nominal.get("status", "ok") != "ok":
        return ""
    out = []
    for name, key in RATIOS:
        a, b = main.get(key), nominal.get(key)
        if a is not None and b is not None and a > 0 and b > 0:
            r = b / a
            if not 1 / ROUNDOFF_RATIO <= r <= ROUNDOFF_RATIO:
                out.append(f"{name} {a:.3g} against {b:.3g}")
            else:
                out.append(
                    f"{name} {_times(r)}x lower" if r >= 1 else f"{name} {_times(1 / r)}x higher"
                )
    return ", ".join(out)


def _percent(p: float) -> str:
    """A percentage to 2 digits (0.31, 8.1, 12), whole from 100 on (190, not 1.9e+02)."""
    return f"{p:.0f}" if p >= 99.5 else f"{p:.2g}"


def _times(r: float) -> str:
    """A ratio r >= 1 to 3 digits; near 1, to the two decimals that tell it from 1 (1.02, not
    1; 1.00 where it is within 0.5%)."""
    return f"{r:.2f}" if r < 1.995 else f"{r:.3g}"


def end_line(metrics: dict, out_dir, elapsed: float | None = None, gps=None) -> str:
    """The line a run ends with: each variant's headline numbers, the main run against the
    nominal law where it ran beside it, and where the artifacts are.

    Args:
        metrics: the run's metrics (each variant's under ``compare``).
        out_dir: the run directory (None: none written).
        elapsed: seconds the whole run took (fits, figures, animation and bound included);
            None: the variants' loops alone (their ``wall_time_s``).
        gps: {variant: its GP report} of the variants whose metrics here lack one (a
            ``compare`` variant's is in its own metrics.json); None: none.
    """
    runs = [(metrics["controller"], metrics), *metrics.get("compare", {}).items()]
    parts = []
    for name, m in runs:
        text = (
            f"{name}: |e| {m['shape_error_final']:.3g}, |delta| "
            f"{m['velocity_disagreement_final']:.3g}, drift {m['mean_velocity_drift']:.3g}"
        )
        gp = m.get("gp") or (gps or {}).get(name)
        if m.get("force_error_relative") is not None and gp is not None:
            text += f", force error {_percent(100 * m['force_error_relative'])}%"
        gp, status = gp or {}, m.get("status", "ok")
        held, budget = gp.get("m"), gp.get("budget")
        if status == "ok" and held is not None and budget is not None and held < budget:
            text += f", budget not filled ({held} of {budget} points)"  # cut short: its status
        if status != "ok":  # the values are its last record's, not the horizon's
            at, stop = (m.get(k) for k in ("t_final", "stopped_at"))
            if isinstance(at, (int, float)):
                text += f" at t = {at:.3g} s"
            text += (
                f" ({status} at t = {stop:.3g} s)"
                if isinstance(stop, (int, float))
                else f" ({status})"
            )
        parts.append(text)
    nominal = metrics.get("compare", {}).get("nominal")
    if nominal is not None and metrics["controller"] != "nominal":
        vs = _ratios(metrics, nominal)
        if vs:
            parts.append(f"{metrics['controller']} vs nominal: {vs}")
    wall = elapsed if elapsed is not None else sum(m.get("wall_time_s") or 0.0 for _, m in runs)
    where = f"; artifacts in {out_dir}" if out_dir is not None else ""
    stopped = any(m.get("status") == "interrupted" for _, m in runs)  # a signal: not done
    head = f"interrupted after {wall:.1f} s" if stopped else f"done in {wall:.1f} s"
    return f"{head}: " + " | ".join(parts) + where


def _policy(target: str) -> str:
    """A data policy's name, as metrics.json's ``gp.policy`` gives it (the class's ``policy``;
    a class of the user's without one: its name)."""
    import importlib

    module, _, name = target.rpartition(".")
    try:
        policy = getattr(getattr(importlib.import_module(module), name), "policy", None)
    except (ImportError, AttributeError, ValueError):  # refused where the learner is built
        policy = None
    return str(getattr(policy, "value", policy or target.rsplit(".", 1)[-1].lower()))


def label(
    cfg, graph, disturbance: str, learns: bool | None = None, compare=None, variant=None
) -> str:
    """What a run is, in one line: scenario, controllers, the GP setting (where ``learns``;
    None: where any variant learns), sizes and horizon; ``compare``: the variants that run
    beside the main controller (None: ``cfg.compare``); ``variant``: one of them, whose own
    figures the line titles (``nominal, beside learning``; None or the main controller: the
    run's ``learning vs nominal``)."""
    others = list(cfg.compare if compare is None else compare)
    main = str(cfg.controller.name)
    ctrl = main + (f" vs {', '.join(others)}" if others else "")
    if variant is not None and str(variant) != main:
        ctrl = f"{variant}, beside {main}"
    kernel = str(cfg.kernel._target_).rsplit(".", 1)[-1].rstrip("_")
    if "nu" in cfg.kernel:
        kernel += f" {cfg.kernel.nu}"
    kind = str(cfg.gp.model._target_).rsplit(".", 1)[-1].lower()
    policy = _policy(str(cfg.gp.data._target_))
    fit = f", {cfg.gp.fit.optimizer} fit" if "fit" in cfg.gp else ""
    gp = f"; {kernel} kernel, {kind} GP{fit}, budget {cfg.gp.budget}, data {policy}"
    if learns is None:
        learns = cfg.controller.get("learner") is not None or "learning" in others
    return (
        f"graph {graph.name}, disturbance {disturbance}: {ctrl}{gp if learns else ''}; "
        f"n = {graph.n}, d = {graph.dim}, B = {cfg.sim.batch}, T = {float(cfg.sim.T):g} s"
    )
