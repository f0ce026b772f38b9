"""The run directory as a record: what a run owns there, which config it holds, who writes it.

A run (or a sweep's job) touches only what it creates:

- :func:`snapshot` notes, before anything is written, which folders exist and what Hydra's
  ``.hydra/`` and log files hold; on bad input :func:`restore` undoes exactly this process's
  changes (Hydra's rewritten ``.hydra/`` back, its log lines cut, the folders it made
  removed where empty) and nothing else.
- Its **identity** is the hash of its resolved config, less the keys that change no result
  (:data:`NOT_IDENTITY`), stored with the config in ``job.json`` (:data:`RECORD`) before the
  run starts. :func:`claim` decides what a dir that holds earlier artifacts means: refused
  without ``resume=true``; with it, skipped only on an equal identity and a finished
  metrics.json; a sweep's job of another identity is moved aside to ``<sweep>/.stale/``,
  never pooled.
- :func:`lock` takes an OS file lock on a folder (a sweep dir, a run dir) for as long as its
  run writes there; a second writer is refused.

Nothing here imports Hydra: the CLI passes resolved plain dicts.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from flockgp.errors import ParameterError

__all__ = [
    "ARTIFACTS",
    "FINISHED",
    "NOT_IDENTITY",
    "RECORD",
    "STALE",
    "Claim",
    "RunDirError",
    "Snapshot",
    "claim",
    "config_diff",
    "earlier_artifacts",
    "identity",
    "job_dirs",
    "lock",
    "mark_job",
    "read_record",
    "restore",
    "snapshot",
]

#: a run's identity file: {"identity", "config", "overrides", "sweep", "started"}
RECORD = "job.json"
#: in a sweep dir: the stored jobs of another identity, moved aside
STALE = ".stale"
#: what a run writes into its dir (artifacts.write_artifacts, the CLI): a dir holding one of
#: them holds an earlier run
ARTIFACTS = (
    RECORD,
    "metrics.json",
    "error.json",
    "trajectory.npz",
    "gp.npz",
    "model.pt",
    "bound.npz",
    "figures",
    "compare",
    "animation.gif",
    "animation.mp4",
)
#: top-level config keys that change how a run reports, never what it computes
NOT_IDENTITY = ("resume", "progress", "verbose", "figures", "figure_format", "threads", "hydra")


class RunDirError(ParameterError):
    """A run dir that this run may not write.

    It holds an earlier run of another config, or an earlier run without ``resume=true``, or
    another process writes it now.

    Args:
        param: the config key that names the dir (``hydra.run.dir``, ``hydra.sweep.dir``).
        value: the dir.
        why: what it holds, or who writes it.
    """


# ------------------------------------------------------------------------ identity
def identity(config: dict) -> str:
    """The identity of a run: a hash of its resolved config, less :data:`NOT_IDENTITY`.

    Args:
        config: the resolved config as plain containers (``OmegaConf.to_container``).

    Returns:
        str: the SHA-256 hex digest of the config's canonical JSON.
    """
    kept = {k: v for k, v in config.items() if k not in NOT_IDENTITY}
    text = json.dumps(kept, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _flat(tree, prefix: str = "") -> dict[str, object]:
    if isinstance(tree, dict):
        out: dict[str, object] = {}
        for k, v in tree.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out or {prefix.rstrip("."): {}}
    return {prefix.rstrip("."): tree}


def config_diff(stored: dict, config: dict, most: int = 4) -> str:
    """The keys where two resolved configs differ, for a one-line message.

    Args:
        stored: the stored run's config.
        config: this run's config.
        most: how many keys to name.

    Returns:
        str: ``"gp.budget: 200 -> 10, kernel._target_: ... -> ..."`` (the identity's keys
        only), with ``"(and k more)"`` beyond ``most``.
    """
    a = {k: v for k, v in _flat(stored).items() if k.split(".")[0] not in NOT_IDENTITY}
    b = {k: v for k, v in _flat(config).items() if k.split(".")[0] not in NOT_IDENTITY}
    keys = sorted(k for k in a.keys() | b.keys() if a.get(k, "<unset>") != b.get(k, "<unset>"))
    words = [f"{k}: {a.get(k, '<unset>')} -> {b.get(k, '<unset>')}" for k in keys[:most]]
    if len(keys) > most:
        words.append(f"(and {len(keys) - most} more)")
    return ", ".join(words)


def _overrides_diff(record: dict, overrides) -> str:
    stored = set(map(str, record.get("overrides") or [])) - {"resume=true"}
    given = set(map(str, overrides)) - {"resume=true"}
    words = [f"-{o}" for o in sorted(stored - given)] + [f"+{o}" for o in sorted(given - stored)]
    return " ".join(words) + (" (overrides: - stored, + given)" if words else "")


def read_record(folder) -> dict | None:
    """A run dir's identity record (:data:`RECORD`), checked.

    Args:
        folder: the run dir.

    Returns:
        dict: the record; None where it is missing, unreadable or not a record (a record
        without a string ``identity`` is no identity).
    """
    try:
        record = json.loads((Path(folder) / RECORD).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or not isinstance(record.get("identity"), str):
        return None
    return record


def earlier_artifacts(folder) -> list[str]:
    """The run artifacts (:data:`ARTIFACTS`) that ``folder`` holds, and their killed writes.

    A killed write is the temporary file (``.<artifact>.<random>.tmp``,
    :func:`flockgp.files.atomic_write`) that a run killed while writing left.

    Args:
        folder: a run dir.

    Returns:
        list: their names, in :data:`ARTIFACTS` order, then the temporary files, sorted.
    """
    folder = Path(folder)
    names = [name for name in ARTIFACTS if (folder / name).exists()]
    left = [
        p.name
        for p in folder.glob(".*.tmp")
        if any(p.name.startswith(f".{name}.") for name in ARTIFACTS)
    ]
    return names + sorted(left)


#: the statuses of a run that ended by itself (an interrupted one did not: it runs again)
FINISHED = ("ok", "diverged", "failed")


def _finished(folder: Path) -> dict | None:
    try:
        metrics = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(metrics, dict) or metrics.get("status") not in FINISHED:
        return None
    others = metrics.get("compare") or {}  # a variant interrupted after the main one finished
    if not isinstance(others, dict) or any(
        not isinstance(v, dict) or v.get("status") not in FINISHED for v in others.values()
    ):
        return None
    return metrics


def job_dirs(sweep_dir) -> list[Path]:
    """The job dirs of a sweep dir: each folder below it that holds ``.hydra``.

    ``.hydra`` may be a folder, or anything else of that name, which its readers then call
    corrupt. Job dirs are found at any depth (a ``hydra.sweep.subdir`` of several levels),
    links to folders followed once, ``.stale/`` left out.

    Args:
        sweep_dir: the sweep's directory.

    Returns:
        list: the job dirs, as paths below ``sweep_dir``, sorted.
    """
    root = Path(sweep_dir)
    found, seen = [], set()
    for dirpath, dirs, _ in os.walk(root, followlinks=True):
        here = Path(dirpath)
        real = os.path.realpath(here)
        if real in seen:  # a link back up, or two links to one folder
            dirs.clear()
            continue
        seen.add(real)
        dirs[:] = [d for d in dirs if d not in (STALE, ".hydra", ".submitit")]
        if here != root and os.path.lexists(here / ".hydra"):
            found.append(here)
            dirs.clear()  # a job's own folders (figures/, compare/) hold no jobs
    return sorted(found)


# ------------------------------------------------------------------------ claim a dir
@dataclass
class Claim:
    """What :func:`claim` decided for a run dir.

    Attributes:
        metrics: the stored run's metrics.json content where it is not run again; None: it
            runs.
        moved: where the stored artifacts went (of another identity, a sweep's job; or of
            this identity's unfinished run, resumed), or None.
        unfinished: the artifacts moved were this config's own unfinished run's (resumed).
    """

    metrics: dict | None = None
    moved: Path | None = None
    unfinished: bool = False


def _move_aside(out: Path, names: list[str], stale_root: Path) -> Path:
    dest = stale_root / f"{out.name}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    dest.mkdir(parents=True, exist_ok=False)
    for name in names:
        shutil.move(str(out / name), str(dest / name))
    return dest


def claim(
    out,
    config: dict,
    overrides: list[str],
    *,
    resume: bool,
    key: str,
    sweep: str | None = None,
    stale_root=None,
) -> Claim:
    """Decide what a run may do in ``out``, then record its identity there.

    A dir without earlier artifacts is this run's. One with them (:func:`earlier_artifacts`)
    holds an earlier run:

    - without ``resume``: a single run is refused; a sweep's job (``stale_root`` given) moves
      them aside to ``stale_root`` (the sweep refuses an earlier sweep's dir at its start);
    - with ``resume``: a finished run (metrics.json with a status) of the same identity is not
      run again; one of the same identity that did not finish runs again (its artifacts moved
      aside); one of another identity, or without a record, is refused for a single run and
      moved aside for a sweep's job.

    Args:
        out: the run dir.
        config: this run's resolved config (plain containers).
        overrides: this run's command-line overrides, for the record.
        resume: the run's ``resume``.
        key: the config key that names ``out`` (``hydra.run.dir``), for the error.
        sweep: the sweep's id (a job of a sweep), stored in the record; None: a single run.
        stale_root: where a sweep's job moves the stored artifacts of another identity; None:
            a single run, which refuses them.

    Returns:
        Claim: the stored metrics where the run is not run again, and where stored artifacts
        went.

    Raises:
        RunDirError: ``key``, for a dir this run may not write (see above).
    """
    out = Path(out)
    ident = identity(config)
    found = earlier_artifacts(out)
    record = read_record(out)
    moved, same = None, False
    if found:
        same = record is not None and record["identity"] == ident
        if sweep is not None and not same and record is not None and record.get("sweep") == sweep:
            raise RunDirError(
                "hydra.sweep.subdir",
                str(out),
                "holds another job of this sweep: the subdir must tell the jobs apart (as the "
                "default ${hydra.job.num} does)",
            )
        metrics = _finished(out) if same else None
        if resume and metrics is not None:
            if sweep is not None:
                _write_record(out, ident, config, overrides, sweep, record.get("started"))
            return Claim(metrics=metrics)
        if stale_root is None and not resume:
            raise RunDirError(
                key,
                str(out),
                f"holds an earlier run ({', '.join(found)}); give a new dir, or resume=true "
                "to reuse it for the same config",
            )
        if stale_root is None and not same:
            if record is None:
                why = f"has no identity record ({RECORD}), so it cannot be resumed"
            elif words := _overrides_diff(record, overrides):
                why = f"differs: {words}"
            else:  # the same overrides, another config (a preset or a default changed)
                why = f"differs in {config_diff(record.get('config') or {}, config)}"
            raise RunDirError(key, str(out), f"resume=true: the stored run {why}")
        moved = _move_aside(out, found, Path(stale_root) if stale_root else out / STALE)
    _write_record(out, ident, config, overrides, sweep, None)
    return Claim(moved=moved, unfinished=same)


def mark_job(out, overrides, sweep: str | None) -> None:
    """Record that ``out`` is a job of ``sweep``, where bad input stopped it before its claim.

    The record has no identity (an empty one, which no config has), so that the sweep counts
    the job as its own (invalid, crashed) and a resume runs it again.

    Args:
        out: the job's dir.
        overrides: the job's overrides, for the report's setting.
        sweep: the sweep's id; None: nothing to record.
    """
    record = read_record(out)
    if sweep is None or (record is not None and record.get("sweep") == sweep):
        return
    _write_record(out, "", None, overrides, sweep, None)


def _write_record(out, ident, config, overrides, sweep, started) -> None:
    from flockgp.artifacts import write_json

    record = {"identity": ident, "overrides": sorted(map(str, overrides)), "config": config}
    record.update(sweep=sweep, started=started or time.time())
    write_json(Path(out) / RECORD, record)


# ------------------------------------------------------------------------ undo on bad input
@dataclass
class Snapshot:
    """What a run dir held before this process wrote there (:func:`snapshot`).

    Attributes:
        out: the run dir.
        created: the folders that did not exist (``out`` and its missing parents, deepest
            first).
        hydra: {file name: bytes} of ``out/.hydra/`` before; None where it did not exist.
        logs: {log file name: size in bytes} of ``out/*.log`` before.
        artifacts: the run artifacts (:data:`ARTIFACTS`) ``out`` held before.
        files: {name: bytes, or None where absent} of the other files of ``out`` noted.
    """

    out: Path
    created: list[Path] = field(default_factory=list)
    hydra: dict[str, bytes] | None = None
    logs: dict[str, int] = field(default_factory=dict)
    artifacts: list[str] = field(default_factory=list)
    files: dict[str, bytes | None] = field(default_factory=dict)


def snapshot(out, files=()) -> Snapshot:
    """Note what ``out`` holds now, so that :func:`restore` can undo this process's changes.

    Args:
        out: the run dir, before Hydra writes its ``.hydra/`` and log there (or a sweep
            dir, before the sweep writes its state).
        files: names of further files of ``out`` to restore (a sweep's sweep.json and
            multirun.yaml).

    Returns:
        Snapshot: the folders missing, ``.hydra/``'s files, the log files' sizes and the
        named files' contents.
    """
    out = Path(out).absolute()
    snap = Snapshot(out)
    for name in files:
        path = out / name
        snap.files[name] = path.read_bytes() if path.is_file() else None
    p = out
    while not p.exists() and p != p.parent:
        snap.created.append(p)
        p = p.parent
    if out.is_dir():
        hydra = out / ".hydra"
        if hydra.is_dir():
            snap.hydra = {f.name: f.read_bytes() for f in hydra.iterdir() if f.is_file()}
        snap.logs = {f.name: f.stat().st_size for f in out.glob("*.log") if f.is_file()}
        snap.artifacts = earlier_artifacts(out)
    return snap


def restore(snap: Snapshot, logs: bool = True) -> None:
    """Undo what this process did in a run dir since :func:`snapshot`: only that.

    ``.hydra/`` gets its files back (or goes, where it did not exist), the log files are cut
    to their earlier size (or go), the run artifacts that were not there go, the files noted
    by name get their contents back (or go), and the folders this process made go where
    empty. File
    system errors are ignored: this runs on the way out of a refused run.

    Args:
        snap: what :func:`snapshot` noted.
        logs: also cut the log files back (False: keep this process's log lines, as a
            resumed run that is not run again does).
    """
    out = snap.out
    try:
        hydra = out / ".hydra"
        if snap.hydra is None:
            shutil.rmtree(hydra, ignore_errors=True)
        elif hydra.is_dir():
            for f in hydra.iterdir():
                if f.is_file() and f.name not in snap.hydra:
                    f.unlink()
            for name, data in snap.hydra.items():
                path = hydra / name
                if not path.is_file() or path.read_bytes() != data:
                    path.write_bytes(data)
        for f in out.glob("*.log") if logs else ():
            if f.name not in snap.logs:
                f.unlink()
            elif f.stat().st_size > snap.logs[f.name]:
                os.truncate(f, snap.logs[f.name])
        for name in earlier_artifacts(out):
            if name not in snap.artifacts:
                path = out / name
                shutil.rmtree(path) if path.is_dir() else path.unlink()
        for name, data in snap.files.items():
            path = out / name
            if data is None:
                path.unlink(missing_ok=True)
            elif not path.is_file() or path.read_bytes() != data:
                path.write_bytes(data)
    except OSError:
        pass
    for folder in snap.created:  # deepest first; rmdir only removes an empty folder
        try:
            folder.rmdir()
        except OSError:
            break


# ------------------------------------------------------------------------ one writer
def lock(folder, key: str) -> int:
    """Take an exclusive OS lock on ``folder`` (made where missing) for this process.

    The lock is on the folder itself (no lock file is left), and ends when the returned
    descriptor is closed or the process ends, however it ends.

    Args:
        folder: the folder a run or a sweep writes.
        key: the config key that names it, for the error.

    Returns:
        int: the open descriptor that holds the lock.

    Raises:
        RunDirError: ``key``, where another process holds the lock.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            raise RunDirError(key, str(folder), "another run writes it now") from None
        raise
    return fd
