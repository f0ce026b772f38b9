"""The typed configs (flockgp/cli/configs.py) against the yaml options and the constructors.

- sync: every schema's fields are parameters of its ``_target_``, and every other parameter of
  the target is one the run completes (listed here, :data:`RUNTIME`); every option of every
  group composes to a node typed by its schema;
- typos: a key with a letter dropped, of every field of every typed node (and of every field
  of each disturbance term kind), is refused in one line naming the full key, by composition
  (``gp.scheduel=...``) or, added with ``+``, by ``configs.check_config`` (``+sedd=3``); a
  handful through the real CLI (exit 2, one stderr line, no artifacts).
"""

from __future__ import annotations

import dataclasses
import inspect
import os
from concurrent.futures import ThreadPoolExecutor
from functools import cache

import _forkcli as forkcli
import pytest
from _helpers import CONF, refusal
from _tiers import quick_sample
from hydra.errors import HydraException
from hydra.utils import get_object
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from flockgp.cli import configs
from flockgp.disturbances import TERMS
from flockgp.run import ConfigError, compose, composition_error, run_config

#: groups whose options are config nodes (experiment: presets of other groups' options)
GROUPS = ["graph", "disturbance", "controller", "kernel", "gp", "gp/model", "gp/data", "sim",
          "bound", "viz"]  # fmt: skip

#: the parameters of each target that no config gives: the run completes them
RUNTIME = {
    # make_controller: the run's framework and plant (the learner is the schema's `learner`,
    # built from the gp node and given by make_controller)
    "flockgp.control.FlockingController": {"graph", "disturbance"},
    # a kernel factory: the GP kind gives its batch shape and input count
    **{f"flockgp.gp.kernels.{k}": {"batch_shape", "ard_num_dims"}
       for k in ("rbf", "rq", "matern", "sum_", "product")},  # fmt: skip
    # a GP kind: the learner gives its batch shape (n, B, d), its fit options and seed
    **{t: {"batch_shape", "fit", "seed"}
       for t in ("flockgp.gp.exact.Exact", "flockgp.gp.sparse.SGPR", "flockgp.gp.sparse.SVGP")},
    # a data policy: the learner gives its shapes, budget, dtype and device
    **{f"flockgp.gp.data.{k}": {"batch_shape", "input_dim", "output_dim", "budget", "dtype",
                                "device"} for k in ("OnlineDataset", "Window", "Variance")},
}  # fmt: skip


def options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


@cache
def _composed(override: str | None) -> DictConfig:
    return compose([override] if override else [])


def _select(group: str) -> str:
    """gp/model=sgpr selects gp.model; the config's path of a group."""
    return group.replace("/", ".")


def _typed_nodes(node: DictConfig, path: str):
    """(path, node) of ``node`` and of every typed node below it (dict fields, not lists)."""
    yield path, node
    for key in node:
        child = node._get_node(key)
        if isinstance(child, DictConfig) and not child._is_none() and not child._is_missing():
            if not child._is_interpolation() and dataclasses.is_dataclass(
                OmegaConf.get_type(child)
            ):
                yield from _typed_nodes(child, f"{path}.{key}".lstrip("."))


def _every_option():
    """(override, path, node) for every option of every group (and the default config)."""
    yield None, "", _composed(None)
    for group in GROUPS:
        for option in options(group):
            override = f"{group}={option}"
            yield override, _select(group), OmegaConf.select(_composed(override), _select(group))


# ------------------------------------------------------------------ sync
@pytest.mark.parametrize("group", GROUPS)
def test_every_option_composes_to_a_typed_node(group):
    for option in options(group):
        node = OmegaConf.select(_composed(f"{group}={option}"), _select(group))
        schema = OmegaConf.get_type(node)
        assert dataclasses.is_dataclass(schema), (group, option, schema)
        assert schema is configs.schema_of_target(node._target_), (group, option, schema)
        assert any(schema is s for _, _, s in configs.SCHEMAS), (group, option)
        for path, typed in _typed_nodes(node, _select(group)):  # gp.schedule, graph.growth, ...
            assert OmegaConf.get_type(typed) is configs.schema_of_target(typed._target_), path
    assert OmegaConf.get_type(_composed(None)) is configs.RunConf


def _targets() -> dict[str, type]:
    """Every target the options name, with its schema; and the schemas that fix a target."""
    found = {}
    for _, path, node in _every_option():
        for _, typed in _typed_nodes(node, path):
            if "_target_" in typed:
                found[typed._target_] = OmegaConf.get_type(typed)
    for _, _, schema in configs.SCHEMAS:
        default = {f.name: f.default for f in dataclasses.fields(schema)}.get("_target_")
        if isinstance(default, str) and default != "???":
            found.setdefault(default, schema)
    return found


TARGETS = _targets()


def test_every_target_has_its_schema_and_every_schema_a_target():
    for target, schema in TARGETS.items():
        assert configs.schema_of_target(target) is schema, target
    typed = {id(s) for s in TARGETS.values()}
    for _, name, schema in configs.SCHEMAS:
        assert schema is configs.RunConf or id(schema) in typed, name  # no schema left unused


@pytest.mark.parametrize("target", sorted(TARGETS))
def test_schema_fields_are_the_targets_parameters(target):
    schema = TARGETS[target]
    fields = {f.name for f in dataclasses.fields(schema)} - {"_target_", "_partial_"}
    params = inspect.signature(get_object(target)).parameters
    assert fields <= set(params), f"{schema.__name__} has keys {fields - set(params)} that " \
                                  f"{target} does not take"  # fmt: skip
    completed = RUNTIME.get(target, set())
    assert set(params) - fields == completed, (target, set(params) - fields)
    for name in completed:  # what the run completes has no value in the config
        assert params[name].kind is not inspect.Parameter.VAR_KEYWORD, name
    partial = {f.name: f.default for f in dataclasses.fields(schema)}.get("_partial_", False)
    assert partial is bool(completed), (target, partial)  # a partial, completed at run time


def test_the_top_level_schema_is_config_yaml():
    """RunConf's fields: the groups of conf/config.yaml's defaults list and its own keys."""
    raw = OmegaConf.load(CONF / "config.yaml")
    groups = {k for entry in raw.defaults if isinstance(entry, DictConfig) for k in entry}
    keys = {k for k in raw if k not in ("defaults", "hydra")}
    fields = {f.name for f in dataclasses.fields(configs.RunConf)}
    assert fields == (groups - {"experiment"}) | keys


def test_schemas_are_no_option_of_a_group():
    """The schemas are stored apart (schema/<name>): a group's options are its yaml files, so
    that kernel=glob(*) sweeps the kernels and Hydra's list of options names no schema."""
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="flockgp.conf", version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        for group in GROUPS:
            assert sorted(loader.get_group_options(group)) == options(group), group
        names = sorted(name for _, name, _ in configs.SCHEMAS)
        assert sorted(loader.get_group_options(configs.SCHEMA_GROUP)) == names


# ------------------------------------------------------------------ typos
def _typo(key: str, taken: set[str]) -> str:
    """``key`` with a letter dropped (the first drop that names no other key), or, for a key
    of one letter, the letter doubled."""
    for i in range(len(key) - 1, -1, -1):
        typo = key[:i] + key[i + 1 :]
        if typo and typo not in taken and typo.strip("_"):
            return typo
    return key + key[-1]


def _field_typos():
    """(overrides that hold the node, full key of the field, its typo's full key, the node's
    path) for every field of every typed node, each full key once."""
    seen = set()
    for override, path, node in _every_option():
        for where, typed in _typed_nodes(node, path):
            fields = [f.name for f in dataclasses.fields(OmegaConf.get_type(typed))]
            for name in fields:
                full = f"{where}.{name}".lstrip(".")
                if full in seen:
                    continue
                seen.add(full)
                typo = f"{where}.{_typo(name, set(fields))}".lstrip(".")
                yield [override] if override else [], full, typo, where


FIELDS = list(_field_typos())
FIELD_IDS = [typo for _, _, typo, _ in FIELDS]


def test_every_schema_field_has_a_typo_case():
    """Every field of every schema that types a node is in FIELDS (nested ones included)."""
    typed = {}
    for _, path, node in _every_option():
        for where, t in _typed_nodes(node, path):
            typed.setdefault(OmegaConf.get_type(t), where)
    assert {s for _, _, s in configs.SCHEMAS} <= set(typed) | {configs.RunConf}
    for schema, where in typed.items():
        for f in dataclasses.fields(schema):
            assert f"{where}.{f.name}".lstrip(".") in {full for _, full, _, _ in FIELDS}
    assert len(FIELDS) >= 100


@pytest.mark.parametrize("overrides,full,typo,parent", quick_sample(FIELDS, 12, ids=FIELD_IDS))
def test_a_typo_of_a_key_is_refused_by_composition(overrides, full, typo, parent):
    got = refusal([*overrides, f"{typo}=1"])
    assert got.stage == "compose" and got.code == 2 and got.lines == 1, got
    where = parent or "the config"
    assert got.line.startswith(f"{typo}='1': is not a key of {where}; its keys: "), got
    assert full.rpartition(".")[2] in got.line  # the key meant is among the keys listed


@pytest.mark.parametrize("overrides,full,typo,parent", quick_sample(FIELDS, 12, ids=FIELD_IDS))
def test_a_typo_added_with_plus_is_refused_after_composition(overrides, full, typo, parent):
    """+<typo>: Hydra adds the key; configs.check_config (run_variants) refuses it."""
    got = refusal([*overrides, f"+{typo}=1"])
    assert got.stage == "run" and got.key == typo and got.lines == 1, got
    where = f"of {parent}" if parent else "of the config"
    assert got.line.startswith(f"{typo}=1: is not a key {where}; its keys: "), got
    assert full.rpartition(".")[2] in got.line


def _term(fields: dict) -> str:
    return ",".join(f"{k}:{v}" for k, v in fields.items())


#: a valid term of each kind, by its fields
TERM = {"sinusoid": {"fn": "sin", "of": "v_y", "amp": 2.0, "freq": 0.01, "offset": 1.0},
        "const": {"const": 3.0}, "drag": {"drag": 0.5}}  # fmt: skip
HELP = "a term is {fn: sin|cos, of, amp, freq[, offset]}, {const: c} or {drag: c}"
TERM_TYPOS = [(kind, name, _typo(name, set(TERM[kind])))
              for kind, (required, optional) in TERMS.items()
              for name in sorted(required | optional)]  # fmt: skip


def test_the_term_kinds_are_the_disturbances():
    assert set(TERM) == set(TERMS)
    for kind, (required, optional) in TERMS.items():
        assert set(TERM[kind]) == required | optional


@pytest.mark.parametrize("kind,name,typo", TERM_TYPOS, ids=[f"{k}.{t}" for k, _, t in TERM_TYPOS])
def test_a_typo_of_a_term_field_is_refused_naming_its_path(kind, name, typo):
    """In a literal (the second term of agent 2's y axis), and in a preset's term reached by
    its path (with +: the Disturbance refuses it; without: composition does)."""
    term = {(typo if k == name else k): v for k, v in TERM[kind].items()}
    literal = f"disturbance.agents={{2:{{y:[{{const:1}},{{{_term(term)}}}]}}}}"
    got = refusal(["graph=triangle", "disturbance=custom", "controller=nominal", literal])
    key = f"disturbance.agents.2.y.1.{typo}"
    assert got.stage == "run" and got.key == key and got.lines == 1, got
    assert got.line.startswith(f"{key}=") and "is not a field of a" in got.line, got
    assert HELP in got.line, got
    # cohesion: agent 1's x.0 is a sinusoid with an offset, its y.0 a constant
    if kind == "drag":
        return
    path = "disturbance.agents.1." + ("x.0" if kind == "sinusoid" else "y.0")
    base = ["graph=triangle", "disturbance=cohesion", "controller=nominal"]
    got = refusal([*base, f"+{path}.{typo}=1"])
    assert got.stage == "run" and got.key == f"{path}.{typo}" and got.lines == 1, got
    got = refusal([*base, f"{path}.{typo}=1"])
    assert got.stage == "compose" and got.key == f"{path}.{typo}" and got.lines == 1, got
    assert got.line.startswith(f"{path}.{typo}='1': is not a key of {path}"), got


# ------------------------------------------------------------------ through the CLI
CLI_TYPOS = [
    (["gp.schedule.sample_evry=0.1"], "gp.schedule.sample_evry"),
    (["+sedd=3"], "sedd"),
    (["sed=3"], "sed"),
    (["graph=henneberg", "graph.growth.jiter=0.1"], "graph.growth.jiter"),
    (["gp=sgpr", "gp.model.inducng=5"], "gp.model.inducng"),
    (["+gp.fit.iter=3"], "gp.fit.iter"),
    (["disturbance.agents.1.x.0.fre=0.5"], "disturbance.agents.1.x.0.fre"),
    (["+disturbance.agents.1.x.0.fre=0.5"], "disturbance.agents.1.x.0.fre"),
]


@pytest.fixture(scope="module")
def cli_typos(tmp_path_factory):
    root = tmp_path_factory.mktemp("typos")

    def go(i):
        tmp = root / str(i)
        tmp.mkdir()
        args = [*CLI_TYPOS[i][0], "sim.T=0.05", f"hydra.run.dir={tmp / 'run'}"]
        return i, (forkcli.cli(tmp, *args, timeout=120), tmp)  # python -m, forked

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(go, range(len(CLI_TYPOS))))


@pytest.mark.slow  # a process each
@pytest.mark.xdist_group("cli_typos")  # on one worker: the fixture runs once
@pytest.mark.parametrize("i", range(len(CLI_TYPOS)), ids=[k for _, k in CLI_TYPOS])
def test_a_typo_through_the_cli_is_one_line_exit_2_no_artifacts(cli_typos, i):
    proc, tmp = cli_typos[i]
    key = CLI_TYPOS[i][1]
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith(f"flockgp: error: {key}="), proc.stderr
    assert "is not a key of" in lines[0] or "is not a field of a sinusoid term" in lines[0]
    for artifact in ("metrics.json", "trajectory.npz", ".hydra", "run.log"):
        assert not list(tmp.rglob(artifact)), artifact


def _one_letter_apart(a: str, b: str) -> bool:
    """b is a with one letter dropped, added or changed (edit distance 1)."""
    if len(a) == len(b):
        return sum(x != y for x, y in zip(a, b, strict=True)) == 1
    short, long = sorted((a, b), key=len)
    return len(long) == len(short) + 1 and any(
        long[:i] + long[i + 1 :] == short for i in range(len(long))
    )


def test_the_cli_typos_are_typos_of_real_keys():
    """Each CLI case's key is one letter away from a key of its node in the composed config."""
    for overrides, typo in CLI_TYPOS:
        cfg = compose([o for o in overrides if not o.lstrip("+").startswith(typo)])
        parent, _, leaf = typo.rpartition(".")
        node = OmegaConf.select(cfg, parent) if parent else cfg
        assert any(_one_letter_apart(str(k), leaf) for k in node), typo


# ------------------------------------------------------------------ random values, every field
#: values of every kind a user might type, for any field
VALUES = st.one_of(
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["abc", "''", "null", "true", "[]", "{}", "[1,2]", "{a:1}", "1e400", "-0"]),
    st.sampled_from(["../x", "/tmp", "${oc.env:HOME}", "cuda", "nan", "float16"]),
)
SKIP_FIELDS = ("hydra", "_target_", "_partial_")  # Hydra's own, not flockgp's values


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          database=None)  # fmt: skip
@given(field=st.sampled_from([f for f in FIELDS if not f[1].endswith(SKIP_FIELDS)]), value=VALUES)
def test_any_value_of_any_field_runs_or_is_one_line(tmp_path_factory, field, value):
    """No traceback, whatever the value, and nothing written outside the run dir."""
    overrides, full, _, _ = field
    text = repr(value) if isinstance(value, float) else str(value)
    cwd = tmp_path_factory.mktemp("cwd")
    before = sorted(p.relative_to(cwd) for p in cwd.rglob("*"))  # empty
    args = [*overrides, f"{full}={text}", "sim.T=0.05", "figures=false", "progress=false"]
    here = os.getcwd()
    os.chdir(cwd)
    try:
        try:
            cfg = compose(args)
        except Exception as exc:  # noqa: BLE001 - as main(): whatever composition raises
            line, code = composition_error(exc, args)
            assert code in (1, 2) and (code == 1 or len(line.splitlines()) == 1), line
            return
        try:
            run_config(cfg, cwd / "run")
        except (ConfigError, OmegaConfBaseException, HydraException) as exc:  # as the CLI's app
            assert len(str(exc).strip().splitlines()[:1]) == 1, str(exc)
    finally:
        os.chdir(here)
    after = [p.relative_to(cwd) for p in cwd.rglob("*")]
    assert sorted(p for p in after if p.parts[0] != "run") == before
