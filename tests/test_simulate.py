"""The run loop: records, batches, divergence, and convergence of the laws over 20 s.

Convergence runs (T = 20 s, dt = 1e-3, the defaults) are the expensive part of the suite. To
keep them affordable, the scenarios that share a controller and a dimension are simulated in one
call as a disjoint union of their frameworks: the law is edge-local and each force acts on its
own agent, so every copy evolves exactly as it would alone (checked by
``test_disjoint_union_equals_separate_runs``). Each case is still its own parametrized test.
"""

from __future__ import annotations

import functools
import math
import signal
from pathlib import Path

import numpy as np
import pytest
import torch
from _helpers import builtin_graph, disturbance_agents, load_disturbance
from _reference import PAPER_DISTURBANCES, disagreement_np, nominal_accel_np, shape_error_np

from flockgp.control import FlockingController
from flockgp.disturbances import Disturbance
from flockgp.errors import NumericalError, ParameterError
from flockgp.gp import FitOptions, GPLearner
from flockgp.graphs import Framework
from flockgp.metrics import summary
from flockgp.simulate import DType, SimConfig, simulate

K_V, K_E = 1.0, 2.0e-5  # conf/controller/nominal.yaml


def run(fw, dist=None, prior="none", **sim_kw):
    sim_kw.setdefault("record_every", 100)
    ctrl = FlockingController(k_v=K_V, k_e=K_E, graph=fw, disturbance=dist, prior=prior)
    return simulate(fw, ctrl, dist, SimConfig(**sim_kw), progress=False)


# ------------------------------------------------------------------ disjoint unions
def union(parts):
    """One framework (and disturbance) made of the disjoint copies ``parts``.

    parts: list of (graph label, disturbance option or None). Returns (fw, dist, slices).
    """
    edges, dists, q0, v0, shape, agents, slices = [], [], [], [], [], {}, []
    off = 0
    for graph, dist_name in parts:
        fw = builtin_graph(graph)
        edges.append(fw.edges + off)
        dists.append(fw.distances)
        q0.append(fw.q0)
        v0.append(fw.v0)
        shape.append(fw.shape)
        if dist_name is not None:
            for k, spec in disturbance_agents(dist_name).items():
                agents[off + int(k)] = spec
        slices.append((fw, slice(off, off + fw.n)))
        off += fw.n
    cat = torch.cat
    fw = Framework(cat(edges), cat(dists), cat(q0), cat(v0), cat(shape), name="union")
    dist = Disturbance(agents, name="union") if agents else None
    return fw, dist, slices


UNDISTURBED = {2: ["triangle", "six", "henneberg2d"], 3: ["tetra", "henneberg3d"]}
DISTURBED = {
    2: [("triangle", "cohesion"), ("triangle", "alignment"), ("triangle", "alignment200")]
    + [("triangle", "separation"), ("six", "six")],
    3: [("tetra", "tetra")],
}


class Runs:
    """Lazily computed union runs, one per (prior, disturbed, dim)."""

    def __init__(self):
        self.cache = {}

    def get(self, prior: str, disturbed: bool, dim: int):
        key = (prior, disturbed, dim)
        if key not in self.cache:
            parts = DISTURBED[dim] if disturbed else [(g, None) for g in UNDISTURBED[dim]]
            fw, dist, slices = union(parts)
            # the law's slowest shape mode decays at ~0.13-0.45 /s on the built-in graphs
            # (linearised at the target): 60 s covers a fall of 1e4 on each. The nominal law
            # under a disturbance is judged over the default 20 s: later, the alignment set's
            # drift carries the flock to velocities where its force vanishes.
            T = 20.0 if (prior == "none" and disturbed) else 60.0
            res = run(fw, dist, prior, T=T, dt=2e-3, record_every=500)
            self.cache[key] = (res, parts, slices)
        return self.cache[key]

    def case(self, prior, disturbed, dim, index):
        res, parts, slices = self.get(prior, disturbed, dim)
        assert res.status == "ok" and not res.diverged, (res.status, res.error)
        fw, sl = slices[index]
        q = res.q[:, 0, sl].numpy()
        v = res.v[:, 0, sl].numpy()
        e = shape_error_np(q, fw.edges.numpy(), fw.distances.numpy())
        delta = disagreement_np(v)
        assert res.t[-1].item() == pytest.approx(20.0 if (prior == "none" and disturbed) else 60.0)
        return e, delta


@pytest.fixture(scope="module")
def runs():
    return Runs()


def _cases(table, disturbed):
    out = []
    for dim, items in table.items():
        for i, item in enumerate(items):
            label = item if isinstance(item, str) else f"{item[0]}-{item[1]}"
            out.append(pytest.param(dim, i, id=label))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("dim,index", _cases(UNDISTURBED, False))
def test_nominal_converges_without_disturbance(runs, dim, index):
    """|e| and |delta| fall by 1e4 or more (over 60 s, see Runs)."""
    e, delta = runs.case("none", False, dim, index)
    assert e[-1] <= 1e-4 * e[0], f"|e|: {e[0]:.3g} -> {e[-1]:.3g}"
    assert delta[-1] <= 1e-4 * delta[0], f"|delta|: {delta[0]:.3g} -> {delta[-1]:.3g}"


@pytest.mark.slow
@pytest.mark.parametrize("dim,index", _cases(DISTURBED, True))
def test_oracle_converges_under_the_papers_disturbances(runs, dim, index):
    e, delta = runs.case("oracle", True, dim, index)
    assert e[-1] <= 1e-4 * e[0], f"|e|: {e[0]:.3g} -> {e[-1]:.3g}"
    assert delta[-1] <= 1e-4 * delta[0], f"|delta|: {delta[0]:.3g} -> {delta[-1]:.3g}"


@pytest.mark.slow
@pytest.mark.parametrize("dim,index", _cases(DISTURBED, True))
def test_nominal_does_not_converge_under_the_papers_disturbances(runs, dim, index):
    """Without the model, the forces keep the shape error or the disagreement large."""
    e, delta = runs.case("none", True, dim, index)
    assert max(e[-1] / e[0], delta[-1] / delta[0]) > 1e-2, (e[[0, -1]], delta[[0, -1]])
    assert e[-1] > 1e3, e[-1]  # the forces of ~300 deform shapes with d_k^2 ~ 1e5


def test_disjoint_union_equals_separate_runs():
    """The union trick above is exact: each copy equals its own run."""
    parts = [("triangle", "cohesion"), ("six", "six"), ("triangle", None)]
    fw, dist, slices = union(parts)
    res = run(fw, dist, T=0.5, record_every=50)
    for (graph, dname), (_, sl) in zip(parts, slices, strict=True):
        alone = run(
            builtin_graph(graph), load_disturbance(dname) if dname else None, T=0.5, record_every=50
        )
        np.testing.assert_allclose(res.q[:, :, sl].numpy(), alone.q.numpy(), rtol=1e-12)
        np.testing.assert_allclose(res.v[:, :, sl].numpy(), alone.v.numpy(), rtol=1e-10, atol=1e-9)


# ------------------------------------------------------------------ records
@pytest.mark.parametrize("prior", ["none", "oracle"])
@pytest.mark.parametrize("name", ["cohesion", "tetra"])
def test_recorded_signals(name, prior):
    """u, f_true and f_pred at each record equal the law and the force at the recorded state."""
    ref, graph, n, d = PAPER_DISTURBANCES[name]
    fw = builtin_graph(graph)
    res = run(fw, load_disturbance(name), prior, T=0.3, record_every=25, batch=2)
    R = 13
    for key in ("q", "v", "u", "f_true", "f_pred", "f_std"):
        assert getattr(res, key).shape == (R, 2, n, d), key
    assert res.t.shape == (R,)
    q, v = res.q.numpy(), res.v.numpy()
    f = ref(v)
    np.testing.assert_allclose(res.f_true.numpy(), f, rtol=1e-12, atol=1e-9)
    fb = np.stack(
        [
            [
                nominal_accel_np(q[r, b], v[r, b], fw.edges.numpy(), fw.distances.numpy(), K_V, K_E)
                for b in range(2)
            ]
            for r in range(R)
        ]
    )
    if prior == "oracle":
        np.testing.assert_allclose(res.u.numpy(), fb - f, rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(res.f_pred.numpy(), f, rtol=1e-12, atol=1e-9)
    else:
        np.testing.assert_allclose(res.u.numpy(), fb, rtol=1e-10, atol=1e-8)
        assert float(res.f_pred.abs().max()) == 0.0
    assert float(res.f_std.abs().max()) == 0.0
    assert res.controller == ("known" if prior == "oracle" else "nominal")
    assert res.steps == 300 and res.steps_per_s > 0
    assert res.status == "ok" and res.stopped_at is None and res.error is None


def test_undisturbed_run_records_zero_force():
    res = run(builtin_graph("triangle"), None, T=0.05, record_every=10)
    assert float(res.f_true.abs().max()) == 0.0


@pytest.mark.parametrize(
    "T,dt,every,want",
    [(0.1, 1e-3, 10, 11), (0.105, 1e-3, 10, 12), (0.1, 1e-3, 1, 101), (0.1, 1e-3, 100, 2)],
)
def test_record_grid(T, dt, every, want):
    res = run(builtin_graph("triangle"), None, T=T, dt=dt, record_every=every)
    t = res.t.numpy()
    assert len(t) == want == res.q.shape[0]
    steps = round(T / dt)
    grid = [k * dt for k in range(0, steps + 1, every)]
    if steps % every:
        grid.append(steps * dt)
    np.testing.assert_allclose(t, grid, atol=1e-12)
    assert res.steps == steps


def test_batch_members_start_from_seeded_perturbations():
    fw = builtin_graph("tetra")
    res = run(fw, None, T=1e-3, dt=1e-3, record_every=1, batch=400, perturb_q=20, perturb_v=2)
    q0, v0 = res.q[0].numpy(), res.v[0].numpy()
    np.testing.assert_array_equal(q0[0], fw.q0.numpy())
    np.testing.assert_array_equal(v0[0], fw.v0.numpy())
    dq, dv = q0[1:] - fw.q0.numpy(), v0[1:] - fw.v0.numpy()
    assert np.std(dq) == pytest.approx(20.0, rel=0.05)
    assert np.std(dv) == pytest.approx(2.0, rel=0.05)
    assert abs(np.mean(dq)) < 1.0 and abs(np.mean(dv)) < 0.1
    same = run(fw, None, T=1e-3, dt=1e-3, record_every=1, batch=400, perturb_q=20, perturb_v=2)
    np.testing.assert_array_equal(same.q[0].numpy(), q0)
    still = run(fw, None, T=1e-3, dt=1e-3, batch=3, perturb_q=0.0, perturb_v=0.0)
    np.testing.assert_array_equal(still.q[0].numpy(), np.broadcast_to(fw.q0.numpy(), (3, 4, 3)))


def test_batch_members_evolve_like_separate_runs():
    fw = builtin_graph("six")
    dist = load_disturbance("six")
    res = run(fw, dist, T=0.4, record_every=40, batch=3)
    for b in range(3):
        alone_fw = Framework(
            fw.edges, fw.distances, res.q[0, b].clone(), res.v[0, b].clone(), fw.shape
        )
        alone = run(alone_fw, load_disturbance("six"), T=0.4, record_every=40)
        np.testing.assert_allclose(res.q[:, b].numpy(), alone.q[:, 0].numpy(), rtol=1e-12)
        np.testing.assert_allclose(res.v[:, b].numpy(), alone.v[:, 0].numpy(), rtol=1e-9, atol=1e-9)


def test_float32_run_is_close_to_float64():
    fw = builtin_graph("tetra")
    r64 = run(fw, load_disturbance("tetra"), T=0.5, record_every=100)
    r32 = run(fw, load_disturbance("tetra"), T=0.5, record_every=100, dtype="float32")
    assert r32.q.dtype == torch.float32
    assert r32.u.dtype == r32.f_true.dtype == torch.float32
    q64, q32 = r64.q.numpy(), r32.q.numpy().astype(float)
    assert np.linalg.norm(q32 - q64) / np.linalg.norm(q64) < 1e-4


# ------------------------------------------------------------------ divergence
@pytest.mark.parametrize(
    "kw",
    [
        {"gains": (1.0, 1.0), "dt": 0.05, "T": 20.0, "max_state": 1e8},
        {"gains": (K_V, K_E), "dt": 1e-3, "T": 8.0, "max_state": 500.0},
    ],
    ids=["unit-gains-dt0.05", "max_state-500"],
)
def test_divergence_keeps_the_records_before_it(kw):
    fw = builtin_graph("tetra")
    dist = load_disturbance("tetra")
    k_v, k_e = kw["gains"]
    ctrl = FlockingController(k_v=k_v, k_e=k_e, graph=fw, disturbance=dist)
    sim = SimConfig(T=kw["T"], dt=kw["dt"], record_every=10, max_state=kw["max_state"])
    res = simulate(fw, ctrl, dist, sim, progress=False)
    assert res.status == "diverged" and res.diverged
    bound = f"|q| or |v| > max_state={kw['max_state']:g}"
    assert res.error in (bound, "the state is not finite"), res.error
    if kw["max_state"] == 500.0:  # a slow excursion past a small bound, not a blow-up
        assert res.error == bound
    assert res.diverged_at is not None and 0 < res.diverged_at < kw["T"]
    assert res.stopped_at == res.diverged_at
    # the steps taken are those to the stop, not to the last record kept
    assert res.steps == round(res.diverged_at / kw["dt"]) and res.steps_per_s > 0
    t = res.t.numpy()
    R = len(t)
    assert R >= 1 and res.q.shape[0] == R and res.u.shape[0] == R and res.f_true.shape[0] == R
    np.testing.assert_allclose(t, np.arange(R) * 10 * kw["dt"], atol=1e-9)
    assert t[-1] <= res.diverged_at + 1e-12
    for x in (res.q, res.v):
        assert bool(torch.isfinite(x).all())
        assert float(x.abs().max()) <= kw["max_state"]
    # the first record that was dropped is past the bound: the records stop just before it
    assert res.diverged_at - t[-1] <= 10 * kw["dt"] + 1e-9


def test_a_run_stopped_between_records_counts_its_steps_to_the_stop():
    """Records every 1,000 steps, divergence checked every 100: the run stops between records,
    and its steps (and steps/s) are those to the stop, not to the last record (0)."""
    fw = builtin_graph("tetra")
    dist = load_disturbance("tetra")
    ctrl = FlockingController(k_v=1.0, k_e=1.0, graph=fw, disturbance=dist)
    sim = SimConfig(T=20.0, dt=0.05, record_every=1000)
    res = simulate(fw, ctrl, dist, sim, progress=False)
    assert res.status == "diverged" and len(res.t) == 1  # only the initial state recorded
    assert res.steps == round(res.stopped_at / 0.05) >= 100 and res.steps_per_s > 0


class _FailingLearner:
    """A learner whose data switch at ``t_fail`` meets a numerical failure (mu = 0)."""

    sample_every = 0.01

    def __init__(self, n, batch, t_fail):
        self.n, self.batch, self.t_fail, self.samples = n, batch, t_fail, []

    def bind(self, n, batch, dim, dtype=None, device=None):
        assert (n, batch) == (self.n, self.batch)
        return self

    def measure(self, t, x, y):
        self.samples.append(t)
        return True

    def maybe_switch(self, t):
        if t >= self.t_fail - 1e-9:
            raise NumericalError(f"Cholesky failed at t={t:.3f}")
        return False

    def mean(self, x):
        return torch.zeros_like(x[:, :, 1])

    def mean_std(self, x):
        return self.mean(x), self.mean(x)


def test_numerical_failure_stops_the_run_and_keeps_its_records():
    fw = builtin_graph("tetra")
    dist = load_disturbance("tetra")
    learner = _FailingLearner(fw.n, 1, t_fail=0.1)
    ctrl = FlockingController(k_v=K_V, k_e=K_E, graph=fw, disturbance=dist, learner=learner)
    res = simulate(fw, ctrl, dist, SimConfig(T=1.0, record_every=10), progress=False)
    assert res.status == "failed" and not res.diverged and res.diverged_at is None
    assert res.stopped_at == pytest.approx(0.1)
    assert res.error == "Cholesky failed at t=0.100"
    t = res.t.numpy()
    R = len(t)
    assert 10 <= R <= 11 and t[-1] <= res.stopped_at + 1e-12  # every record before it
    np.testing.assert_allclose(t, np.arange(R) * 0.01, atol=1e-12)
    for key in ("q", "v", "u", "f_true", "f_pred", "f_std"):
        assert getattr(res, key).shape == (R, 1, fw.n, fw.dim), key
    np.testing.assert_allclose(learner.samples, np.arange(1, 11) * 0.01, atol=1e-12)
    s = summary(res)
    assert (s["status"], s["error"], s["stopped_at"]) == ("failed", res.error, res.stopped_at)
    assert s["diverged"] is False and s["diverged_at"] is None


# ------------------------------------------------------------------ SimConfig
@pytest.mark.parametrize(
    "kw,param",
    [
        ({"T": 0.0}, "T"),
        ({"T": -1.0}, "T"),
        ({"T": math.inf}, "T"),
        ({"dt": 0.0}, "dt"),
        ({"dt": -1e-3}, "dt"),
        ({"dt": math.nan}, "dt"),
        ({"T": 0.1, "dt": 0.2}, "dt"),
        ({"T": 0.3, "dt": 0.2}, "T"),  # 1.5 steps
        ({"T": 600.0004, "dt": 1e-3}, "T"),  # 0.4 of a step off, at 6e5 steps
        ({"T": 20.00002, "dt": 1e-3}, "T"),  # 0.02 of a step
        ({"record_every": 0}, "record_every"),
        ({"record_every": 2.5}, "record_every"),
        ({"batch": 0}, "batch"),
        ({"perturb_q": -1.0}, "perturb_q"),
        ({"perturb_v": -1.0}, "perturb_v"),
        ({"max_state": 0.0}, "max_state"),
        ({"dtype": "float16"}, "dtype"),
        ({"T": "long"}, "T"),
        ({"compile": "yes"}, "compile"),
        ({"compile": 1}, "compile"),
        ({"record_std": "no"}, "record_std"),
    ],
    ids=lambda x: x if isinstance(x, str) else "-".join(f"{k}={v}" for k, v in x.items()),
)
def test_bad_sim_config(kw, param):
    with pytest.raises(ParameterError) as info:
        SimConfig(**kw)
    assert info.value.param == param
    assert str(info.value).startswith(f"{param}=")


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA present: the device is valid")
def test_cuda_device_without_cuda():
    with pytest.raises(ParameterError) as info:
        SimConfig(device="cuda")
    assert info.value.param == "device"
    assert str(info.value).startswith("device=")


def test_sim_config_steps():
    assert SimConfig().steps == 20000
    assert SimConfig(T=0.3, dt=0.1).steps == 3
    assert SimConfig(T=600.0, dt=1e-3).steps == 600_000  # T / dt's round-off is no step off
    assert SimConfig(T=2e4 * 0.7, dt=0.7).steps == 20_000
    assert SimConfig(batch=4.0).batch == 4


@pytest.mark.parametrize(
    "dtype,want",
    [("float64", torch.float64), ("float32", torch.float32), (DType.float32, torch.float32)],
)
def test_sim_config_dtype(dtype, want):
    sim = SimConfig(dtype=dtype)
    assert isinstance(sim.dtype, DType) and sim.dtype.value == str(want).removeprefix("torch.")
    assert sim.torch_dtype == want


def test_learner_batch_must_match_the_run():
    """The loop refuses a controller whose learner is bound to another batch size."""
    fw = builtin_graph("triangle")
    ctrl = FlockingController(graph=fw, learner=GPLearner()).bind(2)
    with pytest.raises(ParameterError) as info:
        simulate(fw, ctrl, None, SimConfig(T=0.01, batch=3), progress=False)
    assert info.value.param == "batch"


def test_shapes_bind_once_at_the_run():
    """simulate(graph, controller, disturbance, T=..., batch=...) binds the controller and its
    learner to the run's n, B, d, dtype: nothing is passed twice; a SimConfig and its fields
    together are refused, and so is a controller of another framework."""
    fw, dist = builtin_graph("triangle"), load_disturbance("alignment")
    learner = GPLearner(budget=6, fit=FitOptions(iters=3, warm_iters=1))
    ctrl = FlockingController(fw, learner=learner, disturbance=dist)
    res = simulate(fw, ctrl, dist, T=0.2, batch=2, dtype="float32", progress=False)
    assert res.q.shape == (21, 2, fw.n, fw.dim) and res.q.dtype == torch.float32
    assert (learner.n, learner.batch, learner.dim) == (fw.n, 2, fw.dim) and learner.switches
    with pytest.raises(ParameterError, match="not both") as info:
        simulate(fw, ctrl, dist, SimConfig(T=0.2), T=0.1)
    assert info.value.param == "T"
    other = builtin_graph("tetra")
    with pytest.raises(ParameterError, match="another framework") as info:
        simulate(other, FlockingController(fw), None, T=0.01)
    assert info.value.param == "controller"


# ------------------------------------------------------------------ sim.compile
def test_compile_chunk_divides_every_callback_period():
    from flockgp.fused import MAX_CHUNK, SMALL_STATES, chunk_size

    assert chunk_size([10, 10, 0, 0, 0], 4) == 10 == MAX_CHUNK
    assert chunk_size([10, 10, 25, 0, 0], 4) == 5  # a learner sampling every 25 steps
    assert chunk_size([1000, 100, 0, 100, 2000], 4) == 10
    assert chunk_size([7, 7, 0, 0, 0], 4) == 7
    assert chunk_size([10, 10, 0, 33, 0], 4) == 1
    assert chunk_size([10, 10, 0, 0, 0], SMALL_STATES + 1) == 1  # large n*B: a step a call


@pytest.mark.parametrize(
    "compile_, T, states, want",
    [
        ("auto", 20.0, 4, False),  # the default run: a cold compile would not pay
        ("auto", 200.0, 4, True),
        ("auto", 10.0, 4096, True),  # B = 1024 tetrahedra: a step saves far more
        ("auto", 9.999, 4096, False),
        ("auto", 10.0, 4095, False),
        (True, 0.01, 4, True),
        (False, 500.0, 4096, False),
    ],
)
def test_compile_auto_compiles_where_a_cold_compile_pays(compile_, T, states, want):
    from flockgp.fused import AUTO_LARGE_STATES, AUTO_MIN_STEPS, AUTO_MIN_STEPS_LARGE

    assert (AUTO_MIN_STEPS, AUTO_MIN_STEPS_LARGE, AUTO_LARGE_STATES) == (200_000, 10_000, 4096)
    assert SimConfig(T=T, compile=compile_).compiles(states) is want


@pytest.mark.slow  # a torch.compile per case: ~5 s with inductor's cache warm, ~30 s cold
@pytest.mark.parametrize(
    "kind, data, optimizer",
    [
        ("exact", "first", "lbfgs"),
        ("exact", "first", "adam"),
        ("exact", "variance", "lbfgs"),
        ("sgpr", "first", "lbfgs"),
        ("svgp", "window", "lbfgs"),
    ],
)
def test_compiled_learning_gives_the_eager_trajectory(kind, data, optimizer, caplog):
    """A learner's loop compiles once: each data switch gives a posterior of the same padded
    shapes (GPLearner.fix_shapes), which the compiled steps take as inputs, so nothing is
    compiled again; the records are the eager loop's to round-off (float64, B = 2).

    The sparse kinds' fits are L-BFGS's: Adam's first steps are +-lr whatever the gradient's
    size, and while a GP has at most M points its inducing points' gradient is round-off, so
    a round-off difference moves them by lr and the runs differ by that, compiled or not
    (docs/performance.md). The exact GP has no such parameter: under Adam too (the default)
    its runs agree to round-off."""
    from torch._dynamo.utils import counters

    from flockgp.gp import SGPR, SVGP, Exact, Schedule, Variance, Window

    fw, dist = builtin_graph("triangle"), load_disturbance("alignment")
    kinds = {"exact": Exact, "sgpr": functools.partial(SGPR, inducing=5),
             "svgp": functools.partial(SVGP, inducing=5)}  # fmt: skip
    policies = {"first": None, "variance": functools.partial(Variance, threshold=0.5, warmup=3),
                "window": functools.partial(Window, acquire_until=0.3)}  # fmt: skip

    def go(**kw):
        learner = GPLearner(
            budget=8,
            model=kinds[kind],
            data=policies[data],
            schedule=Schedule(sample_every=0.02, update_every=0.04),
            fit=FitOptions(iters=3, warm_iters=1, optimizer=optimizer),
        )
        ctrl = FlockingController(k_v=K_V, k_e=K_E, graph=fw, learner=learner)
        sim = SimConfig(T=0.4, record_every=10, batch=2, **kw)
        return simulate(fw, ctrl, dist, sim, progress=False), learner

    eager, eager_learner = go()
    counters.clear()
    with caplog.at_level("INFO", logger="flockgp.fused"):
        fused, learner = go(compile=True)
    assert "learning: 10 RK4 step(s) per call" in caplog.text
    assert counters["stats"]["unique_graphs"] == 1  # compiled once, for every switch
    assert learner.switches == eager_learner.switches >= 4
    assert learner.model.frozen.mean_weights.shape[-1] == learner.model.point_capacity(8)
    assert fused.status == eager.status == "ok"
    for name in ("q", "v", "u", "f_pred", "f_std"):
        want, got = getattr(eager, name), getattr(fused, name)
        scale = max(1.0, float(want.abs().max()))
        torch.testing.assert_close(got, want, rtol=0, atol=1e-9 * scale, msg=name)


@pytest.mark.parametrize("batch", [1, 3])
def test_record_std_off_keeps_the_trajectory_and_zeros_only_the_std(batch):
    """sim.record_std=false skips the O(m^2) std at the records and nothing else; with it on,
    f_std is the learner's posterior std at the recorded states (rebuilt here from the final
    posterior, which holds from the last data switch on)."""
    fw, dist = builtin_graph("triangle"), load_disturbance("alignment")

    def go(record_std):
        learner = GPLearner(budget=6, fit=FitOptions(iters=3, warm_iters=1))
        ctrl = FlockingController(k_v=K_V, k_e=K_E, graph=fw, learner=learner)
        sim = SimConfig(T=0.3, record_every=10, batch=batch, record_std=record_std)
        return simulate(fw, ctrl, dist, sim, progress=False), learner

    (on, learner), (off, _) = go(True), go(False)
    torch.testing.assert_close(off.q, on.q, rtol=0, atol=0)
    torch.testing.assert_close(off.f_pred, on.f_pred, rtol=0, atol=0)
    assert not off.f_std.any() and on.f_std.any()
    last = learner.switch_times[-1]
    late = on.t > last + 1e-9
    x = torch.stack([on.q[late], on.v[late]], dim=-2)  # (R', B, n, 2, d)
    for r in range(x.shape[0]):
        _, std = learner.mean_std(x[r].transpose(0, 1).contiguous())  # agent-major (n, B, 2, d)
        torch.testing.assert_close(on.f_std[late][r], std.transpose(0, 1), rtol=1e-10, atol=1e-12)


def test_compile_falls_back_to_eager_for_a_field_that_does_not_compile(caplog):
    fw, dist = builtin_graph("triangle"), load_disturbance("alignment")

    def prior(q, v):  # a graph break (as from a C extension's call), which fullgraph refuses
        torch._dynamo.graph_break()
        return torch.zeros_like(v)

    eager = run(fw, dist, prior=prior, T=0.05, record_every=5)
    with caplog.at_level("WARNING", logger="flockgp.fused"):
        fallback = run(fw, dist, prior=prior, T=0.05, record_every=5, compile=True)
    assert "does not compile" in caplog.text and "running eager" in caplog.text
    torch.testing.assert_close(fallback.q, eager.q, rtol=0, atol=0)


@pytest.mark.slow  # one torch.compile: ~10 s with inductor's cache warm, up to a minute cold
def test_compiled_loop_gives_the_eager_trajectory(caplog):
    """sim.compile: 2 steps a call (record_every=2), 31 steps (a single tail step), B = 2: the
    records of the eager loop to 1e-10 of their scale, in float64."""
    fw, dist = builtin_graph("tetra"), load_disturbance("tetra")
    kw = dict(T=0.031, record_every=2, batch=2)
    eager = run(fw, dist, **kw)
    with caplog.at_level("INFO", logger="flockgp.fused"):
        fused = run(fw, dist, **kw, compile=True)
    assert "nominal: 2 RK4 step(s) per call" in caplog.text
    assert fused.status == "ok" and fused.steps == eager.steps == 31
    for name in ("t", "q", "v", "u", "f_true", "f_pred"):
        want, got = getattr(eager, name), getattr(fused, name)
        assert got.shape == want.shape, name
        scale = max(1.0, float(want.abs().max()))
        torch.testing.assert_close(got, want, rtol=0, atol=1e-10 * scale, msg=name)


def test_a_learner_with_an_earlier_runs_data_is_refused():
    """A second simulate() with the same learning controller would continue the first run's
    data silently: it is refused."""
    fw, dist = builtin_graph("triangle"), load_disturbance("alignment")
    ctrl = FlockingController(fw, learner=GPLearner(budget=4, fit=FitOptions(iters=2)))
    simulate(fw, ctrl, dist, T=0.1, progress=False)
    with pytest.raises(ParameterError, match="earlier run") as info:
        simulate(fw, ctrl, dist, T=0.1, progress=False)
    assert info.value.param == "controller"


def test_a_signal_held_between_loops_stops_the_next_loop_at_its_first_step():
    """hold_interrupts: before arm() a signal raises Interrupted at once (nothing to keep);
    after it a first signal outside a loop is held (a compile is skipped); the next loop
    (stop_on_interrupt) takes it and stops after its first step; a second held signal raises
    Interrupted at once; a held signal that no loop took is left for left_signal, once; on
    leaving, the handlers are back, STOP is clear and nothing is held. In a process of its
    own, whose main thread takes the signal."""
    import subprocess
    import sys

    code = f"""
import signal, sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
from _helpers import builtin_graph, load_disturbance
from flockgp.errors import Interrupted
from flockgp.control import FlockingController
from flockgp.monitor import _HELD, hold_interrupts, left_signal, signal_held
from flockgp.runtime import STOP
from flockgp.simulate import SimConfig, simulate
fw, dist = builtin_graph("triangle"), load_disturbance("alignment")
before = signal.getsignal(signal.SIGINT)
with hold_interrupts() as hold:
    try:
        signal.raise_signal(signal.SIGINT)
    except Interrupted as exc:
        assert exc.signum == signal.SIGINT and not _HELD
    else:
        raise AssertionError("held before arm()")
    hold.arm()
    signal.raise_signal(signal.SIGTERM)
    assert _HELD == [signal.SIGTERM] and signal_held() and not STOP.is_set()
    sim = SimConfig(T=0.1, compile=True)  # skipped: the loop stops at once
    res = simulate(fw, FlockingController(fw), dist, sim, progress=False)
    assert not res.compiled, "compiled for a loop that a held signal stops"
    assert res.status == "interrupted" and res.stopped_at == 1e-3, (res.status, res.stopped_at)
    assert res.error == "a SIGTERM" and not _HELD and not STOP.is_set()
    again = simulate(fw, FlockingController(fw), dist, T=0.01, progress=False)
    assert again.status == "ok"  # the held signal was this loop's only
    signal.raise_signal(signal.SIGINT)
    try:
        signal.raise_signal(signal.SIGINT)
    except Interrupted as exc:
        assert exc.signum == signal.SIGINT
    else:
        raise AssertionError("a second signal was held too")
assert not _HELD and not STOP.is_set() and signal.getsignal(signal.SIGINT) is before
assert left_signal() == signal.SIGINT and left_signal() is None  # held, no loop took it
with hold_interrupts():
    pass
assert left_signal() is None
print("held")
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert proc.returncode == 0 and proc.stdout.strip() == "held", proc.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_in_the_loop_sets_stop_and_the_loop_leaves_it_clear(sig):
    """stop_on_interrupt: a first signal marks the monitor and sets runtime.STOP (a fit in
    progress ends there); on leaving, the earlier handlers are back and STOP is clear, so a
    later run in the process fits as usual. In a process of its own, whose main thread takes
    the signal (a test worker's may not)."""
    import subprocess
    import sys

    code = f"""
import signal
from pathlib import Path
from types import SimpleNamespace
from flockgp.monitor import stop_on_interrupt
from flockgp.runtime import STOP
sig = signal.Signals({int(sig)})
before = signal.getsignal(sig)
monitor = SimpleNamespace(interrupted=None)
with stop_on_interrupt(monitor):
    signal.raise_signal(sig)
    assert monitor.interrupted == sig and STOP.is_set(), (monitor.interrupted, STOP.is_set())
assert not STOP.is_set() and signal.getsignal(sig) is before
print("held")
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert proc.returncode == 0 and proc.stdout.strip() == "held", proc.stderr
