"""The controller owns u; prior models; the config schema; run-time failures keep artifacts.

u is computed by FlockingController.act alone: the vector field, the recorder and __call__ must
agree on it for every preset of conf/controller/.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from functools import partial
from importlib.resources import files

import numpy as np
import pytest
import torch
from _helpers import refusal

from flockgp.cli.app import build, compared
from flockgp.control import FlockingController, closed_loop
from flockgp.errors import ParameterError
from flockgp.layout import agent_major, from_agent_major, to_agent_major
from flockgp.run import ConfigError, compose, run_variants
from flockgp.simulate import SimConfig, simulate

#: one worker runs the module: its module fixture is made once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("presets")

PRESETS = sorted(p.name[:-5] for p in (files("flockgp.conf") / "controller").iterdir()
                 if p.name.endswith(".yaml"))  # fmt: skip
SHORT = ["sim.T=0.4", "sim.record_every=20", "gp.budget=12", "gp.fit.iters=5"]
SHORT += ["gp.fit.warm_iters=2"]


@pytest.fixture(scope="module")
def preset_runs():
    """Every preset, run on the triangle under the alignment force (batch of 2)."""
    cfg = compose(
        ["graph=triangle", "disturbance=alignment", "sim.batch=2", *SHORT, "controller=nominal"]
        + [f"compare=[{','.join(p for p in PRESETS if p != 'nominal')}]"]
    )
    return run_variants(cfg)


def test_every_preset_ran(preset_runs):
    assert set(preset_runs) == set(PRESETS)
    for name, run in preset_runs.items():
        assert run.controller.name == name and run.result.status == "ok"
    assert preset_runs["learning"].controller.learner is not None


@pytest.mark.parametrize("name", PRESETS)
def test_u_agrees_across_field_call_and_recorder(preset_runs, name):
    """At the final record (after the last data switch, so the posterior is the final one)."""
    run = preset_runs[name]
    res, ctrl = run.result, run.controller
    q, v = res.q[-1], res.v[-1]  # (B, n, d)
    x = to_agent_major(q, v)
    dist = run.controller.prior.disturbance if ctrl.prior is not None else None
    plant = dist if dist is not None else _plant(preset_runs)
    f = plant(q, v)
    with torch.no_grad():
        from_call = ctrl(q, v)
        _, dv = from_agent_major(closed_loop(ctrl, plant)(0.0, x))
    scale = float(res.u[-1].abs().max())
    tol = dict(rtol=1e-12, atol=1e-12 * scale)
    torch.testing.assert_close(from_call, res.u[-1], **tol)
    torch.testing.assert_close(dv - f, res.u[-1], rtol=1e-12, atol=1e-12 * (scale + f.abs().max()))
    comp, _ = ctrl.compensation(x, agent_major(f).contiguous())
    want = torch.zeros_like(res.f_pred[-1]) if comp is None else comp.transpose(0, 1)
    torch.testing.assert_close(res.f_pred[-1], want, **tol)
    if ctrl.prior is None and ctrl.learner is None:  # the nominal law: feedback only
        assert float(res.f_pred.abs().max()) == 0.0


def _plant(runs):
    oracle = runs["known"].controller.prior
    return oracle.disturbance


def test_oracle_is_bound_to_the_plant(preset_runs):
    oracle = preset_runs["known"].controller
    other = type(oracle.prior.disturbance)(oracle.prior.disturbance.spec, name="copy")
    with pytest.raises(ValueError, match="not the plant's"):
        closed_loop(oracle, other)


def _tetra():
    cfg = compose(["graph=tetra"])
    from flockgp.run import build

    return build(cfg)


def test_callable_prior_equal_to_the_force_is_the_oracle():
    """A user's f_hat(q, v) that happens to be f gives the oracle's trajectory."""
    _, graph, dist = _tetra()
    sim = SimConfig(T=0.5, record_every=50, batch=3)
    oracle = FlockingController(graph, prior="oracle", disturbance=dist)  # bound at simulate
    user = FlockingController(graph, prior=lambda q, v: dist(q, v))
    a, b = simulate(graph, oracle, dist, sim), simulate(graph, user, dist, sim)
    torch.testing.assert_close(b.q, a.q, rtol=1e-12, atol=1e-9)
    torch.testing.assert_close(b.f_pred, a.f_true, rtol=1e-12, atol=1e-9)
    assert user.name == "prior" and oracle.name == "known"
    assert user.batch == oracle.batch == 3  # bound to the run's batch


@pytest.mark.parametrize("share", [0.0, 0.5, 1.0])
def test_callable_prior_leaves_the_residual_to_the_gps(share):
    """With f_hat = share * f, the GPs' data are rho = f - f_hat, eq. (8) (noise 1e-6)."""
    from flockgp.gp import GPLearner
    from flockgp.gp.exact import Exact
    from flockgp.gp.fit import FitOptions

    _, graph, dist = _tetra()
    learner = GPLearner(budget=20, model=partial(Exact, noise_std=1e-6), fit=FitOptions(iters=3))
    ctrl = FlockingController(graph, prior=lambda q, v: share * dist(q, v), learner=learner)
    simulate(graph, ctrl, dist, SimConfig(T=0.3, record_every=100))
    X, Y = learner.data.X, learner.data.Y  # (n, 1, m, d): velocity inputs
    q = torch.zeros_like(X)
    f = (
        dist(
            q[:, 0].transpose(0, 1).transpose(0, 1).permute(1, 0, 2, 3).flatten(0, 1),
            X[:, 0].permute(1, 0, 2),
        )
        if False
        else None
    )  # noqa: E501
    v = X[:, 0].transpose(0, 1)  # (m, n, d): the paper's forces depend on v alone
    f = dist(torch.zeros_like(v), v).transpose(0, 1)  # (n, m, d)
    np.testing.assert_allclose(Y[:, 0].numpy(), (1 - share) * f.numpy(), atol=1e-4)


@pytest.mark.parametrize(
    "overrides,key",
    [
        (["gp.model=vfe"], "gp.model"),
        (["gp.model.inputs=acceleration"], "gp.model.inputs"),
        (["gp.fit.optimizer=sgd"], "gp.fit.optimizer"),
        (["gp.budget=many"], "gp.budget"),
        (["sim.dtype=float16"], "sim.dtype"),
        (["sim.batch=abc"], "sim.batch"),
        (["sim.dt=soon"], "sim.dt"),
        (["controller.k_v=0"], "controller.k_v"),
        (["controller.prior=psychic"], "controller.prior"),
        (["seed=abc"], "seed"),
        (["objective=speed"], "objective"),
        (["compare=[bogus]"], "compare"),
        (["compare=nominal"], "compare"),
        (["graph=henneberg", "graph.n=abc"], "graph.n"),
        (["+gp.budgte=10"], "gp.budgte"),
    ],
)
def test_bad_values_name_their_config_key(overrides, key):
    """Refused by composition (the typed schemas) or by run_variants, in one line naming the
    key (tests/cli/test_bad_inputs.py holds the corpus)."""
    got = refusal(overrides, base=("sim.T=0.1", "figures=false"))
    assert got.key == key and got.line.startswith(f"{key}=") and got.code == 2, got


@pytest.mark.slow
def test_forced_cholesky_failure_exits_3_and_keeps_artifacts(tmp_path):
    """A numerical failure is not bad input: exit 3, artifacts, config and the error kept."""
    out = tmp_path / "run"
    script = textwrap.dedent(
        f"""
        import sys, torch
        real = torch.linalg.cholesky_ex
        def failing(a, *args, **kw):
            factor, info = real(a, *args, **kw)
            return factor, torch.ones_like(info)
        torch.linalg.cholesky_ex = failing
        from flockgp.run import main
        sys.argv = ["flockgp", "graph=triangle", "sim.T=0.5", "figures=false",
                    "hydra.run.dir={out}"]
        main()
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == 3, proc.stderr
    assert "Cholesky" in proc.stderr and "Traceback" not in proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "failed" and "Cholesky" in metrics["error"]
    assert metrics["stopped_at"] == pytest.approx(0.05)  # the first data switch
    assert (out / "trajectory.npz").exists() and (out / ".hydra" / "config.yaml").exists()
    assert "Cholesky" in (out / "run.log").read_text()


@pytest.mark.parametrize(
    ("overrides", "top"),
    [(["sim.max_state=100"], 220.0),  # the triangle's q0 entries reach 220
     (["sim.max_state=221", "sim.batch=3", "sim.perturb_q=200"], None)],  # a perturbed member
)  # fmt: skip
def test_a_bound_the_initial_state_exceeds_is_refused_before_the_run(overrides, top):
    """Known before the run (it would stop, diverged, at its first step): bad input, naming
    the key and the initial state's largest entry, from the CLI and from simulate()."""
    from flockgp.simulate import initial_state

    cfg = compose(["graph=triangle", "controller=nominal", *overrides])
    with pytest.raises(ConfigError) as info:
        run_variants(cfg)
    sim, graph, dist = build(cfg)
    want = float(initial_state(graph, sim, 0).abs().amax())
    assert want == top if top is not None else want > 221  # the member beyond it
    assert str(info.value) == (
        f"sim.max_state={sim.max_state}: is below the initial state's largest |q| or |v| entry, "
        f"{want:.4g}: the run would stop, diverged, at its first step"
    )
    ctrl = FlockingController(graph)
    with pytest.raises(ParameterError, match="^max_state="):
        simulate(graph, ctrl, dist, sim)


def test_an_unknown_key_shows_its_value():
    """Added with + (composition lets it through: configs.check_config refuses it), or not
    (composition refuses it): the same line, with the node's keys."""
    with pytest.raises(ConfigError) as info:
        run_variants(compose(["+gp.budgte=10"]))
    assert str(info.value).startswith("gp.budgte=10: is not a key of gp; its keys: ")
    assert "budget" in str(info.value) and "schedule" in str(info.value)
    got = refusal(["gp.budgte=10"])
    assert got.stage == "compose" and got.line.startswith("gp.budgte='10': is not a key of gp")
    assert "budget" in got.line and "schedule" in got.line


@pytest.mark.parametrize(
    ("overrides", "line"),
    [(["~disturbance"], "disturbance=None: a run needs one"),
     (["~gp/data"], "gp/data=None: a run needs one"),
     (["gp=true"], "gp='true': choose one option of the group"),
     (["~threads"], "threads=None: is a key of every run and cannot be dropped"),
     (["~compare=[nominal]"], "compare=None: is a key of every run and cannot be dropped")],
)  # fmt: skip
def test_the_python_run_refuses_a_group_without_an_option_as_the_cli(overrides, line):
    """flockgp.run.run: a group dropped that every run needs, or given no option name, is a
    ConfigError naming the group, before anything is composed or run."""
    from flockgp.run import run

    with pytest.raises(ConfigError) as info:
        run([*overrides, "sim.T=0.05", "figures=false"])
    assert str(info.value).startswith(line), str(info.value)


#: (override, its key, its value as written): overrides that do not compose, among them
#: values holding ": " or "=", and lines of Hydra's that begin with no key
UNCOMPOSED = [
    ("~gp.fit.lr", "gp.fit.lr", None), ("gp.budget=abc", "gp.budget", "abc"),
    ("kernel=foo", "kernel", "foo"), ("sim.nope=1", "sim.nope", "1"),
    ("gp.budget='a: b'", "gp.budget", "'a: b'"), ("gp.budget={a: 1}", "gp.budget", "{a: 1}"),
    ("gp.budget=1,2", "gp.budget", "1,2"), ("gp.budget=range(1,3)", "gp.budget", "range(1,3)"),
    ("gp.budget=a=b", "gp.budget", "a=b"), ("+seed=1", "seed", "1"),
    ("graph@x=tetra", "graph@x", "tetra"),
]  # fmt: skip


@pytest.mark.parametrize("override,key,value", UNCOMPOSED)
def test_the_python_run_refuses_what_does_not_compose_with_the_cli_line(override, key, value):
    """flockgp.run.run: an override that does not compose is a ConfigError whose text is the
    CLI's one line (composition_error), naming its key and its value as written, not Hydra's
    exception."""
    from flockgp.run import composition_error, run

    overrides = [override, "sim.T=0.05", "figures=false"]
    with pytest.raises(ConfigError) as info:
        run(overrides)
    with pytest.raises(Exception) as raw:
        compose(overrides)
    assert str(info.value) == composition_error(raw.value, overrides)[0]
    assert (info.value.key, info.value.value) == (key, value)
    assert len(str(info.value).splitlines()) == 1


@pytest.mark.parametrize("value", ["${nope}", "${sim.nope}"])
def test_the_python_run_refuses_an_interpolation_it_resolves_late(value):
    """An interpolation that composes but does not resolve (``sim.T=${nope}``: resolved as
    the run builds) is a ConfigError with the CLI's line, not OmegaConf's exception."""
    from flockgp.run import run

    with pytest.raises(ConfigError) as info:
        run([f"sim.T={value}", "figures=false"])
    assert str(info.value).startswith(f"sim.T={value!r}: Interpolation key ")
    assert (info.value.key, info.value.value) == ("sim.T", value)


@pytest.mark.parametrize(
    "threads,states,want",
    [("auto", 4, 1), ("auto", 65535, 1), ("auto", 65536, "cores"), (3, 4, 3), (1, 10**6, 1)],
)
def test_thread_policy(threads, states, want):
    import os

    from flockgp.runtime import resolve_threads

    assert resolve_threads(threads, states) == (os.cpu_count() if want == "cores" else want)


@pytest.mark.parametrize("bad", ["many", 0, -2, 1.5, True])
def test_bad_thread_counts_name_the_key(bad):
    with pytest.raises(ConfigError) as info:
        run_variants(compose(["sim.T=0.1", f"threads={str(bad).lower()}"]))
    assert info.value.key == "threads"


def test_thread_count_is_applied_and_recorded():
    before = torch.get_num_threads()
    try:
        runs = run_variants(
            compose(["graph=triangle", "controller=nominal", "threads=2", "sim.T=0.1"])
        )
        assert runs["nominal"].metrics["threads"] == 2 == torch.get_num_threads()
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize(
    ("overrides", "note"),
    [
        (["controller=nominal", "compare=[]", "gp.budget=50", "kernel=matern"],
         "gp.budget=50 kernel=matern: changes no result, as no controller of this run learns "
         "(nominal); it still names the run (its dir, its identity for resume)"),
        (["controller=nominal", "compare=[known]", "gp/data=window"],
         "gp/data=window: changes no result, as no controller of this run learns (nominal, "
         "known); it still names the run (its dir, its identity for resume)"),
        (["controller=nominal", "compare=[learning]", "gp.budget=50"], None),  # one learns
        (["gp.budget=50"], None),  # the default learns
        (["controller=nominal", "compare=[]", "sim.T=2"], None),  # no GP override
    ],
)  # fmt: skip
def test_gp_overrides_without_a_learner_are_said(overrides, note):
    """The GPs and their kernel set on the command line where no controller learns change
    nothing: said, naming them and the controllers that run."""
    from flockgp.cli.app import unused_learner_overrides

    assert unused_learner_overrides(compose(overrides), overrides) == note


def test_bad_gp_input_without_a_learner_is_refused_before_any_note(caplog):
    """The note follows the checks: bad input stays the one line of its refusal."""
    overrides = ["controller=nominal", "compare=[]", "sim.T=0.05", "gp.budget=-5"]
    with caplog.at_level("WARNING", logger="flockgp"), pytest.raises(ConfigError) as err:
        run_variants(compose(overrides), overrides=overrides)
    assert err.value.key == "gp.budget" and "changes no result" not in caplog.text


def test_the_python_run_says_where_gp_overrides_change_nothing(caplog):
    from flockgp.run import run

    overrides = ["controller=nominal", "compare=[]", "sim.T=0.05", "gp.budget=50"]
    with caplog.at_level("WARNING", logger="flockgp"):
        run(overrides)
    assert "gp.budget=50: changes no result, as no controller of this run learns (nominal)" in (
        caplog.text
    )


@pytest.mark.parametrize(("every", "said"), [(1000, True), (200, True), (100, False)])
def test_a_run_of_two_records_is_said(caplog, every, said):
    """200 steps recorded every 200 or more keep the initial and the final state only, which
    the metrics then read: said; every 100 (three records) is not."""
    overrides = ["controller=nominal", "compare=[]", "sim.T=0.2", f"sim.record_every={every}"]
    with caplog.at_level("WARNING", logger="flockgp"):
        run_variants(compose(overrides))
    assert (f"sim.record_every={every} leaves 2 records" in caplog.text) == said


def test_sampling_faster_than_the_step_is_said(caplog):
    with caplog.at_level("WARNING", logger="flockgp"):
        run_variants(compose(["graph=triangle", "sim.T=0.1", "gp.schedule.sample_every=1e-4"]))
    assert "gp.schedule.sample_every=0.0001 is shorter than sim.dt=0.001" in caplog.text


@pytest.mark.parametrize(
    ("overrides", "want"),
    [
        (["controller=learning"], ["nominal"]),  # the default compare
        (["controller=nominal"], []),  # the same law as the main controller: once
        (["controller=known", "compare=[known,nominal]"], ["nominal"]),
        (["controller=known", "controller.name=oracle", "compare=[known]"], ["known"]),
        (["controller.name=nominal", "compare=[nominal]"], []),  # one name, one variant
        (["compare=[]"], []),
    ],
)
def test_a_compare_preset_named_as_the_main_controller_is_left_out(overrides, want):
    assert compared(compose(overrides)) == want


@pytest.mark.parametrize("caller_logs", [False, True])
def test_the_python_run_says_what_it_does_as_the_cli_does(capsys, caller_logs):
    """flockgp.run.run prints the start and end lines on stderr, unless the caller's logging
    handles the flockgp logger."""
    import logging

    from flockgp.run import run

    logger, seen = logging.getLogger("flockgp"), []
    handler = logging.Handler()
    handler.emit = lambda record: seen.append(record.getMessage())
    level = logger.level
    if caller_logs:
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
    try:
        run(["graph=triangle", "sim.T=0.2", "gp.budget=8", "gp.fit.iters=2"])
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    err = capsys.readouterr().err
    if caller_logs:
        assert "flockgp: start:" not in err and any(m.startswith("done in ") for m in seen)
    else:
        lines = [line for line in err.splitlines() if line.startswith("flockgp: ")]
        assert lines[0].startswith("flockgp: start: graph triangle") and "done in" in lines[-1]
    assert not logger.handlers  # nothing left behind


def test_the_python_run_speaks_after_a_plain_basic_config(capsys, monkeypatch):
    """logging.basicConfig() (a root handler at WARNING) shows no INFO line of flockgp's: the run
    still prints its lines."""
    import logging

    from flockgp.run import run

    root = logging.getLogger()
    handler = logging.StreamHandler(sys.stderr)
    monkeypatch.setattr(root, "handlers", [*root.handlers, handler])
    run(["graph=triangle", "sim.T=0.2", "gp.budget=8", "gp.fit.iters=2", "compare=[]"])
    err = capsys.readouterr().err
    assert "flockgp: start: graph triangle" in err and "flockgp: done in" in err
