"""A multirun as a product (flockgp.study.sweep): the job count, progress lines, resume, the
report at the end; counts against hand-expanded sweeps, one resumed sweep end to end."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import pytest
from _helpers import CONF
from omegaconf import OmegaConf

from flockgp import rundir
from flockgp.artifacts import write_json
from flockgp.errors import ParameterError
from flockgp.study import sweep


# ------------------------------------------------------------------ the job count
@pytest.mark.parametrize(
    "overrides,want,swept",
    [
        (["sim.T=0.2"], 1, []),
        (["a=1,2,3", "b=x,y"], 3 * 2, ["a", "b"]),
        (["seed=range(0,5)", "gp.budget=25,50"], 5 * 2, ["seed", "gp.budget"]),
        (["a=1,2", "b=7", "a=3,4,5"], 3, ["a"]),  # a key given twice: the last one counts
        (["kernel=choice(rbf,matern)", "+x=1,2", "gp/data=first,window"], 2 * 2 * 2,
         ["kernel", "x", "gp/data"]),
        (["kernel=glob(*)"], len(list((CONF / "kernel").glob("*.yaml"))), ["kernel"]),
        (["kernel=glob(matern*)", "seed=0,1"], 3 * 2, ["kernel", "seed"]),
        (["kernel=glob(rb*)", "seed=0,1"], 2, ["seed"]),  # one option: not swept
    ],
)  # fmt: skip
def test_count_jobs_as_hydras_basic_sweeper(overrides, want, swept):
    """The job count and the swept keys (sweep.json's ``swept``: a partial sweep's report
    keeps them as columns) of the basic sweeper."""
    from hydra import initialize_config_module

    from flockgp.cli.callbacks import SweepSummary

    with initialize_config_module(config_module="flockgp.conf", version_base="1.3"):
        assert SweepSummary.count_jobs(overrides) == want
        assert SweepSummary.swept_keys(overrides) == swept


def _config(sweeper: dict, task=(), sweep_dir="multirun/x", **top):
    hydra = {"sweeper": sweeper, "overrides": {"task": list(task)}, "mode": "MULTIRUN",
             "sweep": {"dir": str(sweep_dir)}}  # fmt: skip
    return OmegaConf.create({"hydra": hydra, **top})


def test_expected_jobs_by_sweeper():
    seen = []

    def count(overrides):
        seen.append(overrides)
        return 6

    basic = {"_target_": "hydra._internal.core_plugins.basic_sweeper.BasicSweeper",
             "params": {"seed": "0,1"}}  # fmt: skip
    assert sweep.expected_jobs(_config(basic, ["a=1,2,3"]), count) == 6
    assert seen == [["seed=0,1", "a=1,2,3"]]  # the sweeper's params first, as Hydra does
    optuna = {"_target_": "hydra_plugins.hydra_optuna_sweeper.OptunaSweeper", "n_trials": 7}
    assert sweep.expected_jobs(_config(optuna), count) == 7
    nevergrad = {"_target_": "x.NevergradSweeper", "optim": {"budget": 9}}
    assert sweep.expected_jobs(_config(nevergrad), count) == 9
    assert sweep.expected_jobs(_config({"_target_": "x.Other"}), count) is None

    def broken(overrides):
        raise ValueError("glob without a config loader")

    assert sweep.expected_jobs(_config(basic), broken) is None


def test_resume_into_a_new_sweep_dir_says_so(tmp_path, capsys):
    cfg = _config({"_target_": "x.Other"}, sweep_dir=tmp_path / "new", resume=True)
    sweep.SweepProgress().on_multirun_start(cfg)
    assert "holds no sweep yet: every job runs" in capsys.readouterr().err


# ------------------------------------------------------------------ progress lines
def _sweep_dir(root, jobs, done, at_start, started_ago, now):
    for i in range(max(jobs or 0, done)):
        (root / str(i) / ".hydra").mkdir(parents=True)
        if i < done:
            name = "metrics.json" if i % 2 else "error.json"  # both count as over
            (root / str(i) / name).write_text("{}")
    write_json(root / sweep.STATE, {"jobs": jobs, "started": now - started_ago,
                                    "done_at_start": at_start})  # fmt: skip


@pytest.mark.parametrize(
    "jobs,done,at_start,ago,want",
    [
        (4, 2, 0, 60.0, "sweep: 2/4 jobs done, ~1.0 min left"),  # 2 left at 30 s each
        (10, 1, 0, 30.0, "sweep: 1/10 jobs done, ~4.5 min left"),
        (100, 10, 0, 100.0, "sweep: 10/100 jobs done, ~15 min left"),
        (3, 2, 0, 10.0, "sweep: 2/3 jobs done, ~5 s left"),
        (4, 4, 0, 60.0, "sweep: 4/4 jobs done"),
        (4, 2, 2, 60.0, "sweep: 2/4 jobs done"),  # resumed: none done since the start yet
        (None, 2, 0, 60.0, "sweep: 2 jobs done"),  # N unknown
    ],
)
def test_progress_line(tmp_path, jobs, done, at_start, ago, want):
    now = time.time()
    _sweep_dir(tmp_path, jobs, done, at_start, ago, now)
    assert sweep.progress_line(tmp_path, now=now) == want


# ------------------------------------------------------------------ resume
def _cfg(resume=True, threads="auto", objective="lyapunov_normalized_final"):
    return OmegaConf.create({"resume": resume, "threads": threads, "objective": objective})


CONFIG = {"seed": 1, "gp": {"budget": 50}}


def _finished(job, status="ok", value=0.25, config=CONFIG, compare=None, sweep_id=None):
    job.mkdir(parents=True, exist_ok=True)
    rundir.claim(job, config, [], resume=False, key="k", sweep=sweep_id)
    m = {"controller": "learning", "status": status, "lyapunov_normalized_final": value}
    if compare:
        m["compare"] = compare
    write_json(job / "metrics.json", m)


@pytest.mark.parametrize(
    "status,compare,want",
    [
        ("ok", None, 0.25),
        ("diverged", None, math.inf),
        ("ok", {"nominal": {"status": "failed"}}, math.inf),
    ],
)
def test_a_finished_job_is_not_run_again(tmp_path, status, compare, want):
    _finished(tmp_path / "0", status, compare=compare)
    got = sweep.start_job(tmp_path / "0", _cfg(), CONFIG, ["resume=true"], tmp_path)
    assert got == want
    assert (tmp_path / "0" / "metrics.json").exists()


def test_a_job_of_another_config_runs_again_and_keeps_the_old_aside(tmp_path):
    _finished(tmp_path / "0", config={**CONFIG, "seed": 2})
    assert sweep.start_job(tmp_path / "0", _cfg(), CONFIG, [], tmp_path) is None
    assert not (tmp_path / "0" / "metrics.json").exists()
    (moved,) = (tmp_path / rundir.STALE).iterdir()
    assert (moved / "metrics.json").exists()  # moved aside, never deleted


def test_a_bad_thread_count_leaves_no_earlier_metrics(tmp_path, monkeypatch):
    monkeypatch.setenv(sweep.THREADS_ENV, "x")
    _finished(tmp_path / "0", config={**CONFIG, "seed": 2})
    with pytest.raises(ParameterError):
        sweep.start_job(tmp_path / "0", _cfg(), CONFIG, [], tmp_path)
    assert not (tmp_path / "0" / "metrics.json").exists()  # claimed before the check


def test_a_resumed_single_run_keeps_its_exit_code(tmp_path):
    _finished(tmp_path, "failed")
    with pytest.raises(SystemExit) as exc:
        sweep.start_job(tmp_path, _cfg(), CONFIG, [])
    assert exc.value.code == 3


@pytest.mark.parametrize(
    "cfg,param", [(_cfg("yes"), "resume"), (_cfg(objective="bogus"), "objective")]
)
def test_bad_resume_values_name_their_key(tmp_path, cfg, param):
    _finished(tmp_path / "0")
    with pytest.raises(ParameterError) as exc:
        sweep.start_job(tmp_path / "0", cfg, CONFIG, [], tmp_path)
    assert exc.value.param == param


@pytest.mark.parametrize(
    "metrics,want",
    [
        ({"min_distance": 3}, 3.0),
        ({"settling_time": None}, math.nan),  # never settled
        ({"min_distance": 3, "status": "diverged"}, math.inf),
        ({"min_distance": 3, "compare": {"nominal": {"status": "failed"}}}, math.inf),
    ],
)
def test_the_objective_a_job_returns(metrics, want):
    key = next(k for k in ("min_distance", "settling_time") if k in metrics)
    got = sweep.objective({"controller": "c", **metrics}, key)
    assert got == want or (math.isnan(want) and math.isnan(got))


# ------------------------------------------------------------------ the launcher's threads
@pytest.mark.parametrize("env,threads,want", [("1", "auto", 1), ("4", "auto", 4), ("1", 2, 2)])
def test_a_launcher_preset_sets_threads_auto(tmp_path, monkeypatch, env, threads, want):
    monkeypatch.setenv(sweep.THREADS_ENV, env)
    cfg = _cfg(False, threads)
    assert sweep.start_job(tmp_path, cfg, CONFIG, []) is None
    assert cfg.threads == want


@pytest.mark.parametrize("env", ["0", "two", "-1"])
def test_a_bad_launcher_thread_count_names_the_variable(tmp_path, monkeypatch, env):
    monkeypatch.setenv(sweep.THREADS_ENV, env)
    with pytest.raises(ParameterError) as exc:
        sweep.start_job(tmp_path, _cfg(False), CONFIG, [])
    assert exc.value.param == sweep.THREADS_ENV


# ------------------------------------------------------------------ the end of a sweep
def _ended(tmp_path, statuses):
    for i, status in enumerate(statuses):
        (tmp_path / str(i) / ".hydra").mkdir(parents=True)
        (tmp_path / str(i) / ".hydra" / "overrides.yaml").write_text(f"- a={i}\n")
        if status == "invalid":
            write_json(tmp_path / str(i) / "error.json", {"status": "invalid", "error": "x"})
        else:
            _finished(tmp_path / str(i), status)
    return _config({"_target_": "x.BasicSweeper"}, sweep_dir=tmp_path, objective="min_distance",
                   figures=False)  # fmt: skip


def test_a_failing_report_does_not_hide_the_exit_code(tmp_path, monkeypatch, capsys):
    cfg = _ended(tmp_path, ["ok", "invalid"])

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(sweep.report, "write", broken)
    with pytest.raises(SystemExit) as exc:
        sweep.SweepProgress().on_multirun_end(cfg)
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert "report failed (RuntimeError: disk full)" in lines[0]
    assert lines[-1] == f"flockgp: sweep {tmp_path}: 1 invalid, 1 ok (invalid: jobs 1)"


def test_a_sweep_ends_with_its_report(tmp_path, capsys):
    cfg = _ended(tmp_path, ["ok", "ok"])
    sweep.SweepProgress().on_multirun_end(cfg)  # exit code 0: no SystemExit
    assert (tmp_path / "summary.md").exists() and (tmp_path / "summary.csv").exists()
    assert "min_distance_mean" in (tmp_path / "summary.csv").read_text()  # the objective too
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith(": 2 ok")


@pytest.mark.parametrize(
    "records,code,words",
    [
        ({"0": "ok", "1": "ok"}, 0, ["2 ok"]),
        ({"0": "ok", "1": "diverged", "2": "crashed"}, 3, ["1 crashed", "1 diverged", "1 ok"]),
        ({"0": "invalid", "1": "failed"}, 2, ["1 failed", "1 invalid"]),
        ({"0": "ok", "1": None}, 3, ["1 killed", "1 ok", "killed: jobs 1"]),
        ({"0": "ok", "1": "corrupt"}, 3, ["1 corrupt", "1 ok", "corrupt: jobs 1"]),
        ({"0": "ok", "1": "stale"}, 0, ["1 ok", "; stale, of an earlier sweep: jobs 1"]),
        ({"0": "ok", "1": "interrupted"}, 3, ["1 interrupted"]),
        # the main controller ok, the nominal law beside it diverged: said, exit 3 as a run's
        ({"0": "ok", "1": "beside-diverged"}, 3, ["1 ok", "1 nominal diverged",
                                                  "nominal diverged: jobs 1"]),
    ],
)  # fmt: skip
@pytest.mark.parametrize("announced", [None, 3])
def test_the_count_at_a_sweeps_end(tmp_path, records, code, words, announced):
    write_json(tmp_path / "sweep.json", {"id": "this", "jobs": announced})
    for job, status in records.items():
        folder = tmp_path / job
        (folder / ".hydra").mkdir(parents=True)
        rundir.claim(folder, {"job": job}, [f"a={job}"], resume=False, key="k",
                     sweep="old" if status == "stale" else "this")  # fmt: skip
        if status in ("ok", "diverged", "failed", "interrupted", "stale", "beside-diverged"):
            main = status if status in ("diverged", "failed", "interrupted") else "ok"
            metrics = {"controller": "c", "status": main}
            if status == "beside-diverged":
                metrics["compare"] = {"nominal": {"status": "diverged", "stopped_at": 1.2}}
            write_json(folder / "metrics.json", metrics)
        elif status == "corrupt":
            (folder / "metrics.json").write_text('{"contr')
        elif status is not None:
            write_json(folder / "error.json", {"status": status, "error": "x"})
    line, got = sweep.sweep_summary(tmp_path)
    this = sum(s != "stale" for s in records.values())
    missing = (announced or 0) - this
    assert got == (3 if missing > 0 and code != 2 else code)  # bad input comes first
    for word in words:
        assert word in line, line
    assert (f"{missing} not run" in line) == (missing > 0), line


# ------------------------------------------------------------------ end to end
def _sweep(cwd, out, *extra):
    args = ["-m", "controller=nominal", "graph=triangle", "sim.T=0.2", "figures=false"]
    args += ["controller.k_v=0.5,1,2", f"hydra.sweep.dir={out}", *extra]
    proc = subprocess.run([sys.executable, "-m", "flockgp.run", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return [ln for ln in proc.stderr.splitlines() if ln.startswith("flockgp: ")]


@pytest.mark.slow
def test_a_resumed_sweep_runs_only_the_missing_job(tmp_path):
    out = tmp_path / "sweep"
    first = _sweep(tmp_path, out)
    progress = [ln for ln in first if "jobs done" in ln]
    assert [ln.split(",")[0] for ln in progress] == [f"flockgp: sweep: {k}/3 jobs done"
                                                     for k in (1, 2, 3)]  # fmt: skip
    assert all(" left" in ln for ln in progress[:2]) and progress[2].endswith("3/3 jobs done")
    assert sum(ln.startswith("flockgp: start:") for ln in first) == 3
    kept = {j: (out / j / "metrics.json").read_text() for j in ("0", "2")}
    (out / "1" / "metrics.json").unlink()
    second = _sweep(tmp_path, out, "resume=true")
    started = [ln for ln in second if ln.startswith("flockgp: start:")]
    assert len(started) == 1 and started[0].endswith(f"artifacts in {out / '1'}")
    resumed = [ln for ln in second if ln.startswith("flockgp: resume:")]
    assert sum("holds a finished run of this config" in ln for ln in resumed) == 2
    assert [ln for ln in resumed if "held an unfinished run of this config" in ln] == [
        ln for ln in resumed if f"{out / '1'} held" in ln
    ]  # job 1's own unfinished artifacts, moved aside: said so, not as another config's
    assert len(resumed) == 3 and not any("another config" in ln for ln in second)
    assert {j: (out / j / "metrics.json").read_text() for j in ("0", "2")} == kept
    assert json.loads((out / "1" / "metrics.json").read_text())["status"] == "ok"
    assert second[-1] == f"flockgp: sweep {out}: 3 ok"
    assert (out / "summary.csv").read_text().count("\n") == 1 + 3  # header, three settings


@pytest.mark.parametrize(
    "plant,words",
    [
        (lambda d: (d / "sweep.json").mkdir(), "its sweep.json is not a file"),
        (lambda d: (d / rundir.STALE).write_text("x"), "its .stale is not a folder"),
        (lambda d: (d / "a" / "0" / ".hydra").mkdir(parents=True)
         or write_json(d / "a" / "0" / "metrics.json", {}), "holds an earlier sweep's jobs (1)"),
    ],
)  # fmt: skip
def test_a_sweep_dir_it_cannot_trust_is_refused(tmp_path, plant, words):
    plant(tmp_path)
    with pytest.raises(rundir.RunDirError, match=words.replace("(", r"\(").replace(")", r"\)")):
        sweep.claim_sweep(tmp_path, resume=False)
    fd = None
    if "earlier" in words:  # resume may go on; the nested job counts as an earlier one
        fd = sweep.claim_sweep(tmp_path, resume=True)
        os.close(fd)
