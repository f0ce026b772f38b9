"""The Hydra CLI end to end, by process: ``python -m flockgp.run ...`` from a tmp cwd (forked
from a server that has imported it, tests/_forkcli.py; the default run in a fresh interpreter)."""

from __future__ import annotations

import json
import re
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import _forkcli as forkcli
import numpy as np
import pytest
from _helpers import CONF, graph_values
from _reference import disagreement_np, shape_error_np
from _tiers import quick_sample
from scipy.spatial.distance import pdist

METRIC_KEYS = {
    "shape_error_final",
    "velocity_disagreement_final",
    "lyapunov_final",
    "mean_velocity_drift",
    "min_distance",
    "wall_time_s",
    "steps_per_s",
    "diverged",
}
PER_AGENT = ("q", "v", "u", "f_true", "f_pred", "f_std")


def cli(cwd: Path, *args: str, timeout: float = 300, fresh: bool = False):
    """``python -m flockgp.run *args`` in ``cwd``, forked from a server that has imported the CLI
    (tests/_forkcli.py); ``fresh``: a new interpreter, the entry point itself."""
    return forkcli.cli(cwd, *args, timeout=timeout, fresh=fresh)


def run_in(tmp: Path, *args: str, **kw) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp / "run"
    return cli(tmp, *args, f"hydra.run.dir={out}", **kw), out


def _lst(x) -> str:
    """A Python list as a Hydra override value."""
    return json.dumps(x).replace(" ", "")


def load_npz(path: Path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


# ------------------------------------------------------------------ successful runs
@pytest.mark.parametrize(
    ("override", "line"),
    quick_sample([("~disturbance", "disturbance=None: a run needs one"),
     ("~graph", "graph=None: a run needs one"), ("~gp", "gp=None: a run needs one"),
     ("~gp/model", "gp/model=None: a run needs one"), ("~bound", None), ("~bound=null", None),
     ("~disturbance=six", "Could not delete 'disturbance=six'. No match in the defaults list"),
     ("~settle_tol", "settle_tol=None: is a key of every run and cannot be dropped"),
     ("~objective=lyapunov_normalized_final",
      "objective=None: is a key of every run and cannot be dropped"),
     ("~seed", "seed=None: is a key of every run and cannot be dropped"),
     ("gp/model=null", "gp/model='null': Config group override must be a string or a list. "
      "Got NoneType (name an option)"),
     ("disturbance=null", "disturbance='null': Config group override must be a string or a list. "
      "Got NoneType (name an option)"),
     ("bound=null", "bound='null': Config group override must be a string or a list. Got "
      "NoneType (name an option; ~bound drops it)")], 3),
)  # fmt: skip
def test_a_group_a_run_needs_is_not_dropped(tmp_path, override, line):
    """``~<group>`` of a group every run needs, or one of the run's own keys (``~seed``;
    ``~figures`` failed only after the run), is refused in one line naming it; ``~bound`` (an
    optional part) runs; a null given to a group offers ``~<group>`` only where dropping
    it runs."""
    proc, out = run_in(tmp_path, override, "sim.T=0.05", "figures=false", "compare=[]")
    if line is None:
        assert proc.returncode == 0, proc.stderr
        return
    err = proc.stderr.strip()
    assert proc.returncode == 2 and len(err.splitlines()) == 1, err
    assert err.startswith(f"flockgp: error: {line}"), err
    assert not out.exists()


@pytest.mark.parametrize(
    ("override", "line"),
    quick_sample([("seed=${oops}", "seed='${oops}': Interpolation key 'oops' not found"),
     ("sim.dt=${sim.nope}", "sim.dt='${sim.nope}': Interpolation key 'sim.nope' not found"),
     ("gp.budget=${oc.env:FLOCKGP_UNSET_VARIABLE}",
      "gp.budget='${oc.env:FLOCKGP_UNSET_VARIABLE}': KeyError raised while resolving")], 1),
)  # fmt: skip
def test_an_interpolation_that_does_not_resolve_names_its_override(tmp_path, override, line):
    """An override whose interpolation does not resolve is refused in one line naming that
    override (OmegaConf names the key that read it: ``gp.seed`` for ``seed``), and no run dir
    is left."""
    proc, out = run_in(tmp_path, override, "sim.T=0.05", "figures=false", "compare=[]")
    err = proc.stderr.strip()
    assert proc.returncode == 2 and len(err.splitlines()) == 1, err
    assert err.startswith(f"flockgp: error: {line}"), err
    assert not out.exists()


@pytest.mark.parametrize(
    ("dropped", "ok"),
    [pytest.param("~bound", True, marks=pytest.mark.slow), ("~disturbance", False)],
)
def test_a_sweep_drops_an_optional_group_from_every_job(tmp_path, dropped, ok):
    """In a sweep (whose jobs' overrides read ``~bound=null``) ``~bound`` runs every job, and
    ``~disturbance`` makes each job invalid with the one-line refusal, the sweep going on."""
    out = tmp_path / "sweep"
    proc = cli(tmp_path, "-m", "seed=0,1", dropped, "sim.T=0.05", "figures=false",
               "compare=[]", f"hydra.sweep.dir={out}")  # fmt: skip
    summary = proc.stderr.strip().splitlines()[-1]
    if ok:
        assert proc.returncode == 0 and summary.endswith(": 2 ok"), proc.stderr
    else:
        assert proc.returncode == 2 and "2 invalid" in summary, proc.stderr
        assert proc.stderr.count("disturbance=None: a run needs one") == 2, proc.stderr


@pytest.mark.slow
def test_a_config_dir_option_named_none_is_that_option(tmp_path):
    """An option that a ``--config-dir`` adds under a null-like name (kernel/none.yaml) is
    that option, as Hydra composes it: the run's kernel is that file's."""
    conf = tmp_path / "myconf" / "kernel"
    conf.mkdir(parents=True)
    text = (CONF / "kernel" / "matern.yaml").read_text()
    (conf / "none.yaml").write_text(text)
    proc, out = run_in(tmp_path, "--config-dir", str(tmp_path / "myconf"), "kernel=none",
                       "sim.T=0.05", "figures=false", "compare=[]")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    resolved = (out / ".hydra" / "config.yaml").read_text()
    assert "flockgp.gp.kernels.matern" in resolved and "nu: 2.5" in resolved, resolved


@pytest.mark.parametrize(
    ("override", "code", "disturbance"),
    [("disturbance=none", 0, "none"),
     pytest.param("disturbance='tetra'", 0, "tetra", marks=pytest.mark.slow),  # runs: slow
     pytest.param('disturbance="none"', 0, "none", marks=pytest.mark.slow),
     ("disturbance=null", 2, None), ("gp=true", 2, None), ("kernel=3", 2, None)],
)  # fmt: skip
def test_a_group_option_named_like_a_null_is_that_option(tmp_path, override, code, disturbance):
    """``disturbance=none`` is the group's option (no unknown force) and runs, quoted or not,
    as a quoted option name does; a null, a number or a word that names no option of the group
    is refused naming the group."""
    proc, out = run_in(tmp_path, override, "sim.T=0.05", "figures=false", "compare=[]")
    assert proc.returncode == code, proc.stderr
    if code == 0:
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["disturbance"] == disturbance
    else:
        group, value = override.split("=")
        line = proc.stderr.strip()
        assert line.startswith(f"flockgp: error: {group}='{value}': "), line
        assert len(line.splitlines()) == 1 and not out.exists(), line


@pytest.mark.slow
def test_default_short_run(tmp_path):
    proc, out = run_in(tmp_path, "sim.T=0.5", fresh=True)  # the entry point, not a fork
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert METRIC_KEYS <= set(metrics)
    assert metrics["diverged"] is False
    assert metrics["graph"] == "tetra" and metrics["disturbance"] == "tetra"
    assert metrics["wall_time_s"] > 0 and metrics["steps_per_s"] > 0

    tr = load_npz(out / "trajectory.npz")
    R = 0.5 / 1e-3 / 10 + 1  # default record_every = 10
    tetra = graph_values("tetra")
    assert tr["t"].shape == (R,)
    assert tr["t"][0] == 0.0 and tr["t"][-1] == pytest.approx(0.5)
    for k in PER_AGENT:
        assert tr[k].shape == (R, 1, 4, 3), k
    np.testing.assert_array_equal(tr["edges"], tetra["edges"])
    assert tr["edges"].shape == (6, 2) and tr["distances"].shape == (6,)
    np.testing.assert_allclose(tr["distances"], 300.0, rtol=1e-12)
    np.testing.assert_array_equal(tr["q"][0, 0], tetra["q0"])
    np.testing.assert_array_equal(tr["v"][0, 0], tetra["v0"])

    # metrics.json agrees with the trajectory it was computed from
    e = shape_error_np(tr["q"], tr["edges"], tr["distances"])
    dl = disagreement_np(tr["v"])
    assert metrics["shape_error_final"] == pytest.approx(e[-1, 0], rel=1e-9)
    assert metrics["velocity_disagreement_final"] == pytest.approx(dl[-1, 0], rel=1e-9)
    assert metrics["lyapunov_final"] == pytest.approx(0.5 * e[-1, 0] ** 2 + dl[-1, 0] ** 2)
    vbar = tr["v"].mean(2)
    drift = np.linalg.norm(vbar[-1, 0] - vbar[0, 0])
    assert metrics["mean_velocity_drift"] == pytest.approx(drift, rel=1e-9)
    assert metrics["min_distance"] == pytest.approx(min(pdist(x[0]).min() for x in tr["q"]))

    pngs = sorted((out / "figures").glob("*.png"))
    assert pngs, "no figures"
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # nothing written to the cwd outside the run dir
    assert {p.name for p in tmp_path.iterdir()} == {"run"}


@pytest.mark.slow  # a CLI run of a batch
def test_batch_option(tmp_path):
    proc, out = run_in(tmp_path, "sim.batch=3", "sim.T=0.2", "figures=false")
    assert proc.returncode == 0, proc.stderr
    tr = load_npz(out / "trajectory.npz")
    for k in PER_AGENT:
        assert tr[k].shape == (21, 3, 4, 3), k
    assert json.loads((out / "metrics.json").read_text())["batch"] == 3
    # member 0 starts at q0, the others at perturbations of it
    assert not np.allclose(tr["q"][0, 1], tr["q"][0, 0])


# ------------------------------------------------------------------ bad inputs
K5_MINUS_EDGE = [[i, j] for i in range(5) for j in range(i + 1, 5) if (i, j) != (3, 4)]
K4 = [[i, j] for i in range(4) for j in range(i + 1, 4)]
SIX_Q0 = [[0, 0], [300, 0], [0, 300], [300, 300], [150, 500], [900, 900]]
FOUR_Q0 = [[0, 0], [300, 0], [0, 300], [300, 300]]

BAD = {
    "not-connected": (
        [
            "graph=custom",
            f"graph.edges={_lst(K5_MINUS_EDGE)}",
            f"graph.q0={_lst(SIX_Q0)}",
            f"graph.distances={_lst([300.0] * 9)}",
            "graph.shape=null",
        ],
        "graph.edges",
        "connected",
    ),
    "not-minimally-rigid": (
        [
            "graph=custom",
            f"graph.edges={_lst(K4)}",
            f"graph.q0={_lst(FOUR_Q0)}",
            f"graph.distances={_lst([300.0] * 6)}",
            "graph.shape=null",
        ],
        "graph.edges",
        "minimally rigid",
    ),
    "not-infinitesimally-rigid": (
        ["graph=custom", "graph.distances=null", "graph.shape=[[0,0],[100,0],[200,0]]"],
        "graph.shape",
        "infinitesimally rigid",
    ),
    "missing-agent": (["graph=custom", "graph.edges=[[0,1],[1,2],[0,3]]"], "graph.edges", "3"),
    "q0-shape": (["graph=custom", "graph.q0=[[0,0,0],[1,1,1],[2,2,2]]"], "graph.q0", "shape"),
    "distance-zero": (
        ["graph=custom", "graph.distances=[300,0,300]", "graph.shape=null"],
        "graph.distances",
        "",
    ),
    "dt-zero": (["sim.dt=0"], "sim.dt", ""),
    "T-negative": (["sim.T=-1"], "sim.T", ""),
    "budget-zero": (["gp.budget=0"], "gp.budget", ""),
    "noise-negative": (["gp.model.noise_std=-1"], "gp.model.noise_std", ""),
    "unknown-objective": (["objective=speed"], "objective", "speed"),
    "gp-model-choice": (["gp.model=vfe"], "gp.model", "exact"),
    "batch-type": (["sim.batch=abc"], "sim.batch", "abc"),
    "unknown-compare": (["compare=[bogus]"], "compare", "bogus"),
    "oracle-typo": (["controller.prior=oracel"], "controller.prior", "oracel"),
}


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory):
    """All bad-input runs, two at a time (each is a short process that fails at startup)."""
    root = tmp_path_factory.mktemp("bad")

    def go(name):
        tmp = root / name
        tmp.mkdir()
        proc, out = run_in(tmp, *BAD[name][0], timeout=120)
        return name, (proc, tmp, out)

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(go, BAD))


@pytest.mark.slow  # the shared fixture runs all the processes
@pytest.mark.xdist_group("bad_runs")  # on one worker: the fixture runs once
@pytest.mark.parametrize("name", list(BAD))
def test_bad_input_fails_cleanly(bad_runs, name):
    proc, tmp, out = bad_runs[name]
    _, key, word = BAD[name]
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert key in lines[0] and word in lines[0], lines[0]
    assert "Traceback" not in proc.stderr
    for artifact in ("metrics.json", "trajectory.npz"):
        assert not list(tmp.rglob(artifact)), artifact


def test_unknown_option(tmp_path):
    proc, out = run_in(tmp_path, "graph=nope", timeout=120)
    assert proc.returncode != 0
    assert "nope" in proc.stderr  # Hydra's own message names the missing option
    assert not list(tmp_path.rglob("metrics.json"))


# ------------------------------------------------------------------ divergence, multirun
@pytest.mark.slow
@pytest.mark.parametrize(
    "args",
    [
        ["controller.k_e=1", "controller.k_v=1", "sim.dt=0.05"],
        ["controller=nominal", "sim.max_state=500", "sim.T=8", "figures=false"],
    ],
    ids=["unit-gains", "max_state"],
)
def test_diverging_run_keeps_its_records(tmp_path, args):
    proc, out = run_in(tmp_path, *args)
    assert proc.returncode != 0
    assert "diverged" in proc.stderr and "Traceback" not in proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["diverged"] is True
    tr = load_npz(out / "trajectory.npz")
    assert len(tr["t"]) >= 1 and np.all(np.diff(tr["t"]) > 0)
    assert tr["t"][-1] <= metrics["diverged_at"] + 1e-9
    for k in ("q", "v"):
        assert tr[k].shape[0] == len(tr["t"]) and np.all(np.isfinite(tr[k]))
    bound = 500.0 if "sim.max_state=500" in args else 1e8
    assert np.abs(tr["q"]).max() <= bound and np.abs(tr["v"]).max() <= bound
    assert metrics["t_final"] == pytest.approx(tr["t"][-1])


@pytest.mark.slow
def test_multirun_writes_one_metrics_per_job(tmp_path):
    sweep = tmp_path / "sweep"
    proc = cli(tmp_path, "-m", "sim.T=0.2", "graph=triangle,tetra", f"hydra.sweep.dir={sweep}")
    assert proc.returncode == 0, proc.stderr
    found = sorted(sweep.glob("*/metrics.json"))  # each job's, not its compare/ variants'
    assert len(found) == 2
    got = {json.loads(p.read_text())["graph"]: json.loads(p.read_text()) for p in found}
    assert set(got) == {"triangle", "tetra"}
    assert got["triangle"]["disturbance"] == "cohesion"  # each job's graph brings its own
    assert got["tetra"]["disturbance"] == "tetra"
    for m in got.values():
        assert m["t_final"] == pytest.approx(0.2)


# ------------------------------------------------------------------ figures on and off
OFF = ["no", "false", "off"]  # booleans to Hydra: False


@pytest.fixture(scope="module")
def figure_runs(tmp_path_factory):
    """A short run for each way of saying figures=false (two at a time)."""
    root = tmp_path_factory.mktemp("figures")

    def go(value):
        tmp = root / value
        tmp.mkdir()
        args = ["graph=triangle", "controller=nominal", "sim.T=0.1", f"figures={value}"]
        return value, run_in(tmp, *args, timeout=120)

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(go, OFF))


@pytest.mark.slow  # one CLI run per value
@pytest.mark.xdist_group("figure_runs")  # on one worker: the fixture runs once
@pytest.mark.parametrize("value", OFF)
def test_figures_off_writes_no_figures(figure_runs, value):
    from flockgp.run import compose

    assert compose([f"figures={value}"]).figures is False
    proc, out = figure_runs[value]
    assert proc.returncode == 0, proc.stderr
    assert (out / "metrics.json").exists() and (out / "trajectory.npz").exists()
    assert not (out / "figures").exists()
    assert not list(out.rglob("*.png"))


@pytest.mark.slow
def test_figures_yes_writes_them(tmp_path):
    from flockgp.run import compose

    assert compose(["figures=yes"]).figures is True
    proc, out = run_in(tmp_path, "graph=triangle", "controller=nominal", "sim.T=0.1",
                       "figures=yes")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    pngs = sorted((out / "figures").glob("*.png"))
    assert pngs and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


# ------------------------------------------------------------------ one term of a preset
FREQ = "disturbance.agents.1.x.0.freq"


def test_one_frequency_of_a_paper_force_is_overridden_by_its_path(tmp_path):
    """alignment, f_1 = [-300 sin(w v_{1,y}) - 100, -300 sin(0.01 v_{1,x}) - 100], with w = 0.5
    instead of 0.01: the run's force is that closed form at its recorded velocities."""
    from flockgp.run import compose

    args = ["graph=triangle", "disturbance=alignment", "controller=nominal", f"{FREQ}=0.5"]
    cfg = compose(args)
    assert cfg.disturbance.agents["1"].x[0].freq == 0.5  # that term only
    assert cfg.disturbance.agents["1"].y[0].freq == 0.01
    proc, out = run_in(tmp_path, *args, "sim.T=0.2", "figures=false", timeout=120)
    assert proc.returncode == 0, proc.stderr
    tr = load_npz(out / "trajectory.npz")
    v = tr["v"]  # (R, B, n, d)
    want = np.zeros_like(v)
    want[..., 0, 0] = -300.0 * np.sin(0.5 * v[..., 0, 1]) - 100.0
    want[..., 0, 1] = -300.0 * np.sin(0.01 * v[..., 0, 0]) - 100.0
    np.testing.assert_allclose(tr["f_true"], want, rtol=1e-12, atol=1e-9)
    assert np.abs(np.sin(0.5 * v[..., 0, 1]) - np.sin(0.01 * v[..., 0, 1])).max() > 0.1
    assert json.loads((out / "metrics.json").read_text())["disturbance"] == "alignment"


def test_an_infinite_frequency_is_refused(tmp_path):
    """1e400 parses as inf: refused (not finite) in one line naming the term's key, exit 2."""
    proc, out = run_in(tmp_path, "graph=triangle", "disturbance=alignment", f"{FREQ}=1e400",
                       timeout=120)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"flockgp: error: {FREQ}=inf: "), lines
    assert "finite" in lines[0]
    for artifact in ("metrics.json", "trajectory.npz", ".hydra"):
        assert not list(tmp_path.rglob(artifact)), artifact


# ------------------------------------------------------------------ a sweep with a bad value
def test_a_sweep_with_a_bad_value_is_refused_before_any_job(tmp_path):
    """Hydra's sweeper composes every job first: a bad value in a sweep list refuses the whole
    sweep, in one line naming the key and the value, exit 2; no job runs."""
    sweep = tmp_path / "sweep"
    proc = cli(tmp_path, "-m", "controller=nominal", "sim.T=0.05,abc", "figures=false",
               f"hydra.sweep.dir={sweep}", timeout=120)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("flockgp: error: sim.T='abc': "), lines
    assert not list(tmp_path.rglob("metrics.json")) and not list(tmp_path.rglob("error.json"))
    assert not list(sweep.glob("*/.hydra"))  # no job dir


@pytest.mark.parametrize(
    "swept,line",
    [
        (["seed=0,0"], "seed=0,0: sweeps 0 twice"),
        (["seed=0,1,1", "gp.budget=20,30"], "seed=0,1,1: sweeps 1 twice"),
        # one value written two ways: the same job
        (["seed=0,00"], "seed=0,00: sweeps 0 (as 00) twice"),
        (["gp.budget=10,20,010"], "gp.budget=10,20,010: sweeps 10 (as 010) twice"),
        (["sim.T=0.05,5e-2"], "sim.T=0.05,0.05: sweeps 0.05 twice"),  # as Hydra reads them
        (["seed=0,1", "hydra.output_subdir=null"], "hydra.output_subdir=None: a sweep finds"),
        (["seed=0,1", "hydra.output_subdir=cfg"], "hydra.output_subdir='cfg': a sweep finds"),
    ],
    ids=["one-key", "among-others", "spelled-twice", "leading-zero", "exponent",
         "output-subdir-null", "output-subdir-other"],
)  # fmt: skip
def test_a_sweep_that_lists_a_value_twice_is_refused(tmp_path, swept, line):
    """One job run twice would count as two samples in the report, and jobs without their
    .hydra folder are not found: refused before any job, one line naming the override, exit
    2, and no sweep dir made."""
    sweep = tmp_path / "sweep"
    proc = cli(tmp_path, "-m", "controller=nominal", "sim.T=0.05", *swept, "figures=false",
               f"hydra.sweep.dir={sweep}", timeout=120)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"flockgp: error: {line}"), lines
    assert not sweep.exists()


# ------------------------------------------------------------------ first contact
@pytest.mark.slow
def test_a_run_says_what_it_does_and_where(tmp_path):
    """Not a terminal: a start line, an end line with the numbers and the directory, in stderr
    and in run.log; the default run directory is named by date, time, graph and controller."""
    proc = cli(tmp_path, "graph=triangle", "sim.T=0.3", "figures=false")
    assert proc.returncode == 0, proc.stderr
    (run_dir,) = (tmp_path / "outputs").glob("*/*")
    assert run_dir.name.endswith("-triangle-learning-T0.3"), run_dir.name  # + its overrides
    lines = proc.stderr.strip().splitlines()
    assert lines[0].startswith("flockgp: start: graph triangle, disturbance cohesion: learning")
    assert "1 thread(s)" in lines[0] and str(run_dir) in lines[0]
    assert lines[-1].startswith("flockgp: done in ") and "|delta|" in lines[-1]
    assert str(run_dir) in lines[-1]
    # the default compares with the nominal law: its numbers and the ratios, nominal's over
    # learning's, as metrics.json has them
    assert "learning vs nominal" in lines[0] and "| nominal: |e| " in lines[-1]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    nominal = metrics["compare"]["nominal"]
    for name, key in (("|delta|", "velocity_disagreement_final"), ("drift", "mean_velocity_drift")):
        ratio = nominal[key] / metrics[key]
        text = f"{ratio:.3g}x lower" if ratio >= 1 else f"{1 / ratio:.3g}x higher"
        assert f"{name} {text}" in lines[-1], name
    # the done line's time is the whole run's: both loops and the rest
    done = float(re.match(r"flockgp: done in ([\d.]+) s", lines[-1]).group(1))
    assert done >= metrics["wall_time_s"] + nominal["wall_time_s"] - 0.05
    log = (run_dir / "run.log").read_text()
    assert "start: graph triangle, disturbance cohesion" in log and "done in " in log
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["threads"] == 1 and metrics["status"] == "ok"
    assert 0 <= metrics["force_error_relative"] < 1
    assert (run_dir / ".hydra" / "overrides.yaml").exists()


def test_help_lists_groups_options_and_keys(tmp_path):
    proc = cli(tmp_path, "--help", timeout=60)
    assert proc.returncode == 0, proc.stderr
    expected = ["graph (default: tetra)", "controller (default: learning)", "known", "svgp"]
    expected += ["gp.budget = 200:", "controller.k_v = 1.0:", "sim.dt = 0.001:", "threads = auto:"]
    expected += ["gp.schedule.sample_every = 0.025:", "gp.fit.iters = 100:", "gp.fit.optimizer"]
    expected += ["gp/model (default: exact):", "gp.model.noise_std = 1.0:"]
    expected += ["gp/data (default: first):", "figures = true:"]
    # a key that only some options have, with that option's value
    expected += ["gp.model.inducing = 50 (sgpr):", "graph.growth.jitter = 0.1 (henneberg):"]
    expected += ["graph.n = 6 (henneberg):", "graph.dim = 3:", "graph.seed = 0 (henneberg):"]
    expected += ["gp.data.threshold = 2.0 (variance):", "viz.view = follow:"]
    # the disturbance's default resolved, and its terms usable without disturbance=custom
    expected += ["disturbance (default: the graph's own: tetra under graph=tetra)"]
    expected += ["no disturbance=custom needed", "disturbance.agents = "]
    for text in expected:
        assert text in proc.stdout, text
    assert "_schema" not in proc.stdout  # the schemas are no options
    assert "${graph}" not in proc.stdout and "experiment.graph" not in proc.stdout
    for old in ("gp.sample_every", "gp.iters", "gp.inputs", "gp.noise_std", "graph.jitter"):
        assert f"{old} " not in proc.stdout and f"{old}:" not in proc.stdout, old


# ------------------------------------------------------------------ sweeps with failing jobs
@pytest.mark.slow
def test_a_sweep_survives_bad_and_diverging_jobs(tmp_path):
    """Every good job finishes, each failure is recorded, and one line counts them."""
    sweep = tmp_path / "sweep"
    proc = cli(
        tmp_path, "-m", "controller=nominal", "controller.k_v=1,0", "sim.max_state=1e8,500",
        "sim.T=8", "figures=false", f"hydra.sweep.dir={sweep}",
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr  # a job had bad input
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"flockgp: sweep {sweep}: ") and "Traceback" not in proc.stderr
    assert "1 diverged" in last and "2 invalid" in last and "1 ok" in last, last
    statuses = {}
    for job in sorted(p for p in sweep.iterdir() if p.is_dir()):
        overrides = (job / ".hydra" / "overrides.yaml").read_text()
        if (job / "metrics.json").exists():
            statuses[overrides] = json.loads((job / "metrics.json").read_text())["status"]
        else:
            record = json.loads((job / "error.json").read_text())
            assert "controller.k_v=0" in record["error"]
            statuses[overrides] = record["status"]
    assert sorted(statuses.values()) == ["diverged", "invalid", "invalid", "ok"]


# ------------------------------------------------------------------ determinism
def test_same_config_and_seed_give_identical_runs():
    """Bit-identical trajectories and metrics (timings aside), with a batch and learning."""
    from flockgp.run import compose, run_variants

    overrides = ["graph=triangle", "sim.T=0.5", "sim.batch=3", "compare=[nominal]"]
    overrides += ["gp.budget=10", "gp.fit.iters=5", "gp.fit.warm_iters=2"]
    a, b = run_variants(compose(overrides)), run_variants(compose(overrides))
    for name in ("learning", "nominal"):
        for key in ("q", "v", "u", "f_pred", "f_std"):
            x, y = getattr(a[name].result, key), getattr(b[name].result, key)
            assert np.array_equal(x.numpy(), y.numpy()), (name, key)
        drop = {"wall_time_s", "steps_per_s", "gp"}
        ma = {k: v for k, v in a[name].metrics.items() if k not in drop}
        mb = {k: v for k, v in b[name].metrics.items() if k not in drop}
        for m in (ma, mb):
            if m.get("bound"):  # the guarantee (learning): its compute time aside
                m["bound"] = {k: v for k, v in m["bound"].items() if k != "time_s"}
        assert ma == mb
    ga, gb = dict(a["learning"].metrics["gp"]), dict(b["learning"].metrics["gp"])
    ga.pop("fit_time_s"), gb.pop("fit_time_s")
    assert ga == gb


# ------------------------------------------------------------------ the corpus, through the CLI
@pytest.fixture(scope="module")
def corpus_runs(tmp_path_factory):
    """Every case of tests/cli/test_bad_inputs.py, run as a CLI process (two at a time)."""
    from .test_bad_inputs import CASES, _needs

    root = tmp_path_factory.mktemp("corpus")

    def go(i):
        overrides, key = CASES[i].values
        tmp = root / str(i)
        tmp.mkdir()
        args = ["sim.T=0.05", *_needs(list(overrides), key)]
        return i, (run_in(tmp, *args, timeout=120), tmp, key)

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(go, range(len(CASES))))


@pytest.mark.slow
def test_every_bad_input_is_one_line_exit_2_and_no_artifacts(corpus_runs):
    failures = []
    for i, ((proc, _), tmp, key) in sorted(corpus_runs.items()):
        lines = proc.stderr.strip().splitlines()
        ok = (
            proc.returncode == 2
            and len(lines) == 1
            and lines[0].startswith(f"flockgp: error: {key}=")
            and not list(tmp.rglob("metrics.json"))
            and not list(tmp.rglob("trajectory.npz"))
            and not list(tmp.rglob(".hydra"))
        )
        if not ok:
            failures.append((i, key, proc.returncode, proc.stderr[-300:]))
    assert not failures, failures[:5]


@pytest.mark.slow
def test_runs_are_identical_across_launchers(tmp_path):
    """The same sweep under the basic and the joblib launcher: bit-identical trajectories."""
    out = {}
    for launcher in ("basic", "joblib"):
        sweep = tmp_path / launcher
        proc = cli(
            tmp_path, "-m", f"hydra/launcher={launcher}", "graph=triangle", "seed=0,1",
            "sim.T=0.3", "sim.batch=2", "gp.budget=8", "figures=false", f"hydra.sweep.dir={sweep}",
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        out[launcher] = {job: load_npz(sweep / job / "trajectory.npz") for job in ("0", "1")}
    for job in ("0", "1"):
        for key in ("q", "v", "u", "f_pred", "f_std"):
            assert np.array_equal(out["basic"][job][key], out["joblib"][job][key]), (job, key)
    assert not np.array_equal(out["basic"]["0"]["q"], out["basic"]["1"]["q"])  # seeds differ


@pytest.mark.slow
def test_a_crashing_job_is_recorded_and_the_sweep_goes_on(tmp_path):
    """A prior that raises mid-run (it passes the check before the run, at v = 0) crashes job
    1; job 0 and job 2 still run."""
    sweep = tmp_path / "sweep"
    (tmp_path / "crashing_prior.py").write_text(
        "def once_moving(q, v):\n"
        "    if bool((v != 0).any()):\n"
        "        raise TypeError('the prior fails once the flock moves')\n"
        "    return 0 * q\n"
    )
    crash = "{_target_:crashing_prior.once_moving,_partial_:true}"
    proc = cli(
        tmp_path,
        "-m",
        f"controller.prior=none,{crash},oracle",
        "controller=nominal",
        "compare=[]",  # a prior makes the main controller another law than the nominal preset
        "sim.T=0.2",
        "figures=false",
        f"hydra.sweep.dir={sweep}",
    )  # fmt: skip  (python -m puts the cwd, which holds crashing_prior.py, on sys.path)
    assert proc.returncode == 3, proc.stderr
    assert proc.stderr.strip().splitlines()[-1].endswith("2 ok (crashed: jobs 1)")
    record = json.loads((sweep / "1" / "error.json").read_text())
    assert record["status"] == "crashed" and record["error"].startswith("TypeError")
    assert "Traceback" in (sweep / "1" / "run.log").read_text()
    for job in ("0", "2"):
        assert json.loads((sweep / job / "metrics.json").read_text())["status"] == "ok"
