"""A corpus of bad inputs: each is refused before anything runs, in one line naming its config
key (the CLI prints it and exits 2, see test_cli), and random inputs either run or are refused
cleanly, never with another exception.

A bad input is refused at one of two stages, as the CLI refuses it: Hydra's composition, typed
by the schemas of flockgp/cli/configs.py (an unknown key, a value of the wrong type or outside
an enum; :func:`flockgp.run.composition_error` makes the line), or ``run_variants`` (a
ConfigError: a key added with ``+``, a value out of its range, a graph that is not rigid, ...).
"""

from __future__ import annotations

import math

import _forkcli as forkcli
import pytest
from _helpers import CONF, refusal
from _tiers import quick_sample
from hydra.errors import HydraException
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf.errors import OmegaConfBaseException

from flockgp.run import ConfigError, compose, composition_error, run_variants

HENNEBERG = ["graph=henneberg", "graph.n=5"]
#: the option a key belongs to, where the default config lacks it
NEEDS = {"graph.": HENNEBERG, "gp.model.inducing": ["gp=sgpr"]}
POSITIVE = ["sim.T", "sim.dt", "sim.max_state", "gp.model.noise_std", "gp.schedule.sample_every"]
POSITIVE += ["gp.schedule.update_every", "gp.schedule.refit_growth", "gp.fit.lr"]
POSITIVE += ["gp.model.jitter", "controller.k_v", "controller.k_e", "settle_tol", "graph.scale"]
COUNTS = ["sim.record_every", "sim.batch", "gp.budget", "gp.model.inducing", "gp.fit.iters"]
COUNTS += ["gp.fit.warm_iters", "graph.n", "graph.growth.candidates"]
NONNEGATIVE = ["sim.perturb_q", "sim.perturb_v", "graph.spread", "graph.speed"]
NONNEGATIVE += ["graph.growth.jitter"]
CHOICES = {
    "gp.model": ["vfe", "Exact"],
    "gp.model.inputs": ["acceleration", "q"],
    "gp.fit.optimizer": ["sgd", "adamw"],
    "sim.dtype": ["float16", "int32"],
    "sim.device": ["tpu", "gpu0"],
    "objective": ["speed", "shape_error"],
    "controller.prior": ["psychic", "orcale"],
    "threads": ["many", "0"],
    "figure_format": ["bmp", "jpeg"],
}

SIN = {"fn": "sin", "of": "v_y", "amp": 1.0, "freq": 0.01}


def _term(**kw) -> str:
    """disturbance.agents with one term of agent 1 on x. A literal keys the agents by integers
    (Hydra's override grammar has no quoted dict keys); the presets key them by strings."""
    inner = ",".join(f"{k}:{v}" for k, v in kw.items())
    return f"disturbance.agents={{1:{{x:[{{{inner}}}]}}}}"


X = "disturbance.agents.1.x"
T0 = f"{X}.0"  # the term's path: agent 1, axis x, term 0
DISTURBANCE = [
    (_term(**{**SIN, "amp": "abc"}), f"{T0}.amp"),
    (_term(**{**SIN, "amp": "nan"}), f"{T0}.amp"),
    (_term(**{**SIN, "freq": "nan"}), f"{T0}.freq"),
    (_term(**{**SIN, "freq": "1e400"}), f"{T0}.freq"),  # inf: not finite
    (_term(**SIN, offset="inf"), f"{T0}.offset"),
    (_term(const="inf"), f"{T0}.const"),
    (_term(const="abc"), f"{T0}.const"),
    (_term(drag="abc"), f"{T0}.drag"),
    (_term(**{**SIN, "of": "v_w"}), f"{T0}.of"),
    (_term(**{**SIN, "fn": "tan"}), f"{T0}.fn"),
    (_term(**{**SIN, "of": "v_z"}), f"{T0}.of"),  # a 2D graph has no z
    (_term(fn="sin", of="v_y", amp=1), T0),  # a sinusoid needs its freq
    (_term(**SIN, ampl=3), f"{T0}.ampl"),  # an unknown field
    (_term(const=1, drag=2), f"{T0}.drag"),  # two kinds in one term
    ("disturbance.agents={1:{x:[{const:1},{fn:sin,of:v_x,amp:abc,freq:1}]}}", f"{X}.1.amp"),
    ("disturbance.agents={1:{x:[5]}}", T0),
    ("disturbance.agents={1:{w:[{const:1}]}}", "disturbance.agents.1.w"),
    ("disturbance.agents={1:{z:[{const:1}]}}", "disturbance.agents.1.z"),
    ("disturbance.agents={0:{x:[]}}", "disturbance.agents.0"),
    ("disturbance.agents={9:{x:[]}}", "disturbance.agents.9"),
    ("disturbance.agents={a:{x:[]}}", "disturbance.agents"),
    ("disturbance.agents=[1]", "disturbance.agents"),
]
#: a term of a preset, reached by its path (its kind's fields only; composition refuses others)
PRESET = [
    (["disturbance=alignment", "disturbance.agents.1.x.0.freq=1e400"], f"{T0}.freq"),
    (["disturbance=alignment", "disturbance.agents.1.x.0.amp=abc"], f"{T0}.amp"),
    (["disturbance=alignment", "disturbance.agents.1.x.0.ampl=3"], f"{T0}.ampl"),
    (["disturbance=alignment", "+disturbance.agents.1.x.0.ampl=3"], f"{T0}.ampl"),
    (
        ["disturbance=cohesion", "disturbance.agents.1.y.0.const=inf"],
        "disturbance.agents.1.y.0.const",
    ),
    (["disturbance=cohesion", "+disturbance.agents.1.y.0.drag=1"], "disturbance.agents.1.y.0.drag"),
    (["disturbance=cohesion", "disturbance.agents.2.x.0.amp=1"], "disturbance.agents.2.x.0.amp"),
]
CASES = [pytest.param([f"{k}={v}"], k, id=f"{k}={v}") for k in POSITIVE
         for v in ("0", "-1", "nan", "inf", "abc")]  # fmt: skip
CASES += [pytest.param([f"{k}={v}"], k, id=f"{k}={v}") for k in COUNTS
          for v in ("0", "-3", "2.5", "abc")]  # fmt: skip
CASES += [pytest.param([f"{k}={v}"], k, id=f"{k}={v}") for k in NONNEGATIVE
          for v in ("-1", "nan", "inf", "abc")]  # fmt: skip
CASES += [pytest.param([f"{k}={v}"], k, id=f"{k}={v}") for k, vs in CHOICES.items() for v in vs]
CASES += [
    pytest.param(["graph=triangle", "disturbance=custom", o], k, id=o) for o, k in DISTURBANCE
]
CASES += [pytest.param(["graph=triangle", *o], k, id=" ".join(o)) for o, k in PRESET]
CASES += [
    pytest.param(["graph=custom", *o], k, id=" ".join(o))
    for o, k in [
        (["graph.edges=[[0,1],[1,2],[0,3]]"], "graph.edges"),
        (["graph.edges=[[0,1],[1,1],[0,2]]"], "graph.edges"),
        (["graph.edges=[[0,1],[1,0],[0,2]]"], "graph.edges"),
        (["graph.edges=[[0,1.7],[1,2],[0,2]]"], "graph.edges.0"),  # composition: the row
        (["graph.edges=[[0,1],[1,2]]"], "graph.edges"),
        (["graph.q0=[[0,0],[1,1]]"], "graph.edges"),  # 2 agents: the edges name a third
        (["graph.q0=[[0,0,0],[1,1,1],[2,2,2]]"], "graph.q0"),
        (["graph.v0=[[0,0],[1,1]]"], "graph.v0"),
        (["graph.shape=[[0,0],[100,0],[200,0]]"], "graph.shape"),
        (["graph.distances=[300,300,300]"], "graph.distances"),
        (["graph.shape=null", "graph.distances=[300,0,300]"], "graph.distances"),
        (["graph.shape=null", "graph.distances=[300,x,300]"], "graph.distances.1"),
        (["graph.shape=null"], "graph.distances"),
        (["graph.dim=4"], "graph.dim"),
        (["graph.dim=3"], "graph.q0"),
    ]
]
CASES += [pytest.param(["compare=[bogus]"], "compare", id="compare-bogus"),
          pytest.param(["compare=nominal"], "compare", id="compare-string"),
          pytest.param(["seed=abc"], "seed", id="seed-abc"),
          pytest.param(["seed=1.5"], "seed", id="seed-float"),
          pytest.param(["sim.T=0.3", "sim.dt=0.2"], "sim.T", id="T-not-whole-steps"),
          pytest.param(["sim.T=0.1", "sim.dt=0.2"], "sim.dt", id="dt-longer-than-T"),
          pytest.param(["sim.T=0.1", "sim.dt=0.002"], "gp.schedule.sample_every",
                       id="sampling-not-whole-steps"),  # 0.025 s: 12.5 steps
          pytest.param(["gp.budget=1000000000"], "gp.budget", id="budget-memory"),
          pytest.param(["+gp.budgte=10"], "gp.budgte", id="unknown-key"),
          pytest.param(["gp.budgte=10"], "gp.budgte", id="unknown-key-no-plus"),
          pytest.param(["+sedd=3"], "sedd", id="unknown-top-level-key"),
          pytest.param(["gp=exact", "gp.model.inducing=10"], "gp.model.inducing",
                       id="inducing-of-exact"),
          pytest.param(["graph=henneberg", "graph.jitter=0.1"], "graph.jitter",
                       id="henneberg-old-jitter"),
          pytest.param(["gp.iters=10"], "gp.iters", id="gp-old-iters"),
          pytest.param(["controller.k_v=1e-320"], "controller.k_v", id="k_v-underflow"),
          pytest.param(["controller.name="], "controller.name", id="controller-name-empty"),
          pytest.param(["controller.prior=/no/such/run"], "controller.prior",
                       id="prior-missing-dir"),
          pytest.param(["figures=maybe"], "figures", id="figures-not-bool"),
          pytest.param(["controller=nominal", "sim.T=1000", "sim.record_every=1",
                        "sim.batch=1000"], "sim.record_every", id="recording-memory"),
          pytest.param(["sim.batch=100000000"], "sim.batch", id="batch-memory"),
          pytest.param(["controller=nominal", "sim.batch=100000000"], "sim.batch",
                       id="batch-memory-nominal"),
          pytest.param(["gp.fit.iters=100000000"], "gp.fit.iters", id="fit-iters-beyond-most"),
          pytest.param([f"gp.seed={2**70}"], "gp.seed", id="gp-seed-beyond-int64"),
          pytest.param(["gp.model.noise_std=1e300"], "gp.model.noise_std",
                       id="noise-std-square-overflows"),
          pytest.param([f"bound.seed={2**70}"], "bound.seed", id="bound-seed-beyond-int64"),
          pytest.param(["bound.candidates=10000000"], "bound.candidates",
                       id="bound-candidates-beyond-most"),
          pytest.param(["bound.random_points=10000000"], "bound.random_points",
                       id="bound-random-points-beyond-most"),
          pytest.param([f"bound.ascent_steps={2**70}"], "bound.ascent_steps",
                       id="bound-ascent-steps-beyond-most"),
          pytest.param(["controller=nominal", "compare=[]", "gp.fit.iters=100000000"],
                       "gp.fit.iters", id="fit-iters-beyond-most-unused"),
          pytest.param([f"gp.fit.warm_iters={2**70}"], "gp.fit.warm_iters",
                       id="warm-iters-beyond-most"),
          pytest.param(["graph=custom", "graph.shape=null", "graph.distances=[100,100,1000]"],
                       "graph.distances", id="unrealizable-triangle"),
          pytest.param(["graph=tetra", "graph.shape=null",
                        "graph.distances=[398,200,200,200,200,200]"],
                       "graph.distances", id="unrealizable-tetrahedron"),
          pytest.param(["controller.name=nominal"], "controller.name",
                       id="learning-named-as-the-nominal-preset"),
          pytest.param(["controller=nominal", "controller.learner=${gp}"], "controller.name",
                       id="nominal-preset-given-a-learner"),
          pytest.param(["controller.learner=null"], "compare",
                       id="compare-runs-the-main-law-again"),
          pytest.param(["controller=nominal", "compare=[known,nominal]",
                        "controller.prior=oracle"], "compare",
                       id="nominal-given-the-oracle-prior-is-known"),
          pytest.param(["gp.schedule.first_update=5", "sim.T=0.2"], "gp.schedule.first_update",
                       id="first-switch-after-T"),
          pytest.param(["gp.schedule.sample_every=1", "sim.T=0.2"], "gp.schedule.sample_every",
                       id="one-sample-within-T"),
          pytest.param(["gp/data=window", "gp.data.acquire_until=0", "sim.T=0.2"],
                       "gp.data.acquire_until", id="data-stop-before-second-sample"),
          pytest.param(["verbose=maybe"], "verbose", id="verbose-not-bool"),
          pytest.param(["bound=null"], "bound", id="group-null"),
          pytest.param(["sim=3"], "sim", id="group-number"),
          pytest.param(["gp.model=sgpr"], "gp.model", id="gp-model-old-choice"),
          pytest.param(["gp.data=window"], "gp.data", id="gp-data-string"),
          pytest.param(["gp.model.kernel=matern"], "gp.model.kernel", id="gp-kernel-string"),
          pytest.param(["controller.learner=yes"], "controller.learner",
                       id="learner-string"),
          # useless settings (a learner that never learns, a key no controller reads)
          pytest.param(["gp.budget=1"], "gp.budget", id="budget-1-never-switches"),
          pytest.param(["controller=nominal", "gp.budget=-5"], "gp.budget",
                       id="budget-unused-but-checked"),
          pytest.param(["seed=99999999999999999999"], "seed", id="seed-overflow"),
          pytest.param(["seed=-1"], "seed", id="seed-negative"),
          pytest.param(["controller.name=''"], "controller.name", id="name-empty"),
          pytest.param(["controller.name=../x"], "controller.name", id="name-a-path"),
          # tracebacks before, one line naming the key now
          pytest.param(["kernel=matern", "kernel.nu=2.0"], "kernel.nu", id="matern-nu-2"),
          pytest.param(["kernel=product", "kernel.kernels=[{_target_:flockgp.gp.kernels.rbf}]"],
                       "kernel.kernels.0", id="product-of-a-kernel-not-a-factory"),
          pytest.param(["controller.prior={_target_:torch.kron,_partial_:true}"],
                       "controller.prior", id="prior-of-another-shape"),
          pytest.param(["controller.prior={_target_:torch.dot,_partial_:true}"],
                       "controller.prior", id="prior-that-fails"),
          pytest.param(["controller=nominal",
                        "controller.prior={_target_:torch.dot,_partial_:true}"],
                       "controller.prior", id="prior-that-fails-nominal"),
          pytest.param(["controller.prior={_target_:nosuch.fn}"], "controller.prior._target_",
                       id="prior-unknown-target"),
          pytest.param(["compare=[nominal,nominal]"], "compare", id="compare-twice"),
          pytest.param(["sim.dt=1e-300"], "sim.dt", id="dt-tiny"),
          pytest.param(["sim.T=1e308"], "sim.T", id="T-huge"),
          pytest.param(["sim.device=tpu"], "sim.device", id="device-tpu"),
          pytest.param(["graph=henneberg", "graph.n=5", "graph.seed=-1"], "graph.seed",
                       id="henneberg-seed-negative"),
          pytest.param(["graph=henneberg", "graph.n=5", "graph.scale=1e300"], "graph.scale",
                       id="henneberg-scale-huge"),
          pytest.param(["graph=custom", "graph.shape=[[0,0],[0,0],[1,1]]"], "graph.shape",
                       id="shape-coincident")]  # fmt: skip


def _needs(overrides: list[str], key: str) -> list[str]:
    """The option that holds ``key`` (henneberg for graph keys, sgpr for the inducing count),
    where ``overrides`` choose none."""
    for prefix, needed in NEEDS.items():
        group = needed[0].split("=")[0]
        if key.startswith(prefix) and not any(o.startswith(f"{group}=") for o in overrides):
            return [*needed, *overrides]
    return overrides


def test_the_corpus_is_large():
    assert len(CASES) >= 150


@pytest.mark.parametrize("overrides,key", quick_sample(CASES, 24))
def test_bad_input_is_refused_naming_its_key(overrides, key):
    got = refusal(_needs(overrides, key))
    assert got.key == key, got
    assert got.line.startswith(f"{key}=") and got.lines == 1, got
    assert got.code == 2, got


def _comment(path, key: str) -> str:
    """The comment of a yaml line ``key: ...`` and of the comment lines under it, joined."""
    lines = (CONF / path).read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.strip().startswith(f"{key}:"))
    parts = [lines[at].split("#", 1)[1].strip()]
    for line in lines[at + 1 :]:
        if not line.strip().startswith("#"):
            break
        parts.append(line.strip().lstrip("#").strip())
    return " ".join(parts)


#: ~key of a key that is null in the composed config: the yaml its null is commented in
NULL_KEYS = [
    ([], "gp.fit.lr", "gp/exact.yaml", "lr"),
    (["gp=sgpr"], "gp.fit.lr", "gp/exact.yaml", "lr"),  # sgpr.yaml extends exact.yaml
    (["gp/data=variance"], "gp.data.acquire_until", "gp/data/variance.yaml", "acquire_until"),
    ([], "graph.distances", None, None),  # null in tetra's node, commented nowhere there
]


@pytest.mark.parametrize("extra,key,path,name", NULL_KEYS, ids=[k for _, k, *_ in NULL_KEYS])
def test_deleting_a_null_key_says_it_is_null_and_what_null_stands_for(extra, key, path, name):
    """``~gp.fit.lr``: the key is null in the config, which Hydra reads as absent ("'gp.fit.lr'
    does not exist", untrue); the line says that it is null and what its null stands for, from
    the chosen option's yaml (the defaults, for gp.fit.lr), and what to do."""
    got = refusal([*extra, f"~{key}"])
    assert got.stage == "compose" and got.code == 2 and got.lines == 1, got
    what = f" ({_comment(path, name)})" if path else ""
    assert got.line == (
        f"~{key}: Hydra deletes only a key that holds a value, and {key} is null in this "
        f"config{what}: leave it out, or set {key}=<value>"
    )
    if key == "gp.fit.lr":
        assert "(null: 0.05)" in got.line and "(null: 1, L-BFGS-B's)" in got.line


@pytest.mark.parametrize(
    "args,where",
    [
        (["-m", "gp=exact,sgpr", "~gp.fit.lr"], "every job's config (COMMENT)"),
        (["--multirun", "seed=0,1", "~gp.fit.lr"], "every job's config (COMMENT)"),
        (["gp.fit.lr=null", "~gp.fit.lr"], "this config"),  # its null is the user's, not the yaml's
        (["-m", "gp/data=window,variance", "~gp.data.acquire_until"], None),  # window's is 10
        (["-m", "experiment=ablation_gp", "~gp.fit.lr"], None),  # the preset's own sweep
    ],
    ids=["sweep", "multirun-flag", "set-null", "null-in-one-job", "preset-sweep"],
)
def test_deleting_a_null_key_of_a_sweep_or_set_null_says_where(tmp_path, args, where):
    """The real CLI: under -m the line says the key is null in every job's config, where it
    is (each job composed), with the yaml's comment; a key the command line set null itself
    gets no comment; a key null in some jobs only, null or absent. Exit 2, no sweep dir."""
    key = args[-1][1:]
    got = forkcli.cli(tmp_path, *args, "sim.T=0.05", "figures=false")
    assert got.returncode == 2, got.stderr
    lines = got.stderr.strip().splitlines()
    assert len(lines) == 1, got.stderr
    if where is None:
        said = "null or not in the config"
    else:
        said = "null in " + where.replace("COMMENT", _comment("gp/exact.yaml", "lr"))
    assert lines[0] == (
        f"flockgp: error: ~{key}: Hydra deletes only a key that holds a value, and {key} is "
        f"{said}: leave it out, or set {key}=<value>"
    )
    assert not any(tmp_path.iterdir())


def test_deleting_a_typed_key_names_the_deletion_not_the_value_beside_it():
    """``~sim.T`` beside ``sim.T=0.05`` (refusal's base): the line is the deletion's,
    ``~sim.T: ...``, not ``sim.T='0.05': ...``."""
    got = refusal(["~sim.T"])
    assert got.stage == "compose" and got.code == 2 and got.lines == 1, got
    assert got.line == "~sim.T: SimConf (DictConfig) does not support deletion"


@pytest.mark.parametrize(
    "overrides",
    [["~gp.fit.nope"], ["~sim.nope"], ["~gp.data.acquire_until"], ["~bound.omega", "~bound"]],
    ids=["gp", "sim", "other-option", "group-dropped"],
)
def test_deleting_an_absent_key_says_it_is_null_or_absent(overrides):
    """A key of no config, one that only another option of its group has (gp/data=first
    has no acquire_until; window's is 10), or one of a dropped group: null or absent, and
    no option's comment."""
    key = overrides[0][1:]
    got = refusal(overrides)
    assert got.stage == "compose" and got.code == 2 and got.lines == 1, got
    assert got.line == (
        f"~{key}: Hydra deletes only a key that holds a value, and {key} is null or not in the "
        f"config: leave it out, or set {key}=<value>"
    )


#: an unknown option of a group: one line that lists the group's options (exit 1)
GROUP_OPTIONS = [("kernel=foo", "kernel"), ("gp/model=vfe", "gp/model"), ("gp=exactt", "gp"),
                 ("gp/data=fifo", "gp/data"), ("graph=nope", "graph")]  # fmt: skip


@pytest.mark.parametrize("override,group", GROUP_OPTIONS)
def test_an_unknown_group_option_lists_the_options(override, group):
    got = refusal([override])
    assert got.stage == "compose" and got.code == 1, got
    with pytest.raises(HydraException) as info:
        compose([override])
    text, _ = composition_error(info.value)
    head = f"{group}={override.split('=')[1]!r}: not an option of {group}; its options: "
    assert text.startswith(head) and len(text.splitlines()) == 1, text
    listed = set(text.removeprefix(head).split(", "))
    assert listed == {p.stem for p in (CONF / group).glob("*.yaml")}  # options, no schemas


@pytest.mark.parametrize(("plugin", "extra"), [("joblib", "cluster"), ("ray", "ray"),
                                               ("submitit_slurm", "cluster")])  # fmt: skip
def test_a_launcher_without_its_plugin_names_the_extra(plugin, extra):
    """A packaged launcher preset whose Hydra plugin is not installed (Hydra: "Could not
    load") says which extra installs it, in one line."""
    from hydra.errors import MissingConfigException

    exc = MissingConfigException(
        f"In 'hydra/launcher/x': Could not load 'hydra/launcher/{plugin}'.",
        missing_cfg_file=f"hydra/launcher/{plugin}",
    )
    text, code = composition_error(exc)
    assert code == 1 and len(text.splitlines()) == 1, text
    assert text.endswith(f"plugin is not installed: pip install -e '.[{extra}]'"), text


@pytest.mark.parametrize(
    "override", quick_sample(["kernel=foo", "experiment=tetra_units"], 1, single=True)
)
def test_an_unknown_group_option_exits_1_on_the_command_line(override, tmp_path):
    """Through main(): Hydra's MissingConfigException is an OSError too, and must not be read
    as a refused write (exit 4)."""
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "flockgp.run", override, f"hydra.run.dir={tmp_path / 'run'}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    group, name = override.split("=")
    assert proc.returncode == 1, proc.stderr
    err = proc.stderr.strip()
    assert err.startswith(f"flockgp: error: {group}={name!r}: not an option of {group}; its ")
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in proc.stderr and not (tmp_path / "run").exists()


numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.integers(-5, 5),
    st.sampled_from(["abc", "1e3", "-0"]),
)


@pytest.mark.slow  # many CLI runs
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    amp=numbers,
    freq=numbers,
    const=numbers,
    shape=st.lists(
        st.tuples(st.integers(-400, 400), st.integers(-400, 400)), min_size=3, max_size=3
    ),  # fmt: skip
    k_v=numbers,
    dt=st.sampled_from(["1e-3", "2e-3", "0", "-1e-3", "0.05"]),
)
def test_random_inputs_run_or_are_refused_cleanly(amp, freq, const, shape, k_v, dt):
    def val(x):
        return "nan" if isinstance(x, float) and math.isnan(x) else x

    overrides = [
        "graph=custom",
        "controller=nominal",
        "disturbance=custom",
        f"graph.shape=[{','.join(f'[{a},{b}]' for a, b in shape)}]",
        f"disturbance.agents={{1:{{x:[{{fn:sin,of:v_y,amp:{val(amp)},freq:{val(freq)}}}],"
        f"y:[{{const:{val(const)}}}]}}}}",
        f"controller.k_v={val(k_v)}",
        f"sim.dt={dt}",
        "sim.T=0.1",
        "figures=false",
    ]
    try:
        cfg = compose(overrides)
    except (HydraException, OmegaConfBaseException) as exc:  # a value of the wrong type, or
        line, code = composition_error(exc, overrides)  # one Hydra cannot parse: one line
        assert code == 2 and len(line.splitlines()) == 1, line
        return
    try:
        runs = run_variants(cfg)
    except ConfigError as exc:
        assert len(str(exc).splitlines()) == 1, str(exc)
        return
    assert runs["nominal"].metrics["status"] in ("ok", "diverged")
