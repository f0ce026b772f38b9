"""The run directory as a record (flockgp.rundir): identity, claims on a dir holding earlier
artifacts, undoing exactly this process's writes, and one writer at a time."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from _helpers import file_tree

from flockgp import rundir
from flockgp.artifacts import write_json

CONFIG = {
    "seed": 0,
    "gp": {"budget": 200, "kernel": {"_target_": "rbf"}},
    "sim": {"T": 6.0},
    "figures": True,
    "threads": "auto",
    "resume": False,
    "progress": True,
}


def _with(config, dotted, value):
    c = json.loads(json.dumps(config))
    *path, last = dotted.split(".")
    node = c
    for k in path:
        node = node[k]
    node[last] = value
    return c


# ------------------------------------------------------------------ identity
@pytest.mark.parametrize("key", ["figures", "threads", "resume", "progress"])
def test_the_identity_ignores_what_changes_no_result(key):
    assert rundir.identity(_with(CONFIG, key, "other")) == rundir.identity(CONFIG)


@pytest.mark.parametrize(
    "key,value", [("seed", 1), ("gp.budget", 201), ("gp.kernel._target_", "matern"), ("sim.T", 6.5)]
)
def test_the_identity_changes_with_every_other_key(key, value):
    assert rundir.identity(_with(CONFIG, key, value)) != rundir.identity(CONFIG)


def test_the_config_diff_names_the_keys():
    other = _with(_with(CONFIG, "gp.budget", 10), "seed", 3)
    assert rundir.config_diff(CONFIG, other) == "gp.budget: 200 -> 10, seed: 0 -> 3"


# ------------------------------------------------------------------ claims
def _earlier(out, config=CONFIG, overrides=(), metrics=True, sweep=None):
    rundir.claim(out, config, list(overrides), resume=False, key="k", sweep=sweep)
    if metrics:
        write_json(out / "metrics.json", {"controller": "learning", "status": "ok", "x": 1.5})


def test_a_new_dir_is_claimed_with_its_record(tmp_path):
    got = rundir.claim(tmp_path, CONFIG, ["b=2", "a=1"], resume=False, key="k")
    assert got == rundir.Claim()
    record = rundir.read_record(tmp_path)
    assert record["identity"] == rundir.identity(CONFIG)
    assert record["overrides"] == ["a=1", "b=2"] and record["config"] == CONFIG


@pytest.mark.parametrize("artifact", rundir.ARTIFACTS)
def test_a_single_run_refuses_a_dir_with_an_earlier_artifact(tmp_path, artifact):
    (tmp_path / artifact).write_text("{}")
    (tmp_path / "notes.log").write_text("mine")
    before = file_tree(tmp_path)
    with pytest.raises(rundir.RunDirError) as exc:
        rundir.claim(tmp_path, CONFIG, [], resume=False, key="hydra.run.dir")
    assert exc.value.param == "hydra.run.dir" and artifact in exc.value.why
    assert file_tree(tmp_path) == before  # nothing written, nothing removed


def test_a_user_file_is_not_an_earlier_run(tmp_path):
    (tmp_path / "notes.log").write_text("mine")
    rundir.claim(tmp_path, CONFIG, [], resume=False, key="k")
    assert (tmp_path / "notes.log").read_text() == "mine"


def test_resume_returns_a_finished_run_of_the_same_config(tmp_path):
    _earlier(tmp_path)
    got = rundir.claim(tmp_path, _with(CONFIG, "figures", False), [], resume=True, key="k")
    assert got.metrics == {"controller": "learning", "status": "ok", "x": 1.5}


@pytest.mark.parametrize(
    "overrides,config,words",
    [
        (["gp.budget=10"], _with(CONFIG, "gp.budget", 10), "-gp.budget=200 +gp.budget=10"),
        (["gp.budget=200"], _with(CONFIG, "sim.T", 9.0), "sim.T: 6.0 -> 9.0"),  # a preset changed
    ],
)
def test_resume_refuses_a_single_run_of_another_config(tmp_path, overrides, config, words):
    _earlier(tmp_path, overrides=["gp.budget=200"])
    before = file_tree(tmp_path)
    with pytest.raises(rundir.RunDirError) as exc:
        rundir.claim(tmp_path, config, overrides, resume=True, key="hydra.run.dir")
    assert words in exc.value.why
    assert file_tree(tmp_path) == before


def test_resume_refuses_a_run_without_a_record(tmp_path):
    write_json(tmp_path / "metrics.json", {"controller": "learning", "status": "ok"})
    with pytest.raises(rundir.RunDirError, match="no identity record"):
        rundir.claim(tmp_path, CONFIG, [], resume=True, key="k")


@pytest.mark.parametrize("metrics", [None, "{trunc", "[]", '{"controller": "c"}'])
def test_an_unfinished_run_of_the_same_config_runs_again(tmp_path, metrics):
    _earlier(tmp_path, metrics=False)
    (tmp_path / "trajectory.npz").write_bytes(b"x")
    if metrics is not None:
        (tmp_path / "metrics.json").write_text(metrics)
    got = rundir.claim(tmp_path, CONFIG, [], resume=True, key="k")
    assert got.metrics is None and got.moved.parent == tmp_path / rundir.STALE
    assert got.unfinished  # this config's own run: said as a resume, not as another config's
    assert (got.moved / "trajectory.npz").read_bytes() == b"x"  # moved aside, never deleted
    assert rundir.earlier_artifacts(tmp_path) == [rundir.RECORD]  # the new record only


@pytest.mark.parametrize("resume", [True, False])
def test_a_sweeps_job_of_another_config_is_moved_aside(tmp_path, resume):
    job, stale = tmp_path / "3", tmp_path / rundir.STALE
    job.mkdir()
    _earlier(job, overrides=["gp.budget=30"], sweep="old")
    new = _with(CONFIG, "gp.budget", 20)
    got = rundir.claim(
        job, new, ["gp.budget=20"], resume=resume, key="k", sweep="new", stale_root=stale
    )
    assert got.metrics is None and got.moved.parent == stale and got.moved.name.startswith("3-")
    assert not got.unfinished
    assert json.loads((got.moved / "metrics.json").read_text())["x"] == 1.5
    assert rundir.read_record(got.moved)["overrides"] == ["gp.budget=30"]
    assert rundir.read_record(job)["sweep"] == "new" and not (job / "metrics.json").exists()


def test_a_dir_shared_by_two_jobs_of_one_sweep_is_refused(tmp_path):
    """A hydra.sweep.subdir that does not tell the jobs apart: the second job of the sweep
    finds the first's files under the same sweep id, and is refused; the first's stay."""
    job = tmp_path / "same"
    job.mkdir()
    _earlier(job, overrides=["gp.budget=20"], sweep="this")
    with pytest.raises(rundir.RunDirError, match="holds another job of this sweep") as info:
        rundir.claim(
            job, _with(CONFIG, "gp.budget", 50), ["gp.budget=50"], resume=False, key="k",
            sweep="this", stale_root=tmp_path / rundir.STALE,
        )  # fmt: skip
    assert info.value.param == "hydra.sweep.subdir"
    assert json.loads((job / "metrics.json").read_text())["x"] == 1.5
    assert rundir.read_record(job)["overrides"] == ["gp.budget=20"]


@pytest.mark.parametrize(
    "artifact", sorted({*rundir.ARTIFACTS, "animation.gif", "animation.mp4"} - {rundir.RECORD})
)  # the animations named: viz.animate writes them beside the run's files
def test_every_artifact_of_a_stale_job_is_moved_aside(tmp_path, artifact):
    job, stale = tmp_path / "3", tmp_path / rundir.STALE
    job.mkdir()
    _earlier(job, overrides=["gp.budget=30"], sweep="old")
    (job / artifact).write_text("old")  # an animation.gif of the old run, say
    got = rundir.claim(
        job, _with(CONFIG, "gp.budget", 20), ["gp.budget=20"], resume=True, key="k",
        sweep="new", stale_root=stale,
    )  # fmt: skip
    assert not (job / artifact).exists()  # none of the old run beside the new one's files
    assert (got.moved / artifact).read_text() == "old"


def test_a_resumed_sweep_job_joins_the_new_sweep(tmp_path):
    _earlier(tmp_path, sweep="old")
    got = rundir.claim(
        tmp_path, CONFIG, [], resume=True, key="k", sweep="new", stale_root=tmp_path / "s"
    )
    assert got.metrics["x"] == 1.5 and rundir.read_record(tmp_path)["sweep"] == "new"


@pytest.mark.parametrize("text", ["", "[1]", '{"identity": 5}', "{"])
def test_a_corrupt_record_is_no_identity(tmp_path, text):
    (tmp_path / rundir.RECORD).write_text(text)
    assert rundir.read_record(tmp_path) is None


# ------------------------------------------------------------------ snapshot and restore
def _hydra_writes(out):
    """What Hydra and a run's start do to a run dir before bad input is found."""
    (out / ".hydra").mkdir(parents=True, exist_ok=True)
    (out / ".hydra" / "overrides.yaml").write_text("- sim.T=abc\n")
    (out / ".hydra" / "hydra.yaml").write_text("new: 1\n")
    with open(out / "run.log", "a") as f:
        f.write("[flockgp] start\n")
    rundir.claim(out, CONFIG, [], resume=True, key="k")  # writes job.json where it may


@pytest.mark.parametrize("state", ["missing", "empty", "user files", "an earlier run"])
def test_restore_undoes_exactly_this_process(tmp_path, state):
    out = tmp_path / "a" / "b" / "run"
    if state != "missing":
        out.mkdir(parents=True)
    if state == "user files":
        (out / "notes.log").write_text("mine\n")
        (out / "data.csv").write_text("1,2\n")
    if state == "an earlier run":
        (out / ".hydra").mkdir()
        (out / ".hydra" / "overrides.yaml").write_text("- gp.budget=10\n")
        (out / "run.log").write_text("[flockgp] done\n")
        _earlier(out)
    before = file_tree(tmp_path)
    snap = rundir.snapshot(out)
    try:
        _hydra_writes(out)
    except rundir.RunDirError:
        pass
    rundir.restore(snap)
    assert file_tree(tmp_path) == before


# ------------------------------------------------------------------ one writer
@pytest.mark.slow  # two fresh interpreters
def test_a_locked_dir_is_refused_to_another_writer(tmp_path):
    fd = rundir.lock(tmp_path / "sweep", "hydra.sweep.dir")
    code = (
        "import sys; from flockgp import rundir\n"
        "try:\n    rundir.lock(sys.argv[1], 'hydra.sweep.dir')\n"
        "except rundir.RunDirError as e:\n    print(e); sys.exit(7)\n"
    )
    other = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "sweep")], capture_output=True, text=True
    )
    assert other.returncode == 7 and "another run writes it now" in other.stdout
    os.close(fd)
    again = subprocess.run([sys.executable, "-c", code, str(tmp_path / "sweep")])
    assert again.returncode == 0  # released with its descriptor
    assert sorted(os.listdir(tmp_path / "sweep")) == []  # no lock file left


@pytest.mark.parametrize(
    "metrics",
    [
        {"status": "interrupted"},
        {"status": "ok", "compare": {"nominal": {"status": "interrupted"}}},  # in its variant
        {"status": "ok", "compare": {"known": {"status": "ok"}, "nominal": {}}},
        {"status": "ok", "compare": ["nominal"]},
    ],
    ids=["main", "compare-variant", "compare-variant-without-status", "compare-not-a-dict"],
)
def test_an_interrupted_run_is_not_finished(tmp_path, metrics):
    """An interruption in the main run or in any compare variant leaves the run unfinished:
    resume runs it again."""
    _earlier(tmp_path, metrics=False)
    write_json(tmp_path / "metrics.json", {"controller": "learning", **metrics})
    got = rundir.claim(tmp_path, CONFIG, [], resume=True, key="k")
    assert got.metrics is None and (got.moved / "metrics.json").exists()  # it runs again


def test_a_killed_writes_temporary_file_is_moved_aside_on_resume(tmp_path):
    """A job killed while writing its trajectory left ``.trajectory.npz.<random>.tmp`` and no
    metrics.json: it is an earlier, unfinished run, and its leftover moves aside with it."""
    _earlier(tmp_path, metrics=False)
    left = tmp_path / ".trajectory.npz.ab12cd.tmp"
    left.write_bytes(b"half")
    (tmp_path / ".user-notes.tmp").write_bytes(b"mine")  # not an artifact's: left alone
    assert ".trajectory.npz.ab12cd.tmp" in rundir.earlier_artifacts(tmp_path)
    got = rundir.claim(tmp_path, CONFIG, [], resume=True, key="k")
    assert got.metrics is None and got.unfinished
    assert not left.exists() and (got.moved / left.name).read_bytes() == b"half"
    assert (tmp_path / ".user-notes.tmp").exists()


def test_a_run_whose_variants_all_finished_is_finished(tmp_path):
    _earlier(tmp_path, metrics=False)
    done = {"status": "ok", "compare": {"nominal": {"status": "diverged"}}}
    write_json(tmp_path / "metrics.json", {"controller": "learning", **done})
    got = rundir.claim(tmp_path, CONFIG, [], resume=True, key="k")
    assert got.metrics is not None and got.metrics["compare"]["nominal"]["status"] == "diverged"


# ------------------------------------------------------------------ job dirs
def test_job_dirs_at_any_depth_through_links_without_stale(tmp_path):
    sweep, outside = tmp_path / "sweep", tmp_path / "outside"
    for job in ("0", "a/1", "gp/data=window/2", ".stale/0-old", "3/.hydra/x"):
        (sweep / job / ".hydra").mkdir(parents=True)
    (outside / "4" / ".hydra").mkdir(parents=True)
    (sweep / "4").symlink_to(outside / "4")
    (sweep / "loop").symlink_to(sweep)  # a link back up is walked once
    (sweep / "5").mkdir()
    (sweep / "5" / ".hydra").write_text("a file")  # listed: its readers call it corrupt
    got = [p.relative_to(sweep).as_posix() for p in rundir.job_dirs(sweep)]
    assert got == ["0", "3", "4", "5", "a/1", "gp/data=window/2"]


@pytest.mark.parametrize("existed", [True, False])
def test_restore_gives_named_files_their_contents_back(tmp_path, existed):
    out = tmp_path / "sweep"
    out.mkdir()
    if existed:
        (out / "sweep.json").write_bytes(b'{"id": "old"}')
    snap = rundir.snapshot(out, ("sweep.json", "multirun.yaml"))
    (out / "sweep.json").write_text('{"id": "new"}')
    (out / "multirun.yaml").write_text("x: 1")
    rundir.restore(snap)
    assert not (out / "multirun.yaml").exists()
    if existed:
        assert (out / "sweep.json").read_bytes() == b'{"id": "old"}'
    else:
        assert not (out / "sweep.json").exists()
