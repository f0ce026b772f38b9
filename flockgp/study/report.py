"""A sweep's report: one row per setting, pooled over seeds and batch members.

    python -m flockgp.report multirun/2026-12-14/20-30-00 [--keys lyapunov_final,gp.m]

writes ``summary.csv``, ``summary.md`` and the figures (``summary.png``, ``summary_<key>.png``)
into the sweep dir. A setting is the overrides of a job (``.hydra/overrides.yaml``, as written:
``gp.budget=50``, ``kernel=matern``, ``gp/data=window``) less ``seed`` and the keys that do not
change a result: jobs that differ only in their seed pool together. A job with ``sim.batch=K``
adds its K members (``metrics.json``'s ``members``; a scalar without one, as the fit time, adds
one sample per job), so that a cell is the mean and sample std over seeds and members, and their
count. Where the jobs ran controllers beside the main one (``compare=[nominal]``,
``compare=[known,nominal]``), each one's values stand beside, pooled the same way. Only runs
that ended ok are pooled; the others are listed: diverged, failed, invalid, crashed, and running
(no metrics.json or error.json yet: running, or killed). It works on partial sweeps and on
sweeps still running.

Here: the jobs read back, their aggregation, and the tables (summary.md: the counts, the table
of settings, the jobs not pooled; summary.csv: every number at full precision); the figures are
drawn by :mod:`flockgp.viz.report`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from flockgp.artifacts import atomic_write
from flockgp.errors import OneLineParser, ParameterError
from flockgp.metrics import with_unit
from flockgp.study.values import null_means, shown, sort_key, variant_names

__all__ = [
    "BUDGET_KEYS",
    "DEFAULT_KEYS",
    "POLICY_KEYS",
    "LABELS",
    "Job",
    "Row",
    "SweepsError",
    "aggregate",
    "check_keys",
    "check_one_sweep",
    "collect",
    "declared_keys",
    "fixed_overrides",
    "jobs",
    "main",
    "main_controllers",
    "markdown",
    "objectives",
    "scenarios",
    "sweep_id",
    "sweep_state",
    "sweeps_below",
    "table_csv",
    "unfilled",
    "variant_names",
    "write",
]

#: the metrics of a report (a dotted key reads a nested one: gp.fit_time_s)
DEFAULT_KEYS = (
    "velocity_disagreement_final",
    "shape_error_final",
    "mean_velocity_drift",
    "force_rmse_disturbed",
    "gp.fit_time_s",
)
#: the report's column names of the metrics, by their metrics.json key (the table adds
#: their units, :data:`flockgp.metrics.UNITS`)
LABELS = {
    "velocity_disagreement_final": "late |delta|",
    "shape_error_final": "|e| final",
    "mean_velocity_drift": "drift",
    "force_rmse_disturbed": "force RMSE (disturbed)",
    "gp.fit_time_s": "fit time (s)",
    "lyapunov_normalized_final": "V/V(0) final",
    "gp.switches": "switches",
    "gp.last_switch_time": "last switch (s)",
    "gp.m": "points m",
}
#: added to the report of a sweep that varies the data policy (``gp/data`` or a
#: ``gp.data.*`` key): Assumption 2's count of data switches and the time of the last
POLICY_KEYS = ("gp.switches", "gp.last_switch_time")
#: added to the report of a sweep that varies the budget: the data width the runs reached
BUDGET_KEYS = ("gp.m",)
#: override keys that change no result (summary.png's title leaves them out)
NO_RESULT = ("resume", "progress", "verbose", "figures", "figure_format")
#: override keys that are not part of a setting: the seed pools, the others change no result
NOT_A_SETTING = ("seed", *NO_RESULT)
#: the most shared overrides that summary.png's title names
TITLE_OVERRIDES = 8
NONE = (math.nan, math.nan, 0)  # (mean, std, n) of no sample


@dataclass
class Job:
    """One job dir of a sweep: its overrides as written, its status and metrics.

    Attributes:
        name: the job dir, relative to the sweep dir.
        overrides: {key: value as written}, from ``.hydra/overrides.yaml``.
        status: the main controller's: ok (also where a controller run beside it did not
            end ok: metrics.json's ``compare``), diverged, failed, interrupted, invalid,
            crashed, corrupt (a file of the job that is not what it should be), stale (a job
            of an earlier sweep) or running.
        metrics: its metrics.json, or None.
        error: why it is not ok (None where it is).
    """

    name: str
    overrides: dict[str, str]
    status: str  # ok | diverged | failed | invalid | crashed | running
    metrics: dict | None = None
    error: str | None = None


@dataclass
class Row:
    """One setting: its values, its jobs and, per metric, (mean, std, count) of the samples.

    Attributes:
        setting: {swept key: value}.
        jobs: its :class:`Job` s.
        stats: {metric: (mean, sample std, count)} over the ok runs' members (the main
            controller).
        variants: {name: the same} of each controller the runs ran beside it (metrics.json's
            ``compare``), over the ok runs whose variant ended ok, in the order they ran.
        nulls: {metric: count} of the null samples that ``stats`` leaves out (a member that
            never settled: ``settling_time``).
        variant_nulls: {name: the same} of each controller run beside the main one.
    """

    setting: dict[str, str]
    jobs: list[Job]
    stats: dict[str, tuple[float, float, int]] = field(default_factory=dict)
    variants: dict[str, dict[str, tuple[float, float, int]]] = field(default_factory=dict)
    nulls: dict[str, int] = field(default_factory=dict)
    variant_nulls: dict[str, dict[str, int]] = field(default_factory=dict)


def _parse_override(text: str) -> tuple[str, str]:
    key, _, value = str(text).partition("=")
    return key.lstrip("+"), value


def _read_json(path: Path) -> tuple[dict | None, str | None]:
    """(the file's dict, None), or (None, why) where it is absent or corrupt."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, f"{path.name}: cannot read it ({exc.strerror})"
    try:
        value = json.loads(text)
    except ValueError:
        return None, f"{path.name}: not JSON (truncated or corrupt)"
    if not isinstance(value, dict):
        return None, f"{path.name}: holds a {type(value).__name__}, not an object"
    return value, None


def _overrides(job: Path, record: dict | None) -> tuple[dict[str, str], str | None]:
    if record is not None and isinstance(record.get("overrides"), list):
        listed = record["overrides"]
    else:
        try:
            listed = yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text()) or []
        except OSError:  # being written by the job's start right now
            listed = []
        except yaml.YAMLError:
            return {}, ".hydra/overrides.yaml: not YAML"
    if not isinstance(listed, list) or not all(isinstance(o, str) for o in listed):
        return {}, ".hydra/overrides.yaml: not a list of overrides"
    return dict(_parse_override(o) for o in listed), None


def _job(sweep: Path, job: Path, current: str | None) -> Job:
    from flockgp.artifacts import failed_variants
    from flockgp.rundir import read_record

    name = job.relative_to(sweep).as_posix()
    if (job / ".hydra").is_symlink() or not (job / ".hydra").is_dir():
        return Job(name, {}, "corrupt", None, ".hydra: not a folder")
    record = read_record(job)
    ov, bad = _overrides(job, record)
    if bad:
        return Job(name, ov, "corrupt", None, bad)
    if current is not None and (record or {}).get("sweep") != current:
        return Job(name, ov, "stale", None, "a job of an earlier sweep (not in this one)")
    metrics, bad = _read_json(job / "metrics.json")
    if metrics is not None:
        try:
            failed_variants(metrics)  # a run's metrics: its variants' statuses readable
        except (AttributeError, KeyError, TypeError):
            return Job(name, ov, "corrupt", None, "metrics.json: not a run's metrics")
        for part in ("members", "compare"):
            if not isinstance(metrics.get(part, {}), dict):
                return Job(name, ov, "corrupt", None, f"metrics.json: '{part}' is not an object")
        if metrics.get("status", "ok") == "ok":  # the main controller: pooled (a variant
            return Job(name, ov, "ok", metrics, None)  # that did not end ok: listed apart)
        why = metrics.get("error") or f"stopped at t={metrics.get('stopped_at')}"
        return Job(name, ov, str(metrics.get("status")), metrics, str(why))
    if bad:
        return Job(name, ov, "corrupt", None, bad)
    error, bad = _read_json(job / "error.json")
    if bad:
        return Job(name, ov, "corrupt", None, bad)
    if error is not None:
        return Job(name, ov, str(error.get("status", "crashed")), None, str(error.get("error")))
    return Job(name, ov, "running", None, "no metrics.json yet (running, or killed)")


def _natural(name: str):
    return [(0, int(p), "") if p.isdigit() else (1, 0, p) for p in name.split("/")]


def jobs(sweep_dir: str | Path) -> list[Job]:
    """Every job dir of the sweep (each dir with .hydra/), in job order.

    Where the sweep dir names the sweep that wrote it last (sweep.json's id), a job whose
    record (job.json) names another is ``stale``: it is listed, never pooled. A file that
    cannot be read as what it should be makes its job ``corrupt``, with the file named.

    Args:
        sweep_dir: the sweep's directory.

    Returns:
        The :class:`Job` s, in natural order of their dirs (2 before 10).
    """
    from flockgp.rundir import job_dirs

    sweep = Path(sweep_dir)
    current = sweep_id(sweep)
    found = [_job(sweep, job, current) for job in job_dirs(sweep)]
    return sorted(found, key=lambda j: _natural(j.name))


class SweepsError(ValueError):
    """A folder that holds the jobs of several sweeps.

    Pooled, they would mix settings and count a copied sweep's jobs twice."""


def sweeps_below(sweep_dir: str | Path) -> list[str]:
    """The sweeps whose jobs lie below a folder that is no sweep dir itself (no sweep.json).

    Args:
        sweep_dir: the folder.

    Returns:
        The folders below it that hold a sweep.json (relative, sorted); where there are none,
        the distinct sweep ids that its jobs' records (job.json) name; empty for a sweep dir.
    """
    from flockgp.rundir import job_dirs, read_record

    root = Path(sweep_dir)
    if (root / "sweep.json").exists():
        return []
    nested = sorted(p.parent.relative_to(root).as_posix() for p in root.rglob("sweep.json"))
    if nested:
        return nested
    ids = {(read_record(job) or {}).get("sweep") for job in job_dirs(root)}
    return sorted(i for i in ids if isinstance(i, str))


def check_one_sweep(sweep_dir: str | Path) -> None:
    """Refuse a folder that holds several sweeps (:func:`sweeps_below`).

    Args:
        sweep_dir: the folder to report on.

    Raises:
        SweepsError: it holds the jobs of more than one sweep, named.
    """
    found = sweeps_below(sweep_dir)
    if len(found) > 1:
        shown = ", ".join(found[:4]) + (f" and {len(found) - 4} more" if len(found) > 4 else "")
        raise SweepsError(
            f"sweep_dir={str(sweep_dir)!r} holds {len(found)} sweeps ({shown}): report on one "
            "sweep's dir (pooled, their jobs would mix, and a copied sweep would count twice)"
        )


def objectives(sweep_dir: str | Path) -> list[str]:
    """The objectives that the sweep's jobs returned to the sweeper, from their records.

    The ``objective`` key of each job's record (job.json's config), in order of first
    appearance: the report of a sweep, written at its end or by ``python -m flockgp.report``
    later, has their columns.

    Args:
        sweep_dir: the sweep's directory.

    Returns:
        The objectives' metrics.json keys (none where no job holds a record).
    """
    from flockgp.rundir import job_dirs, read_record

    found = []
    for job in job_dirs(Path(sweep_dir)):
        config = (read_record(job) or {}).get("config")
        value = config.get("objective") if isinstance(config, dict) else None
        if isinstance(value, str) and value not in found:
            found.append(value)
    return found


def collect(sweep_dir: str | Path) -> list[dict]:
    """The jobs that wrote metrics.json, as plain rows.

    Args:
        sweep_dir: the sweep's directory.

    Returns:
        list: [{override key: value, ..., "metrics": {...}}].
    """
    return [{**j.overrides, "metrics": j.metrics} for j in jobs(sweep_dir) if j.metrics]


_MISSING = object()


def _lookup(metrics: dict, key: str, missing=None):
    """The value of ``key`` (dotted: a nested one) in the metrics, ``missing`` where absent."""
    node = metrics
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return missing
        node = node[part]
    return node


def _raw_samples(metrics: dict, key: str) -> list:
    """One run's values of ``key`` as metrics.json holds them: its batch members' where
    ``members`` has them, else the scalar (``_MISSING`` where absent)."""
    members = metrics.get("members")
    values = members.get(key) if isinstance(members, dict) else None
    return values if isinstance(values, list) else [_lookup(metrics, key, _MISSING)]


def samples(metrics: dict, key: str) -> list[float]:
    """The finite samples of ``key`` in one run's metrics: its batch members' values where
    ``members`` has them, else the scalar (none where absent or null)."""
    out = [float(v) for v in _raw_samples(metrics, key) if _is_number(v)]
    return [v for v in out if math.isfinite(v)]


def nulls(metrics: dict, key: str) -> int:
    """How many of one run's samples of ``key`` are null (a member that never settled): its
    batch members' where ``members`` has them, else the scalar's (0 where absent)."""
    return sum(v is None for v in _raw_samples(metrics, key))


def _beside(ok: list[dict]) -> dict[str, list[dict]]:
    """{name: metrics of each run whose variant ended ok} of every controller that the ok
    runs ``ok`` ran beside the main one (metrics.json's ``compare``), in the order they ran."""
    out = {}
    for name in dict.fromkeys(n for m in ok for n in m.get("compare", {})):
        runs = (m.get("compare", {}).get(name) for m in ok)
        out[name] = [v for v in runs if v and v.get("status", "ok") == "ok"]
    return out


def check_keys(all_jobs: list[Job], keys) -> None:
    """Refuse report keys that no job's metrics.json holds as a number.

    A key passes where some job's metrics hold it as a number, a list of numbers
    (``members``) or null; with no job's metrics yet (a sweep just started), every key does.

    Args:
        all_jobs: the sweep's jobs (:func:`jobs`).
        keys: the metrics.json keys asked for (dotted: a nested one).

    Raises:
        ParameterError: a key absent from every job's metrics, or one that is no number (an
            object, a string), named with the value's type.
    """
    found = [j.metrics for j in all_jobs if j.metrics]
    for key in keys if found else ():
        held = [v for m in found for v in _held(m, key)]
        if not held:
            raise ParameterError("--keys", key, "is in no job's metrics.json")
        values = [v for v in held if v is not None]
        if values and not any(map(_is_number, values)):
            kind = type(values[0]).__name__
            raise ParameterError("--keys", key, f"is no number in metrics.json (a {kind})")


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _finite(value) -> bool:
    return _is_number(value) and math.isfinite(value)


def _held(metrics: dict, key: str) -> list:
    """The values of ``key`` in one run's metrics, null included: the scalar (dotted: a
    nested one) where it is there, and each member's (``members``)."""
    value = _lookup(metrics, key, _MISSING)
    out = [] if value is _MISSING else [value]
    members = metrics.get("members")
    if isinstance(members, dict) and key in members:
        each = members[key]
        out += each if isinstance(each, list) else [each]
    return out


def _stats(values: list[float]) -> tuple[float, float, int]:
    if not values:
        return NONE
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else math.nan, len(a)


def swept_keys(all_jobs: list[Job], declared=()) -> list[str]:
    """The override keys whose value differs between jobs, or that the sweep declared swept
    (``declared``: a partial sweep's jobs may all hold one value), less seed and the like, in
    the order they were written."""
    keys: list[str] = []
    for j in all_jobs:
        keys += [k for k in j.overrides if k not in keys and k not in NOT_A_SETTING]
    return [k for k in keys if k in declared or len({j.overrides.get(k, "") for j in all_jobs}) > 1]


def aggregate(all_jobs: list[Job], keys=DEFAULT_KEYS, declared=()) -> tuple[list[str], list[Row]]:
    """The swept keys and one Row per setting, sorted by the settings' values.

    Args:
        all_jobs: the sweep's jobs (:func:`jobs`).
        keys: the metrics.json keys to pool (a dotted key reads a nested one).
        declared: the keys the sweep declared swept (:func:`declared_keys`), swept even where
            the jobs written so far hold one value.

    Returns:
        tuple: (swept keys, rows).
    """
    # an earlier sweep's jobs, and those whose setting cannot be read, are listed only
    all_jobs = [
        j for j in all_jobs if j.status != "stale" and (j.overrides or j.status != "corrupt")
    ]
    swept = swept_keys(all_jobs, declared)
    rows: dict[tuple, Row] = {}
    for j in all_jobs:
        setting = {k: j.overrides.get(k, "") for k in swept}
        rows.setdefault(tuple(setting.values()), Row(setting, [])).jobs.append(j)
    for row in rows.values():
        ok = [j.metrics for j in row.jobs if j.status == "ok"]
        for key in keys:
            row.stats[key] = _stats([x for m in ok for x in samples(m, key)])
            row.nulls[key] = sum(nulls(m, key) for m in ok)
        for name, runs in _beside(ok).items():
            if runs:
                row.variants[name] = {
                    key: _stats([x for v in runs for x in samples(v, key)]) for key in keys
                }
                row.variant_nulls[name] = {key: sum(nulls(v, key) for v in runs) for key in keys}
    order = sorted(rows, key=lambda t: [sort_key(v) for v in t])
    return swept, [rows[t] for t in order]


def main_controllers(rows: list[Row]) -> list[str]:
    """The main controllers of the rows' ok runs (metrics.json's ``controller``), in order.

    Args:
        rows: the report's rows (:func:`aggregate`).

    Returns:
        list: their names (one, unless the sweep varies ``controller``).
    """
    found = (j.metrics.get("controller") for r in rows for j in r.jobs if j.status == "ok")
    return list(dict.fromkeys(str(c) for c in found if c is not None))


# ---------------------------------------------------------------- the tables
def _fmt(x: float) -> str:
    return "" if x is None or not math.isfinite(x) else f"{x:.3g}"


def _cell(stat: tuple[float, float, int] | None, key: str = "", null: int = 0) -> str:
    """mean ± std (n=count), and the null samples left out ("2 never settled")."""
    said = f"{null} {null_means(key)}" if null else ""
    if stat is None or stat[2] == 0:
        return said
    mean, std, n = stat
    spread = f" ± {_fmt(std)}" if math.isfinite(std) else ""
    return f"{_fmt(mean)}{spread} (n={n}" + (f"; {said})" if said else ")")


def _nulled(rows: list[Row], keys) -> list[str]:
    """The keys of which some row holds a null sample, of any controller."""
    counts = [(r.nulls, *r.variant_nulls.values()) for r in rows]
    return [k for k in keys if any(d.get(k) for c in counts for d in c)]


def _null_note(rows: list[Row], keys) -> str:
    """What the null samples of the table's keys mean ("; null samples, counted apart:
    settling_time never settled"), or "" where there are none."""
    said = [f"{k} {null_means(k)}" for k in _nulled(rows, keys)]
    return f"; null samples, counted apart: {', '.join(said)}" if said else ""


def _md(text: str) -> str:
    return str(text).replace("|", "\\|")


def _counts(all_jobs) -> str:
    counts: dict[str, int] = {}
    for j in all_jobs:
        counts[j.status] = counts.get(j.status, 0) + 1
    return ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))


def markdown(sweep_dir, all_jobs, swept, rows, keys, labels: dict, expected=None) -> str:
    """summary.md: the job counts, the table and the jobs that are not in it.

    Args:
        sweep_dir: the sweep's directory (for the heading).
        all_jobs: its jobs.
        swept: the swept keys.
        rows: the rows (:func:`aggregate`).
        keys: the metrics in the table.
        labels: {key: name} of the metrics' columns.
        expected: the job count the sweep announced, or None.

    Returns:
        The markdown text.
    """
    of = f" of {expected} expected" if expected else ""
    live = [j for j in all_jobs if j.status != "stale"]
    stale = len(all_jobs) - len(live)
    partly = sum(j.status == "ok" and bool(_variant_failures(j)) for j in live)
    fixed = fixed_overrides(live, swept)
    seeds = sorted({j.overrides["seed"] for j in live if "seed" in j.overrides}, key=sort_key)
    lines = [
        f"# Sweep {sweep_dir}",
        "",
        f"{len(live)} jobs{of}: {_counts(live) or 'none'}"
        + (f" ({partly} with a controller beside that did not end ok)" if partly else "")
        + (f"; {stale} stale, of an earlier sweep (not pooled)" if stale else "")
        + ". "
        f"Same in every job: {_md(', '.join(fixed) or 'nothing')}.",
        "",
        "Each cell: mean ± sample std over the seeds"
        + (f" (seed={','.join(seeds)})" if seeds else "")
        + " and batch members of the runs that ended ok (n samples)"
        + _null_note(rows, keys)
        + ".",
        "",
    ]
    beside = [
        (v, k) for v in variant_names(rows) for k in keys
        if any(r.variants.get(v, {}).get(k, NONE)[2] or r.variant_nulls.get(v, {}).get(k)
               for r in rows)
    ]  # fmt: skip
    if beside:
        mains = ", ".join(main_controllers(rows)) or "none ended ok"
        names = ", ".join(dict.fromkeys(v for v, _ in beside))
        lines[-1:] = [
            f"Columns without a controller's name: the main controller ({_md(mains)}); "
            f'"(name)": the controller run beside it ({_md(names)}), pooled over the runs '
            "whose variant ended ok too.",
            "",
        ]
    header = [*swept, "jobs (ok)"] + [with_unit(labels.get(k, k), k) for k in keys]
    header += [f"{with_unit(labels.get(k, k), k)} ({v})" for v, k in beside]
    lines += ["| " + " | ".join(map(_md, header)) + " |", "|" + "---|" * len(header)]
    display = {k: shown(r.setting[k] for r in rows) for k in swept}
    for r in rows:
        ok = sum(j.status == "ok" for j in r.jobs)
        cells = [display[k][v] for k, v in r.setting.items()] + [f"{len(r.jobs)} ({ok})"]
        cells += [_cell(r.stats.get(k), k, r.nulls.get(k, 0)) for k in keys]
        cells += [
            _cell(r.variants.get(v, {}).get(k), k, r.variant_nulls.get(v, {}).get(k, 0))
            for v, k in beside
        ]
        lines.append("| " + " | ".join(map(_md, cells)) + " |")
    notes = unfilled(rows)
    if notes:
        lines += [
            "",
            "The budget was not filled: these settings' runs ended with fewer points than "
            "their budget (the horizon sim.T, gp.data.acquire_until or the variance rule "
            "stopped their data first), so that settings that differ only in budgets above "
            "what they reached hold the same data: " + _md("; ".join(notes)) + ".",
        ]
    bad = [j for j in all_jobs if j.status != "ok"]
    beside = [(j, n, m) for j in all_jobs if j.status == "ok" for n, m in _variant_failures(j)]
    if not bad and not beside:  # no heading over an empty list
        done = "Every job ended ok, its variants too: all are pooled." if all_jobs else ""
        return "\n".join([*lines, "", done]).rstrip("\n") + "\n"
    if bad:
        lines += ["", f"## Jobs not pooled ({len(bad)})", ""]
        lines += ["| job | status | overrides | why |", "|---|---|---|---|"]
    for j in bad:
        ov = " ".join(f"{k}={v}" for k, v in j.overrides.items())
        lines.append(f"| {j.name} | {j.status} | {_md(ov)} | {_md(j.error or '')} |")
    if beside:
        lines += [
            "",
            f"## Controllers run beside that did not end ok ({len(beside)})",
            "",
            "Their jobs' main controller ended ok and is pooled; these variants are not.",
            "",
            "| job | controller | status | why |",
            "|---|---|---|---|",
        ]
    for j, name, m in beside:
        why = m.get("error") or f"stopped at t={m.get('stopped_at')}"
        lines.append(f"| {j.name} | {_md(name)} | {m.get('status')} | {_md(why)} |")
    return "\n".join(lines) + "\n"


def fixed_overrides(live: list[Job], swept: list[str]) -> list[str]:
    """The overrides that every job wrote with one value, as ``key=value``.

    Args:
        live: the jobs of the sweep (none stale).
        swept: the swept keys (left out).

    Returns:
        ``key=value`` in the order the jobs wrote them.
    """
    values: dict[str, list[str]] = {}
    for j in live:
        for k, v in j.overrides.items():
            values.setdefault(k, []).append(v)
    return [
        f"{k}={v[0]}"
        for k, v in values.items()
        if k not in swept and len(v) == len(live) and len(set(v)) == 1
    ]


def scenarios(all_jobs: list[Job]) -> list[str]:
    """The scenarios the jobs that wrote metrics ran, ``graph <name>, disturbance <name>``.

    Args:
        all_jobs: the sweep's jobs.

    Returns:
        The distinct scenarios in job order (none where no job wrote metrics).
    """
    found = []
    for j in all_jobs:
        graph, dist = ((j.metrics or {}).get(k) for k in ("graph", "disturbance"))
        if j.status != "stale" and isinstance(graph, str) and isinstance(dist, str):
            one = f"graph {graph}, disturbance {dist}"
            found += [] if one in found else [one]
    return found


def unfilled(rows: list[Row]) -> list[str]:
    """The settings whose runs ended before a data set held the budget.

    A run takes at most its horizon's samples (``sim.T / gp.schedule.sample_every``), the
    ``window`` policy none after ``acquire_until`` and the ``variance`` policy only those it is
    unsure of, so a budget beyond them is never reached, and settings that differ only in
    such budgets hold the same data: their rows are the same runs. The data of the main
    controller (``gp`` of metrics.json) and of each learning controller run beside it (the
    ``gp`` of its ``compare`` entry, that ended ok), each named.

    Args:
        rows: the report's rows (:func:`aggregate`).

    Returns:
        list: a note per such setting and controller (of the jobs that ended ok and learned),
        naming its swept keys (their values as the table shows them), the widest data set of
        its short jobs, their budget and their count, and "(name)" for a controller run beside
        the main one.
    """
    display = {k: shown(r.setting[k] for r in rows) for k in (rows[0].setting if rows else ())}
    out = []
    for r in rows:
        ok = [j.metrics for j in r.jobs if j.status == "ok"]
        for name, metrics in {None: ok, **_beside(ok)}.items():
            gps = [g for g in (m.get("gp") for m in metrics) if isinstance(g, dict)]
            gps = [g for g in gps if _finite(g.get("m"))]
            short = [g for g in gps if _finite(g.get("budget")) and g["m"] < g["budget"]]
            if short:
                where = ", ".join(f"{k}={display[k][v]}" for k, v in r.setting.items())
                budgets = sorted({int(g["budget"]) for g in short})
                most = max(int(g["m"]) for g in short)
                of = "/".join(map(str, budgets))
                where = (where or "every job") + (f" ({name})" if name else "")
                out.append(
                    f"{where}: at most {most} points of {of} ({len(short)} of {len(gps)} jobs)"
                )
    return out


def _variant_failures(j) -> list[tuple[str, dict]]:
    """(name, metrics) of the job's controllers run beside the main one that did not end ok."""
    compare = (j.metrics or {}).get("compare", {})
    return [(n, m) for n, m in compare.items() if m.get("status", "ok") != "ok"]


def table_csv(swept, rows, keys) -> str:
    """summary.csv: the setting, job counts, and mean, std, n per metric and controller.

    The main controller's columns are ``<key>_mean``, ``<key>_std``, ``<key>_n``; those of a
    controller run beside it ``<key>_<name>_mean`` and so on. A key of which some sample is
    null (a member that never settled) adds the count of null samples, ``<key>_null`` and
    ``<key>_<name>_null``.

    Args:
        swept: the swept keys.
        rows: the rows (:func:`aggregate`).
        keys: the metrics.

    Returns:
        The CSV text, numbers at full precision (empty where not finite).
    """
    variants = variant_names(rows)
    nulled = set(_nulled(rows, keys))
    header = [*swept, "jobs", "jobs_ok"]
    for k in keys:
        for name in ("", *variants):
            cols = ("mean", "std", "n", "null") if k in nulled else ("mean", "std", "n")
            header += [f"{k}_{name}_{c}" if name else f"{k}_{c}" for c in cols]
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    out.writerow(header)
    for r in rows:
        line = [*r.setting.values(), len(r.jobs), sum(j.status == "ok" for j in r.jobs)]
        for k in keys:
            for v in (None, *variants):
                stat = r.stats[k] if v is None else r.variants.get(v, {}).get(k, NONE)
                line += ["" if not math.isfinite(x) else repr(x) for x in stat[:2]]
                line.append(stat[2])
                if k in nulled:
                    line.append((r.nulls if v is None else r.variant_nulls.get(v, {})).get(k, 0))
        out.writerow(line)
    return buf.getvalue()


def _write_text(path: Path, text: str) -> Path:
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def sweep_state(sweep_dir) -> dict:
    """A sweep's state as its start wrote it (sweep.json, by :mod:`flockgp.study.sweep`).

    Args:
        sweep_dir: the sweep's directory.

    Returns:
        dict: the state; empty where sweep.json is missing or corrupt.
    """
    return _read_json(Path(sweep_dir) / "sweep.json")[0] or {}


def expected_jobs(sweep_dir) -> int | None:
    """The job count the sweep announced at its start (sweep.json).

    Args:
        sweep_dir: the sweep's directory.

    Returns:
        int: the count; None where unknown.
    """
    n = sweep_state(sweep_dir).get("jobs")
    return n if isinstance(n, int) and not isinstance(n, bool) else None


def declared_keys(sweep_dir) -> list[str]:
    """The override keys the sweep declared swept at its start (sweep.json's ``swept``).

    Those are the basic sweeper's overrides of more than one value: a partial sweep's report
    keeps them as columns.

    Args:
        sweep_dir: the sweep's directory.

    Returns:
        list: the keys (``gp.budget``, ``kernel``, ``gp/data``); [] where unknown.
    """
    keys = sweep_state(sweep_dir).get("swept")
    ok = isinstance(keys, list) and all(isinstance(k, str) for k in keys)
    return [k.lstrip("+") for k in keys] if ok else []


def sweep_id(sweep_dir) -> str | None:
    """The id of the sweep that writes (or last wrote) ``sweep_dir``, from its sweep.json.

    Args:
        sweep_dir: the sweep dir.

    Returns:
        str: the id; None where sweep.json is missing or holds none.
    """
    value = sweep_state(sweep_dir).get("id")
    return value if isinstance(value, str) else None


def write(sweep_dir, keys=DEFAULT_KEYS, figures: bool = True) -> list[Path]:
    """Write summary.csv, summary.md and (``figures``) the PNGs into the sweep dir.

    An earlier report's figures that this one does not draw again (``figures`` false, a
    metric not in ``keys``) are removed, so that no figure there disagrees with the tables.

    Args:
        sweep_dir: the sweep's directory.
        keys: the metrics.json keys of the report; with :data:`POLICY_KEYS` where the sweep
            varies the data policy.
        figures: also draw the figures (:mod:`flockgp.viz.report`).

    Returns:
        The paths written, summary.csv and summary.md first, then the figures.

    Raises:
        SweepsError: ``sweep_dir`` holds several sweeps (:func:`check_one_sweep`).
    """
    sweep = Path(sweep_dir)
    check_one_sweep(sweep)
    all_jobs = jobs(sweep)
    declared = declared_keys(sweep)
    varied = swept_keys(all_jobs, declared)
    policy = any(k == "gp/data" or k.startswith("gp.data.") for k in varied)
    ran = [j.metrics or {} for j in all_jobs]
    ran += [v for m in ran for v in m.get("compare", {}).values()]
    learns = any(isinstance(m.get("gp"), dict) for m in ran)  # any controller of a job
    budget = BUDGET_KEYS if "gp.budget" in varied and learns else ()
    keys = tuple(dict.fromkeys((*keys, *(POLICY_KEYS if policy else ()), *budget)))
    swept, rows = aggregate(all_jobs, keys, declared)
    md = markdown(sweep, all_jobs, swept, rows, keys, LABELS, expected_jobs(sweep))
    paths = [_write_text(sweep / "summary.csv", table_csv(swept, rows, keys))]
    paths.append(_write_text(sweep / "summary.md", md))
    if figures and rows:
        from flockgp.viz.report import save_report_figures

        live = [j for j in all_jobs if j.status != "stale"]
        fixed = fixed_overrides(live, swept)
        fixed = [o for o in fixed if _parse_override(o)[0] not in NO_RESULT]
        if len(fixed) > TITLE_OVERRIDES:  # summary.md names every one
            rest = len(fixed) - TITLE_OVERRIDES
            fixed = [*fixed[:TITLE_OVERRIDES], f"and {rest} more (summary.md)"]
        about = "; ".join([*scenarios(live), *fixed])
        notes = unfilled(rows)
        if notes:  # the title names two; summary.md every one
            more = f"; and {len(notes) - 2} more (summary.md)" if len(notes) > 2 else ""
            about += "\nbudget not filled: " + "; ".join(notes[:2]) + more
        paths += save_report_figures(sweep, swept, rows, keys, LABELS, about)
    for old in (*sweep.glob("summary.png"), *sweep.glob("summary_*.png")):
        if old not in paths:  # an earlier report's figure: it would disagree with the tables
            old.unlink(missing_ok=True)
    return paths


def main(argv=None) -> int:
    """The console entry point ``python -m flockgp.report`` (``flockgp-report``).

    Args:
        argv: the arguments; None: ``sys.argv[1:]``.

    Returns:
        0, 2 where the sweep dir does not exist, holds no job or holds several sweeps
        (:func:`check_one_sweep`), or a ``--keys`` key is in no job's metrics as a number
        (:func:`check_keys`), or 4 where the report
        cannot be written there.
    """
    ap = OneLineParser(
        "flockgp.report", prog="python -m flockgp.report", description=__doc__.splitlines()[0]
    )
    ap.add_argument("sweep_dir")
    helps = f"comma-separated metrics.json keys to add to {', '.join(DEFAULT_KEYS)} (gp.<key>: "
    ap.add_argument("--keys", default="", help=helps + "a key of the gp part)")
    ap.add_argument("--no-figures", action="store_true", help="write the tables only")
    args = ap.parse_args(argv)
    sweep = Path(args.sweep_dir)
    if not sweep.is_dir():
        print(
            f"flockgp.report: error: sweep_dir={args.sweep_dir!r} is not a directory",
            file=sys.stderr,
        )
        return 2
    if not jobs(sweep):
        why = (
            "is a run's dir, not a sweep's: a report pools the jobs below a sweep dir "
            "(hydra.sweep.dir)"
            if (sweep / ".hydra" / "overrides.yaml").is_file()
            else "holds no job (.hydra/overrides.yaml) below it"
        )
        print(f"flockgp.report: error: sweep_dir={args.sweep_dir!r} {why}", file=sys.stderr)
        return 2
    asked = [k for k in args.keys.split(",") if k]
    keys = (*DEFAULT_KEYS, *objectives(sweep), *asked)
    try:
        check_keys(jobs(sweep), asked)
        paths = write(sweep, keys, figures=not args.no_figures)
    except (SweepsError, ParameterError) as exc:
        print(f"flockgp.report: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a sweep dir it cannot write, a full disk
        print(f"flockgp.report: error: {exc.filename or sweep}: {exc.strerror}", file=sys.stderr)
        return 4
    print((sweep / "summary.md").read_text(), end="")
    print(f"flockgp.report: wrote {', '.join(p.name for p in paths)} in {sweep}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
