"""A run touches only what it created, through the CLI: bad input at an earlier run's dir or a
user's dir, resume by identity (single runs and sweeps), stale and corrupt jobs, concurrent
sweeps, and the faults (SIGINT, SIGKILL then resume, a full disk, a read-only dir), each with
its exit code, its one stderr line and the files it leaves."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import _forkcli as forkcli
import pytest
from _helpers import file_tree

from flockgp import rundir

pytestmark = pytest.mark.slow

FAST = ["sim.T=0.2", "figures=false", "gp.budget=10", "gp.fit.iters=3", "~bound"]


def cli(cwd, *args, env=None, timeout=300):
    """The CLI forked from its server (tests/_forkcli.py), with ``env`` over this process's."""
    return forkcli.cli(cwd, *args, env={**os.environ, "MPLBACKEND": "Agg", **(env or {})},
                       timeout=timeout)  # fmt: skip


def errors(proc) -> list[str]:
    return [ln for ln in proc.stderr.splitlines() if ln.strip()]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished single run (FAST, gp.budget=10), copied per test."""
    root = tmp_path_factory.mktemp("finished")
    proc = cli(root, *FAST, f"hydra.run.dir={root / 'run'}")
    assert proc.returncode == 0, proc.stderr
    return root / "run"


def _copy(src: Path, dest: Path) -> Path:
    import shutil

    shutil.copytree(src, dest)
    return dest


# ------------------------------------------------------------------ single runs
@pytest.mark.parametrize(
    "where", ["a user's dir", "an earlier run", "the cwd", "the default", "chdir"]
)
def test_bad_input_changes_nothing_it_did_not_create(tmp_path, finished, where):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    run_dir = {"a user's dir": cwd / "keep", "an earlier run": cwd / "run", "the cwd": cwd}
    if where == "a user's dir":
        (cwd / "keep").mkdir()
        (cwd / "keep" / "notes.log").write_text("mine\n")
        (cwd / "keep" / ".hydra").mkdir()
        (cwd / "keep" / ".hydra" / "mine.yaml").write_text("a: 1\n")
    if where == "an earlier run":
        _copy(finished, cwd / "run")
    dir_arg = [f"hydra.run.dir={run_dir[where]}"] if where in run_dir else []
    dir_arg += ["hydra.job.chdir=true"] if where == "chdir" else []
    before = file_tree(tmp_path)
    proc = cli(cwd, "sim.T=abc", *dir_arg)
    assert proc.returncode == 2 and len(errors(proc)) == 1, proc.stderr
    assert errors(proc)[0].startswith("flockgp: error: sim.T='abc'")
    assert file_tree(tmp_path) == before  # no outputs/, no .hydra/, no log, nothing removed


def test_an_earlier_run_is_refused_and_kept(tmp_path, finished):
    run = _copy(finished, tmp_path / "run")
    before = file_tree(tmp_path)
    proc = cli(tmp_path, *FAST, f"hydra.run.dir={run}")
    assert proc.returncode == 2 and len(errors(proc)) == 1, proc.stderr
    assert "holds an earlier run" in proc.stderr and "resume=true" in proc.stderr
    assert file_tree(tmp_path) == before  # .hydra/overrides.yaml too: it still labels the metrics


@pytest.mark.parametrize(
    "extra,words",
    [
        (["gp.budget=12", "kernel=matern"], "-gp.budget=10 +gp.budget=12 +kernel=matern"),
        (["gp.budget=abc"], "gp.budget='abc'"),  # bad input is refused first, exit 2 too
    ],
)
def test_resume_refuses_an_earlier_run_of_other_overrides(tmp_path, finished, extra, words):
    run = _copy(finished, tmp_path / "run")
    before = file_tree(tmp_path)
    args = [a for a in FAST if not a.startswith("gp.budget")] + extra
    proc = cli(tmp_path, *args, f"hydra.run.dir={run}", "resume=true")
    assert proc.returncode == 2 and len(errors(proc)) == 1, proc.stderr
    assert words in proc.stderr
    assert file_tree(tmp_path) == before


def test_resume_skips_an_earlier_run_of_the_same_config(tmp_path, finished):
    run = _copy(finished, tmp_path / "run")
    kept = {k: v for k, v in file_tree(run).items() if k != "run.log"}
    proc = cli(tmp_path, *reversed(FAST), f"hydra.run.dir={run}", "resume=true", "figures=true")
    assert proc.returncode == 0, proc.stderr
    assert "holds a finished run of this config" in proc.stderr
    assert {k: v for k, v in file_tree(run).items() if k != "run.log"} == kept  # .hydra/ too


@pytest.mark.parametrize("kind", ["a file", "a link to a user's file"])
def test_a_run_dir_whose_hydra_is_not_a_folder_is_refused(tmp_path, kind):
    run = tmp_path / "run"
    run.mkdir()
    if kind == "a file":
        (run / ".hydra").write_text("precious")
    else:
        (tmp_path / "mine.txt").write_text("precious")
        (run / ".hydra").symlink_to(tmp_path / "mine.txt")
    before = file_tree(tmp_path)
    proc = cli(tmp_path, *FAST, f"hydra.run.dir={run}")
    assert proc.returncode == 2 and len(errors(proc)) == 1, proc.stderr
    assert "its .hydra is not a folder" in proc.stderr
    assert file_tree(tmp_path) == before


def test_a_run_dir_the_file_system_refuses_is_one_line_and_exit_4(tmp_path):
    proc = cli(tmp_path, *FAST, f"hydra.run.dir={'x' * 300}")
    assert proc.returncode == 4 and len(errors(proc)) == 1, proc.stderr
    assert "File name too long" in proc.stderr and list(tmp_path.iterdir()) == []


def _signalled(tmp_path, sig, args, settle: float, timeout: float):
    """Run the CLI with ``args`` in tmp_path/run, send ``sig`` ``settle`` s after its start
    line, and wait at most ``timeout`` s: (process, stderr, run dir, seconds to its end)."""
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "flockgp.run", "figures=false", "~bound", *args,
         f"hydra.run.dir={run}"],
        cwd=tmp_path,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    log = run / "run.log"
    deadline = time.time() + 120
    while time.time() < deadline and not (log.exists() and "start:" in log.read_text()):
        time.sleep(0.2)
    time.sleep(settle)
    sent = time.time()
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=timeout)
    finally:
        proc.kill()  # where it did not stop: no process left behind
    return proc, err, run, time.time() - sent


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_run_keeps_its_records_and_exits_128_plus_it(tmp_path, sig):
    """SIGINT (Ctrl-C) or SIGTERM (a scheduler's time limit) mid-loop: exit 130 or 143."""
    args = ["sim.T=60", "compare=[nominal]"]
    proc, err, run, _ = _signalled(tmp_path, sig, args, settle=2.0, timeout=120)  # in the loop
    name = signal.Signals(sig).name
    assert proc.returncode == 128 + sig, err
    last = err.strip().splitlines()[-1]
    assert last == f"flockgp: interrupted by {name} (the run keeps what it recorded)"
    m = json.loads((run / "metrics.json").read_text())
    assert m["status"] == "interrupted" and 0 < m["stopped_at"] < 60
    assert m["error"] == f"a {name}"
    assert "compare" not in m  # the next variant never started
    assert "interrupted at t=" in (run / "run.log").read_text()
    assert (run / "trajectory.npz").exists()


#: the CLI with a signal sent in its guarantee, between the learning loop and the nominal one
BETWEEN_LOOPS = """
import signal, sys
import flockgp.cli.app as app
sigs, computed = sys.argv[1:{count}], app.bound_report
def bound_report(*args, **kwargs):
    for sig in sigs:
        signal.raise_signal(signal.Signals[sig])
    return computed(*args, **kwargs)
app.bound_report = bound_report
sys.argv = ["flockgp.run", *sys.argv[{count}:]]
app.main()
"""


@pytest.mark.parametrize("sigs", [["SIGINT"], ["SIGTERM"], ["SIGINT", "SIGINT"]])
def test_a_signal_between_the_loops_keeps_the_finished_variant(tmp_path, sigs):
    """A signal while the learning run's guarantee is computed: the learning run is kept whole
    (status ok, its guarantee), the nominal run stops after its first step (interrupted), the
    artifacts are written and the exit is 128 + the signal. A second signal raises at once:
    exit 130, nothing written as metrics."""
    run = tmp_path / "run"
    args = ["sim.T=0.2", "figures=false", "gp.budget=10", "gp.fit.iters=3", "compare=[nominal]"]
    code = BETWEEN_LOOPS.format(count=1 + len(sigs))
    proc = subprocess.run([sys.executable, "-c", code, *sigs, *args, f"hydra.run.dir={run}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)  # fmt: skip
    sig = signal.Signals[sigs[0]]
    assert proc.returncode == 128 + sig, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last == f"flockgp: interrupted by {sig.name} (the run keeps what it recorded)"
    if len(sigs) > 1:  # the second signal: no metrics, as before
        assert not (run / "metrics.json").exists()
        return
    m = json.loads((run / "metrics.json").read_text())
    assert m["status"] == "ok" and m["bound"] is not None, m
    nominal = m["compare"]["nominal"]
    assert nominal["status"] == "interrupted" and nominal["stopped_at"] == pytest.approx(1e-3)
    assert nominal["error"] == f"a {sig.name}"
    assert (run / "trajectory.npz").exists() and (run / "compare" / "nominal").is_dir()
    assert rundir._finished(run) is None  # resume runs it again


@pytest.mark.parametrize("sweep", [False, True])
def test_a_signal_in_the_last_guarantee_keeps_the_run_and_stops(tmp_path, sweep):
    """compare=[]: a SIGTERM while the only run's guarantee is computed lets the run finish
    and be written whole (status ok, its guarantee), then exits 143; in a sweep, the next job
    does not start."""
    args = ["sim.T=0.2", "figures=false", "gp.budget=10", "gp.fit.iters=3", "compare=[]"]
    out = tmp_path / ("sweep" if sweep else "run")
    where = ["seed=0,1", f"hydra.sweep.dir={out}"] if sweep else [f"hydra.run.dir={out}"]
    code = BETWEEN_LOOPS.format(count=2)
    argv = [*(["-m"] if sweep else []), *args, *where]  # -m before the overrides
    proc = subprocess.run([sys.executable, "-c", code, "SIGTERM", *argv], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 128 + signal.SIGTERM, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last == "flockgp: interrupted by SIGTERM (the run keeps what it recorded)", last
    run = out / "0" if sweep else out
    m = json.loads((run / "metrics.json").read_text())
    assert m["status"] == "ok" and m["bound"] is not None, m
    if sweep:
        assert not (out / "1" / "metrics.json").exists()


def test_a_signal_during_a_long_fit_stops_the_run_within_seconds(tmp_path):
    """SIGTERM while the first hyperparameter fit runs 100,000 Adam iterations (minutes): the
    fit ends at its next iteration and the run stops after its step, as a scheduler's grace
    period needs, keeping its records."""
    args = ["sim.T=5", "threads=1", "compare=[]", "gp.fit.iters=100000"]
    # the first switch is at t = 0.05 s: 3 s after the start line the run is in its fit
    proc, err, run, took = _signalled(tmp_path, signal.SIGTERM, args, settle=3.0, timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert took < 30, "the fit held the stop back"
    m = json.loads((run / "metrics.json").read_text())
    assert m["status"] == "interrupted" and 0 < m["stopped_at"] < 0.2, m["stopped_at"]
    assert (run / "trajectory.npz").exists()


# ------------------------------------------------------------------ the OS refuses
def _mount(folder: Path, *options: str) -> None:
    folder.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    got = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(options), "tmpfs", str(folder)],
                         capture_output=True, text=True)  # fmt: skip
    if got.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {got.stderr.strip()}")


@pytest.mark.parametrize("fault", ["a full disk", "a read-only dir"])
def test_the_os_refusing_a_write_gives_one_line_and_exit_4(tmp_path, fault):
    mnt = tmp_path / "mnt"
    _mount(mnt, "size=160k" if fault == "a full disk" else "ro,size=64k")
    try:
        proc = cli(tmp_path, *FAST, "figures=true", f"hydra.run.dir={mnt / 'run'}")
        lines = [ln for ln in errors(proc) if ln.startswith("flockgp: error:")]
        assert proc.returncode == 4 and len(lines) == 1, proc.stderr
        if fault == "a full disk":
            assert "No space left on device" in lines[0] and str(mnt / "run") in lines[0]
            assert not (mnt / "run" / "metrics.json").exists()  # no half-written run
            assert not list((mnt / "run").rglob("*.tmp"))
        else:
            assert lines[0].endswith("cannot write it (Read-only file system)"), lines
        assert "Traceback" not in proc.stderr
    finally:
        subprocess.run(["umount", str(mnt)])


# ------------------------------------------------------------------ sweeps
def sweep(cwd, out, *extra, env=None):
    args = ["-m", "controller=nominal", "graph=triangle", "sim.T=0.2", "figures=false"]
    return cli(cwd, *args, f"hydra.sweep.dir={out}", *extra, env=env)


def sweep_in_background(cwd, out, *extra) -> subprocess.Popen:
    """A two-job nominal sweep into ``out``, running; its stderr piped."""
    args = ["-m", "controller=nominal", "figures=false", "controller.k_v=1,2", *extra]
    return subprocess.Popen(
        [sys.executable, "-m", "flockgp.run", *args, f"hydra.sweep.dir={out}"],
        cwd=cwd,
        stderr=subprocess.PIPE,
        text=True,
    )


def count_line(proc) -> str:
    return next(ln for ln in reversed(proc.stderr.splitlines()) if ln.startswith("flockgp: sweep "))


def test_an_earlier_sweep_dir_is_refused_without_resume(tmp_path):
    out = tmp_path / "sw"
    assert sweep(tmp_path, out, "controller.k_v=1,2").returncode == 0
    before = file_tree(out)
    proc = sweep(tmp_path, out, "controller.k_v=1,2")
    assert proc.returncode == 2 and len(errors(proc)) == 1, proc.stderr
    assert "holds an earlier sweep's jobs (2)" in proc.stderr
    assert file_tree(out) == before


def test_an_earlier_sweep_of_nested_job_dirs_is_refused_too(tmp_path):
    out, nested = tmp_path / "sw", "hydra.sweep.subdir=a/${hydra.job.num}"
    assert sweep(tmp_path, out, "controller.k_v=1,2", nested).returncode == 0
    proc = sweep(tmp_path, out, "controller.k_v=1,2", nested)
    assert proc.returncode == 2 and "holds an earlier sweep's jobs (2)" in proc.stderr
    again = sweep(tmp_path, out, "controller.k_v=1,2", nested, "resume=true")
    assert again.returncode == 0 and count_line(again) == f"flockgp: sweep {out}: 2 ok"
    assert again.stderr.count("not run again") == 2


def test_a_resumed_sweep_counts_and_pools_only_its_own_jobs(tmp_path):
    out = tmp_path / "sw"
    assert sweep(tmp_path, out, "controller.k_v=1,2,3").returncode == 0
    proc = sweep(tmp_path, out, "controller.k_v=1,5", "resume=true")
    assert proc.returncode == 0, proc.stderr
    assert count_line(proc) == f"flockgp: sweep {out}: 2 ok; stale, of an earlier sweep: jobs 2"
    csv = (out / "summary.csv").read_text()
    assert csv.count("\n") == 1 + 2 and "\n3" not in csv  # k_v=3 (job 2) is not pooled
    (moved,) = (out / rundir.STALE).iterdir()  # job 1 held k_v=2: moved aside, not deleted
    assert rundir.read_record(moved)["overrides"][0].startswith("controller.k_v=2")


@pytest.mark.parametrize("earlier", [True, False])
def test_a_sweep_refused_as_a_whole_leaves_its_dir_as_it_was(tmp_path, earlier):
    """A value of the wrong type in one job refuses the sweep before a job runs; a resumed
    sweep's dir keeps its sweep.json (its id: the report still pools its jobs) and
    multirun.yaml, and a new sweep's dir is not left behind."""
    out = tmp_path / "sw"
    if earlier:
        assert sweep(tmp_path, out, "controller.k_v=1,2").returncode == 0
    before = file_tree(out) if earlier else None
    proc = sweep(tmp_path, out, "controller.k_v=1,abc", *(["resume=true"] if earlier else []))
    assert proc.returncode == 2 and len(errors(proc)) == 1, proc.stderr
    assert "controller.k_v='abc'" in proc.stderr
    if earlier:
        assert file_tree(out) == before
        report = subprocess.run([sys.executable, "-m", "flockgp.report", str(out),
                                 "--no-figures"], capture_output=True, text=True)  # fmt: skip
        assert "2 jobs of 2 expected: 2 ok" in report.stdout, report.stdout + report.stderr
    else:
        assert not out.exists()


def test_a_stale_metrics_json_cannot_hide_a_bad_job(tmp_path):
    out = tmp_path / "sw"
    assert sweep(tmp_path, out, "controller.k_v=1,2").returncode == 0
    proc = sweep(tmp_path, out, "controller.k_v=1,2", "resume=true", "sim.T=0.3",
                 env={"FLOCKGP_THREADS": "x"})  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert count_line(proc).startswith(f"flockgp: sweep {out}: 2 invalid")
    assert not (out / "0" / "metrics.json").exists()


@pytest.mark.parametrize("text", ["{trunc", "[]", '{"compare": "x"}'])
def test_a_corrupt_job_file_is_counted_and_named(tmp_path, text):
    out = tmp_path / "sw"
    proc = sweep(tmp_path, out, "controller.k_v=1,2")
    assert proc.returncode == 0, proc.stderr
    (out / "1" / "metrics.json").write_text(text)
    from flockgp.study.sweep import sweep_summary

    line, code = sweep_summary(out)
    assert code == 3 and "1 corrupt" in line and "corrupt: jobs 1" in line
    report = subprocess.run([sys.executable, "-m", "flockgp.report", str(out), "--no-figures"],
                            capture_output=True, text=True)  # fmt: skip
    assert report.returncode == 0, report.stderr
    assert "metrics.json" in (out / "summary.md").read_text()  # the file is named


def test_two_sweeps_into_one_dir_the_second_is_refused(tmp_path):
    out = tmp_path / "sw"
    first = sweep_in_background(tmp_path, out, "sim.T=3")
    deadline = time.time() + 60
    while not (out / "sweep.json").exists() and time.time() < deadline:
        time.sleep(0.1)
    second = sweep(tmp_path, out, "controller.k_v=3,4")
    _, err = first.communicate(timeout=300)
    assert second.returncode == 2 and len(errors(second)) == 1, second.stderr
    assert "another run writes it now" in second.stderr
    assert first.returncode == 0, err
    assert count_line(subprocess.CompletedProcess([], 0, "", err)).endswith(": 2 ok")


def test_a_sweep_killed_mid_job_resumes_that_job(tmp_path):
    out = tmp_path / "sw"
    proc = sweep_in_background(tmp_path, out, "sim.T=30")
    deadline = time.time() + 60
    while not (out / "0" / rundir.RECORD).exists() and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert not (out / "0" / "metrics.json").exists()
    again = sweep(tmp_path, out, "controller.k_v=1,2", "resume=true", "sim.T=30")
    assert again.returncode == 0, again.stderr
    assert count_line(again) == f"flockgp: sweep {out}: 2 ok"
    assert json.loads((out / "0" / "metrics.json").read_text())["status"] == "ok"


def test_a_compare_preset_of_a_config_dir_is_found(tmp_path):
    (tmp_path / "mine" / "controller").mkdir(parents=True)
    (tmp_path / "mine" / "controller" / "slow.yaml").write_text(
        "defaults:\n  - nominal\n  - _self_\nk_v: 3.0\n"
    )
    run = tmp_path / "run"
    proc = cli(tmp_path, "--config-dir", tmp_path / "mine", *FAST, "compare=[slow]",
               f"hydra.run.dir={run}")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    m = json.loads((run / "metrics.json").read_text())
    assert m["compare"]["slow"]["status"] == "ok" and (run / "compare" / "slow").is_dir()


def test_a_job_refused_before_its_claim_counts_as_this_sweeps(tmp_path):
    """An interpolation that cannot resolve fails before the job records its identity: the
    job is still this sweep's (invalid), never an earlier sweep's stale one."""
    out = tmp_path / "sw"
    # compare=[]: the nominal law renamed beside the nominal preset would run it twice
    proc = sweep(tmp_path, out, "controller.name=a,${nosuch}", "compare=[]")
    assert proc.returncode == 2, proc.stderr
    assert count_line(proc) == f"flockgp: sweep {out}: 1 invalid, 1 ok (invalid: jobs 1)"
    again = sweep(tmp_path, out, "controller.name=a,b", "compare=[]", "resume=true")
    assert again.returncode == 0 and count_line(again) == f"flockgp: sweep {out}: 2 ok"
