"""The Hydra callbacks of flockgp (registered in conf/config.yaml as ``hydra.callbacks``).

A single run: before Hydra writes the run dir, :func:`flockgp.rundir.snapshot` notes what it
holds (so that bad input undoes only this process's changes), the dir is checked writable and
locked for the run. A multirun: its sweep dir is locked, an earlier sweep's dir is refused
without ``resume=true``, and :mod:`flockgp.study.sweep` adds the job count, a progress line as
each job ends, and at the end the report and the line counting the jobs by status.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.experimental.callback import Callback
from omegaconf import OmegaConf

from flockgp import rundir
from flockgp.study import sweep
from flockgp.study.report import sweep_id

__all__ = ["EXIT_OS", "SweepSummary", "snapshot_of", "undo_sweep_start"]

#: the exit status of an OS error: a full disk, a read-only or forbidden dir (docs/cli.md)
EXIT_OS = 4
_SNAPSHOTS: dict[Path, rundir.Snapshot] = {}
#: a multirun's sweep dir before its start wrote there (undone where the sweep is refused)
_SWEEP_START: list[rundir.Snapshot] = []


def snapshot_of(out) -> rundir.Snapshot | None:
    """What a single run's dir held before Hydra wrote there (taken by the callback).

    Args:
        out: the run dir.

    Returns:
        Snapshot: the one taken at the run's start; None where none was (no callback).
    """
    return _SNAPSHOTS.get(Path(out).absolute())


def undo_sweep_start() -> None:
    """Undo a refused sweep's start, where none of its jobs ran.

    Hydra composes every job after the sweep's start (its state, sweep.json with a new id,
    and Hydra's multirun.yaml are written by then); where a job's overrides are refused, the
    sweep dir gets its earlier files back (or loses them, and is removed where this sweep
    made it), so that a resumed sweep refused for a typo keeps its earlier id and report.
    """
    while _SWEEP_START:
        snap = _SWEEP_START.pop()
        new = sweep_id(snap.out)
        ran = new is not None and any(
            (rundir.read_record(job) or {}).get("sweep") == new for job in rundir.job_dirs(snap.out)
        )
        if not ran:
            rundir.restore(snap)


def _refuse(line: str, code: int) -> None:
    print(f"flockgp: error: {line}", file=sys.stderr)
    sys.exit(code)


def _as_number_of(config, key: str, value):
    """``value`` (a string Hydra did not parse as a number: "00", "010") as the number a number
    key of ``config`` takes it for; any other value as given."""
    if not isinstance(value, str) or config is None:
        return value
    current = OmegaConf.select(config, key, default=None, throw_on_missing=False)
    kind = type(current)
    if kind not in (int, float):  # bool is no number key here
        return value
    try:
        return kind(value)
    except ValueError:
        return value


class SweepSummary(sweep.SweepProgress, Callback):
    """flockgp's Hydra callbacks: a single run's snapshot and lock; a multirun's lock, job
    count, progress lines, report and count by status (:mod:`flockgp.study.sweep`), with the
    sweep's exit code, 2 if a job had bad input, else 3 if one diverged, failed or crashed,
    else 0."""

    def __init__(self) -> None:
        self._lock: int | None = None

    @staticmethod
    def count_jobs(overrides: list[str]) -> int:
        """The jobs that Hydra's basic sweeper makes of ``overrides``, by its own expansion."""
        parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
        return len(BasicSweeper.split_arguments(parser.parse_overrides(overrides), None)[0])

    def on_run_start(self, config, **kwargs) -> None:
        """Snapshot the run dir, check that it can be written, and lock it (one line, exit 2
        where another run writes it, exit 4 where the OS refuses it)."""
        HydraConfig.instance().set_config(config)  # as run_job does next: ${hydra:...} resolves
        out = Path(str(config.hydra.run.dir)).absolute()
        try:
            snap = _SNAPSHOTS[out] = rundir.snapshot(out)
        except OSError as exc:  # e.g. a name too long for the file system
            _refuse(f"hydra.run.dir={str(out)!r}: cannot use it ({exc.strerror})", EXIT_OS)
        hydra = out / ".hydra"
        if os.path.lexists(hydra) and (hydra.is_symlink() or not hydra.is_dir()):
            _refuse(
                f"hydra.run.dir={str(out)!r}: its .hydra is not a folder (a file or a link): "
                "Hydra writes the run's config there; give another dir",
                2,
            )
        try:
            self._lock = rundir.lock(out, "hydra.run.dir")
            probe = out / f".flockgp-write-test-{os.getpid()}"
            probe.touch()
            probe.unlink()
        except rundir.RunDirError as exc:
            rundir.restore(snap)
            _refuse(str(exc), 2)
        except OSError as exc:
            rundir.restore(snap)
            _refuse(f"hydra.run.dir={str(out)!r}: cannot write it ({exc.strerror})", EXIT_OS)

    def on_run_end(self, config, **kwargs) -> None:
        """Release the run dir's lock."""
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None

    @staticmethod
    def swept_keys(overrides: list[str]) -> list[str]:
        """The keys of ``overrides`` that sweep more than one value, by Hydra's parser."""
        parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
        keys = (
            o.key_or_group
            for o in parser.parse_overrides(overrides)
            if o.is_sweep_override() and len(list(o.sweep_string_iterator())) > 1
        )
        return list(dict.fromkeys(keys))

    @staticmethod
    def repeated_value(overrides: list[str], config=None) -> str | None:
        """The first sweep override that lists one value twice (``seed=0,0``; also written two
        ways, ``sim.T=0.05,5e-2``, or ``seed=0,00`` for a number key of ``config``, which
        takes "00" as 0), as a line.

        Such a sweep runs one job twice, and its report would count the two as two samples.
        """
        parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
        for o in parser.parse_overrides(overrides):
            if o.is_sweep_override():
                written = list(o.sweep_string_iterator())
                values = [_as_number_of(config, o.key_or_group, v) for v in o.sweep_iterator()]
                twice = [i for i, v in enumerate(values) if v in values[:i]]
                if twice:
                    i = twice[0]
                    first = written[values.index(values[i])]
                    same = written[i] if written[i] == first else f"{first} (as {written[i]})"
                    return (
                        f"{o.key_or_group}={','.join(written)}: sweeps {same} twice (one job "
                        "run twice, which the report would count as two samples)"
                    )
        return None

    def on_multirun_start(self, config, **kwargs) -> None:
        """Lock the sweep dir (refused where another sweep writes it, or where it holds an
        earlier sweep's jobs without ``resume=true``), then :mod:`flockgp.study.sweep`'s; a
        sweep override that lists a value twice is refused first."""
        folder = Path(str(config.hydra.sweep.dir)).absolute()
        params = [f"{k}={v}" for k, v in (config.hydra.sweeper.get("params") or {}).items()]
        try:
            task = OmegaConf.to_container(config.hydra.overrides.task, resolve=False)
            twice = self.repeated_value(params + [str(o) for o in task], config)  # as written
        except Exception:  # noqa: BLE001 - the sweeper reports overrides it cannot parse
            twice = None
        if twice is not None:
            _refuse(twice, 2)
        subdir = config.hydra.get("output_subdir")
        if subdir != ".hydra":  # a sweep's jobs are found, counted and reported by it
            _refuse(
                f"hydra.output_subdir={subdir!r}: a sweep finds its jobs by their .hydra folder; "
                "leave it .hydra",
                2,
            )
        try:
            _SWEEP_START.append(rundir.snapshot(folder, (sweep.STATE, "multirun.yaml")))
            self._lock = sweep.claim_sweep(folder, config.get("resume"))
            super().on_multirun_start(config, **kwargs)
        except rundir.RunDirError as exc:
            _refuse(str(exc), 2)
        except OSError as exc:
            _refuse(f"hydra.sweep.dir={str(folder)!r}: cannot write it ({exc.strerror})", EXIT_OS)

    def on_multirun_end(self, config, **kwargs) -> None:
        """The report and the count by status (exits with the sweep's code), then the lock
        released (by the exit where there is one)."""
        try:
            super().on_multirun_end(config, **kwargs)
        finally:
            if self._lock is not None:
                os.close(self._lock)
                self._lock = None
