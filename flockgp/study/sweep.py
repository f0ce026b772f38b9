"""A multirun as a product: its job count and progress, resume, and its report at the end.

:class:`SweepProgress` holds the callbacks that :class:`flockgp.cli.callbacks.SweepSummary`
(registered under ``hydra.callbacks`` in conf/config.yaml) adds to Hydra's: at the start the job
count N and this sweep's id go to ``<sweep dir>/sweep.json`` (:func:`claim_sweep` has locked
the dir and refused an earlier sweep's without resume), as each job ends a line ``sweep: k/N
jobs done, ~X min left`` (k counted from this sweep's job dirs' metrics.json and error.json
files, since a launcher may end its jobs in other processes or on other machines), and at the
end the report (:mod:`flockgp.study.report`) and one line counting this sweep's jobs by status
(:func:`sweep_summary`), which sets the exit code.

:func:`start_job` begins each job: its claim on its dir (:func:`flockgp.rundir.claim`: under
``resume=true`` a finished job of the same identity is not run again, one of another identity
is moved aside), then the launcher preset's thread count. Nothing here imports Hydra: the CLI
(:mod:`flockgp.cli`) passes what needs it.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
import uuid
from pathlib import Path

from flockgp import rundir
from flockgp.artifacts import failed_variants, write_json
from flockgp.errors import ParameterError
from flockgp.metrics import OBJECTIVES
from flockgp.study import report

__all__ = [
    "STATE",
    "THREADS_ENV",
    "SweepProgress",
    "finished_jobs",
    "objective",
    "progress_line",
    "claim_sweep",
    "start_job",
    "sweep_summary",
]

log = logging.getLogger("flockgp")

#: in the sweep dir: the job count, the start time, the jobs done then
STATE = "sweep.json"
#: set by a launcher preset: what threads=auto becomes in a job
THREADS_ENV = "FLOCKGP_THREADS"


def _multirun(config) -> bool:
    mode = config.hydra.get("mode")
    return getattr(mode, "name", str(mode)) == "MULTIRUN"


def finished_jobs(sweep_dir, this_sweep: bool = True) -> int:
    """The jobs of a sweep dir that are over: a metrics.json or an error.json beside .hydra/.

    Args:
        sweep_dir: the sweep's directory.
        this_sweep: count only the jobs of the sweep that writes it now (their record names
            its id, :func:`sweep_id`); False: every job dir.

    Returns:
        Their count.
    """
    current = report.sweep_id(sweep_dir) if this_sweep else None
    count = 0
    for job in rundir.job_dirs(sweep_dir):
        if current is not None and (rundir.read_record(job) or {}).get("sweep") != current:
            continue
        count += (job / "metrics.json").exists() or (job / "error.json").exists()
    return count


def declared_sweep(config, swept_keys) -> list[str] | None:
    """The keys the basic sweeper of ``config`` sweeps over more than one value.

    Args:
        config: the composed Hydra config (its ``hydra.sweeper`` and overrides).
        swept_keys: ``swept_keys(overrides)`` -> those keys (Hydra's parser).

    Returns:
        The keys; None for another sweeper, or overrides that do not parse.
    """
    overrides = _basic_sweep(config)
    if overrides is None:
        return None
    try:
        return list(swept_keys(overrides))
    except Exception:  # noqa: BLE001 - a courtesy to the report; the sweeper reports errors
        return None


def _basic_sweep(config) -> list[str] | None:
    """The overrides the basic sweeper of ``config`` expands (its params, then the command
    line's); None for another sweeper."""
    sweeper = config.hydra.sweeper
    if not str(sweeper.get("_target_", "")).endswith("BasicSweeper"):
        return None
    params = [f"{k}={v}" for k, v in (sweeper.get("params") or {}).items()]
    return params + list(config.hydra.overrides.task)


def expected_jobs(config, count_jobs) -> int | None:
    """The job count N for the sweeper of ``config``, where it can be known.

    Args:
        config: the composed Hydra config (its ``hydra.sweeper`` and overrides).
        count_jobs: ``count_jobs(overrides)`` -> the basic sweeper's product of the sweep
            overrides (Hydra's own expansion).

    Returns:
        The basic sweeper's count, ``n_trials`` (optuna) or ``optim.budget`` (nevergrad);
        None where it cannot be known.
    """
    overrides = _basic_sweep(config)
    if overrides is not None:
        try:
            return int(count_jobs(overrides))
        except Exception:  # noqa: BLE001 - a count is a courtesy; the sweeper reports errors
            return None
    sweeper = config.hydra.sweeper
    n = sweeper.get("n_trials", (sweeper.get("optim") or {}).get("budget"))
    return int(n) if isinstance(n, int) else None


def progress_line(sweep_dir, now: float | None = None) -> str:
    """The progress line of a sweep, the rate from the jobs done since its start.

    Args:
        sweep_dir: the sweep's directory (its sweep.json).
        now: the current time (``time.time()``); None: now.

    Returns:
        ``sweep: k/N jobs done, ~X min left`` (without N or the estimate where unknown).
    """
    state = report.sweep_state(sweep_dir)
    k, n = finished_jobs(sweep_dir), state.get("jobs")
    line = f"sweep: {k}/{n} jobs done" if n else f"sweep: {k} jobs done"
    new = k - state.get("done_at_start", 0)
    elapsed = (now or time.time()) - state.get("started", math.inf)
    if n and k < n and new > 0 and elapsed > 0:
        left = (n - k) * elapsed / new
        when = f"{left:.0f} s" if left < 60 else f"{left / 60:.{1 if left < 600 else 0}f} min"
        line += f", ~{when} left"
    return line


class SweepProgress:
    """Hydra callbacks of a multirun (see the module docstring).

    ``count_jobs(overrides)`` is given by the Hydra-aware subclass in flockgp.cli.callbacks.
    """

    @staticmethod
    def count_jobs(overrides: list[str]) -> int:
        """The jobs the basic sweeper makes of ``overrides`` (the subclass's, by Hydra).

        Args:
            overrides: the sweep's overrides, ``key=v1,v2`` sweeps among them.

        Returns:
            The job count.

        Raises:
            NotImplementedError: here, in the Hydra-free base class.
        """
        raise NotImplementedError

    @staticmethod
    def swept_keys(overrides: list[str]) -> list[str]:
        """The keys of ``overrides`` that sweep more than one value (the subclass's, by Hydra).

        Args:
            overrides: the sweep's overrides.

        Returns:
            The keys, as the jobs' overrides name them.

        Raises:
            NotImplementedError: here, in the Hydra-free base class.
        """
        raise NotImplementedError

    def on_multirun_start(self, config, **kwargs) -> None:
        """Write the job count and the start time to ``<sweep dir>/sweep.json``.

        The state holds this sweep's id, which its jobs record (:func:`flockgp.rundir.claim`),
        so that the count, the progress and the report read only this sweep's jobs; warns on
        stderr where ``resume=true`` finds no earlier sweep.

        Args:
            config: the composed Hydra config.
            **kwargs: Hydra's.
        """
        sweep = Path(str(config.hydra.sweep.dir))
        if config.get("resume") is True and not rundir.job_dirs(sweep):
            print(
                f"flockgp: resume=true, but {sweep} holds no sweep yet: every job runs (give "
                "the earlier sweep's hydra.sweep.dir=...)",
                file=sys.stderr,
            )
        state = {"jobs": expected_jobs(config, self.count_jobs), "started": time.time()}
        state["swept"] = declared_sweep(config, self.swept_keys)  # a partial sweep's columns
        state["id"] = uuid.uuid4().hex  # this sweep's jobs record it (flockgp.rundir.claim)
        state["done_at_start"] = finished_jobs(sweep, this_sweep=False)
        write_json(sweep / STATE, state)

    def on_job_end(self, config, **kwargs) -> None:
        """Log the sweep's progress line (:func:`progress_line`) in a multirun.

        Args:
            config: the job's Hydra config.
            **kwargs: Hydra's (the job's return value among them).
        """
        if _multirun(config):
            log.info(progress_line(Path(str(config.hydra.sweep.dir))))

    def on_multirun_end(self, config, **kwargs) -> None:
        """Write the report, then one line counting the jobs by status; exit with its code.

        The code (2 if a job had bad input, else 3 if one did not end ok) is the sweep's,
        whatever the report did; a failed report says how to retry it.

        Args:
            config: the composed Hydra config (its ``objective`` and ``figures``).
            **kwargs: Hydra's.
        """
        sweep = str(config.hydra.sweep.dir)
        try:
            keys = tuple(dict.fromkeys((*report.DEFAULT_KEYS, str(config.get("objective")))))
            paths = report.write(sweep, keys, figures=bool(config.get("figures", True)))
            names = ", ".join(p.name for p in paths[:2]) + (", figures" if paths[2:] else "")
            print(f"flockgp: report: {names} in {sweep}", file=sys.stderr)
        except Exception as exc:  # noqa: BLE001 - the sweep's own outcome comes first
            print(
                f"flockgp: report failed ({type(exc).__name__}: {exc}); "
                f"python -m flockgp.report {sweep} retries it",
                file=sys.stderr,
            )
        line, code = sweep_summary(sweep)
        print(f"flockgp: {line}", file=sys.stderr)
        if code:
            sys.exit(code)


def objective(metrics: dict, key: str) -> float:
    """What a job returns to the sweeper.

    Args:
        metrics: the run's metrics.json content.
        key: the objective, one of :data:`flockgp.metrics.OBJECTIVES`.

    Returns:
        ``metrics[key]``; NaN where it is null (no settling time), inf where a variant of the
        run diverged or failed.

    Raises:
        ParameterError: ``objective``, for an unknown key.
    """
    if key not in OBJECTIVES:
        raise ParameterError("objective", key, f"must be one of {list(OBJECTIVES)}")
    if failed_variants(metrics):
        return math.inf
    value = metrics.get(key)
    return math.nan if value is None else float(value)


def claim_sweep(folder, resume) -> int:
    """Lock a sweep dir for this sweep, refusing an earlier sweep's dir without resume.

    Args:
        folder: the sweep dir (made where missing).
        resume: the sweep's ``resume``.

    Returns:
        int: the descriptor that holds the lock (:func:`flockgp.rundir.lock`).

    Raises:
        RunDirError: ``hydra.sweep.dir``, where another sweep writes it now, or where it holds
            an earlier sweep's jobs and ``resume`` is not true.
    """
    folder = Path(folder)
    fd = rundir.lock(folder, "hydra.sweep.dir")
    for name, kind in ((STATE, "a file"), (rundir.STALE, "a folder")):  # planted, or a mistake
        path = folder / name
        if os.path.lexists(path) and (
            path.is_symlink() or not (path.is_file() if kind == "a file" else path.is_dir())
        ):
            os.close(fd)
            raise rundir.RunDirError(
                "hydra.sweep.dir", str(folder), f"its {name} is not {kind} (remove it)"
            )
    earlier = [j.name for j in rundir.job_dirs(folder) if rundir.earlier_artifacts(j)]
    if earlier and resume is not True:
        os.close(fd)
        raise rundir.RunDirError(
            "hydra.sweep.dir",
            str(folder),
            f"holds an earlier sweep's jobs ({len(earlier)}); give a new dir, or resume=true "
            "to run only the jobs that are missing or whose config changed",
        )
    return fd


def start_job(
    out: Path, cfg, config: dict, overrides, sweep_dir: Path | None = None
) -> float | None:
    """A job's start: its claim on its dir, then the launcher's thread count.

    The claim is :func:`flockgp.rundir.claim`. ``threads=auto`` becomes the launcher's
    thread count where a launcher preset sets FLOCKGP_THREADS in the job's environment
    (conf/hydra/launcher/). The claim comes first, so that a job refused after it never
    leaves an earlier job's metrics.json beside its own error.json.

    Args:
        out: the job's output dir.
        cfg: the job's config (its ``threads`` may be set here; ``resume``, ``objective``).
        config: the job's resolved config as plain containers (its identity).
        overrides: the job's overrides.
        sweep_dir: the sweep's dir for a job of a multirun; None: a single run.

    Returns:
        The stored objective (:func:`objective`) of a finished job that is not run again, or
        None where the job runs. A single run whose stored run failed exits 3, as the run
        itself did.

    Raises:
        ParameterError: ``resume``, for a value that is not a bool; FLOCKGP_THREADS, for a
            value that is not a positive integer.
        RunDirError: ``hydra.run.dir``, for a dir this run may not write.
    """
    resume = cfg.get("resume", False)
    if not isinstance(resume, bool):
        raise ParameterError("resume", resume, "must be true or false")
    multirun = sweep_dir is not None
    claimed = rundir.claim(
        out,
        config,
        overrides,
        resume=resume,
        key="hydra.sweep.dir" if multirun else "hydra.run.dir",
        sweep=report.sweep_id(sweep_dir) if multirun else None,
        stale_root=Path(sweep_dir) / rundir.STALE if multirun else None,
    )
    if claimed.moved is not None and claimed.unfinished:
        log.info(f"resume: {out} held an unfinished run of this config: moved to {claimed.moved}")
    elif claimed.moved is not None:
        log.warning(f"{out} held a job of another config: moved to {claimed.moved}")
    if claimed.metrics is not None:
        metrics = claimed.metrics
        value = objective(metrics, str(cfg.objective))
        bad = failed_variants(metrics)
        log.info(
            f"resume: {out} holds a finished run of this config ("
            f"{bad[0][1]['status'] if bad else 'ok'}, {cfg.objective} {value:.4g}); "
            "not run again"
        )
        if bad and not multirun:
            sys.exit(3)
        return value
    env = os.environ.get(THREADS_ENV)
    if env is not None and cfg.get("threads", "auto") == "auto":
        if not env.isdigit() or int(env) < 1:
            raise ParameterError(THREADS_ENV, env, "must be a positive integer")
        cfg.threads = int(env)
    return None


def sweep_summary(sweep_dir) -> tuple[str, int]:
    """One line counting a sweep's jobs by status, and the sweep's exit code.

    Only this sweep's jobs count (:func:`flockgp.study.report.jobs`); those of an earlier
    sweep are named stale, and jobs the sweep announced but never started count as not run.

    Args:
        sweep_dir: the sweep's directory.

    Returns:
        tuple: (line, code), the statuses counted (ok, diverged, failed, interrupted, invalid,
        crashed, corrupt, running where a job left no record; "<variant> diverged" where the
        main controller ended ok and a controller run beside it did not) with the jobs of each
        other status named, and code 2 if a job had bad input, else 3 if one did not end ok
        (a variant included, as a single run exits 3), else 0.
    """
    statuses: dict[str, list[str]] = {}
    for job in report.jobs(sweep_dir):  # at a sweep's end, a job with no record was killed
        status = "killed" if job.status == "running" else job.status
        beside = failed_variants(job.metrics) if status == "ok" else []
        if beside:  # the main controller ended ok, a variant did not: "nominal diverged"
            status = f"{beside[0][0]} {beside[0][1].get('status')}"
        statuses.setdefault(status, []).append(job.name)
    stale = statuses.pop("stale", [])
    expected = report.expected_jobs(sweep_dir)
    missing = expected - sum(map(len, statuses.values())) if isinstance(expected, int) else 0
    counts = [f"{len(v)} {k}" for k, v in sorted(statuses.items())]
    counts += [f"{missing} not run"] if missing > 0 else []
    failed = {k: v for k, v in statuses.items() if k != "ok"}
    where = "; ".join(f"{k}: jobs {', '.join(v)}" for k, v in failed.items())
    line = f"sweep {sweep_dir}: {', '.join(counts) or 'no jobs'}" + (f" ({where})" if where else "")
    if stale:
        line += f"; stale, of an earlier sweep: jobs {', '.join(stale)}"
    if missing > 0:
        failed["not run"] = []
    return line, (2 if "invalid" in failed else 3) if failed else 0
