"""The flocking law, control law of Theorem 1, eq. (17), against the dense formula of Section 2.

u = -k_v (L (x) I_d) v - k_e R(z)^T e(z) - f_hat, with L and R(z) built densely in numpy, for
the priors f_hat = 0, the oracle (f_hat = f) and a user's callable.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _helpers import BUILTIN_GRAPHS, builtin_graph, load_disturbance
from _reference import PAPER_DISTURBANCES, laplacian_np, rigidity_np

from flockgp.control import FlockingController, closed_loop
from flockgp.disturbances import Disturbance
from flockgp.errors import ParameterError
from flockgp.gp import FitOptions, GPLearner
from flockgp.graphs import henneberg
from flockgp.layout import from_agent_major, to_agent_major
from flockgp.priors import CallablePrior, Oracle

GRAPHS = list(BUILTIN_GRAPHS) + ["hb2d-15", "hb3d-12"]
GAINS = [(1.0, 2.0e-5), (0.7, 3.0e-4), (2.5, 1.0)]


def make_graph(label):
    if label.startswith("hb"):
        return henneberg(int(label.split("-")[1]), int(label[2]), seed=5)
    return builtin_graph(label)


def dense_feedback(q, v, fw, k_v, k_e):
    """-k_v (L (x) I) v - k_e R(z)^T e with dense matrices, per member of the batch."""
    n, d = fw.n, fw.dim
    edges, dist = fw.edges.numpy(), fw.distances.numpy()
    Lbar = np.kron(laplacian_np(edges, n), np.eye(d))
    out = np.empty_like(v)
    for b in range(q.shape[0]):
        R = rigidity_np(q[b], edges)
        z = q[b][edges[:, 0]] - q[b][edges[:, 1]]
        e = (z**2).sum(1) - dist**2
        out[b] = (-k_v * Lbar @ v[b].reshape(-1) - k_e * R.T @ e).reshape(n, d)
    return out


def random_state(rng, fw, B=4):
    """States around the target shape (scale of the paper's scenarios), velocities ~ 20."""
    q = fw.shape.numpy()[None] + rng.normal(0.0, 60.0, (B, fw.n, fw.dim))
    v = rng.normal(0.0, 20.0, (B, fw.n, fw.dim))
    return q, v


@pytest.mark.parametrize("gains", GAINS, ids=["default", "mid", "paper-unit"])
@pytest.mark.parametrize("label", GRAPHS)
def test_feedback_equals_dense_formula(label, gains, rng):
    fw = make_graph(label)
    k_v, k_e = gains
    ctrl = FlockingController(k_v=k_v, k_e=k_e, graph=fw)
    q, v = random_state(rng, fw)
    want = dense_feedback(q, v, fw, k_v, k_e)
    scale = np.abs(want).max()
    u = ctrl(torch.from_numpy(q), torch.from_numpy(v))
    assert u.shape == q.shape
    np.testing.assert_allclose(u.numpy(), want, rtol=1e-11, atol=1e-12 * scale)
    # the loop's entry point, on the stacked agent-major state: without a prior or a learner,
    # u is the feedback alone and there is no compensation and no std
    fb, comp, std = ctrl.act(to_agent_major(torch.from_numpy(q), torch.from_numpy(v)))
    assert comp is None and std is None
    assert fb.shape == (fw.n, q.shape[0], fw.dim)
    fb_q, _ = from_agent_major(torch.stack((fb, fb), 2))
    np.testing.assert_allclose(fb_q.numpy(), want, rtol=1e-11, atol=1e-12 * scale)


@pytest.mark.parametrize("label", GRAPHS)
def test_feedback_conserves_momentum(label, rng):
    """1^T B = 0, so the feedback forces sum to zero over the agents."""
    fw = make_graph(label)
    ctrl = FlockingController(k_v=1.3, k_e=1e-4, graph=fw)
    q, v = random_state(rng, fw, B=3)
    u = ctrl(torch.from_numpy(q), torch.from_numpy(v)).numpy()
    np.testing.assert_allclose(u.sum(1), 0.0, atol=1e-10 * np.abs(u).max())


@pytest.mark.parametrize("label", ["triangle", "tetra"])
def test_zero_at_the_target_with_consensus(label):
    """At the target shape with equal velocities, e = 0 and L v = 0: no feedback."""
    fw = make_graph(label)
    ctrl = FlockingController(graph=fw)
    q = fw.shape.unsqueeze(0) + 17.0
    v = torch.full_like(q, 3.0)
    u = ctrl(q, v)
    assert float(u.abs().max()) < 1e-9


def test_inputs_are_not_modified(rng):
    fw = make_graph("six")
    ctrl = FlockingController(graph=fw)
    q, v = random_state(rng, fw)
    qt, vt = torch.from_numpy(q.copy()), torch.from_numpy(v.copy())
    ctrl(qt, vt)
    x = to_agent_major(qt, vt)
    x0 = x.clone()
    ctrl.act(x)
    np.testing.assert_array_equal(qt.numpy(), q)
    np.testing.assert_array_equal(vt.numpy(), v)
    torch.testing.assert_close(x, x0, rtol=0, atol=0)


def _scenario(name):
    ref, graph, _, _ = PAPER_DISTURBANCES[name]
    return builtin_graph(graph), load_disturbance(name), ref


@pytest.mark.parametrize("name", ["cohesion", "separation", "six", "tetra"])
def test_oracle_subtracts_the_true_force(name, rng):
    fw, dist, ref = _scenario(name)
    assert dist.check(fw.n, fw.dim) is dist
    ctrl = FlockingController(graph=fw, disturbance=dist, prior="oracle")
    assert isinstance(ctrl.prior, Oracle) and ctrl.prior.disturbance is dist
    assert ctrl.learner is None
    q, v = random_state(rng, fw)
    u = ctrl(torch.from_numpy(q), torch.from_numpy(v)).numpy()
    want = dense_feedback(q, v, fw, 1.0, 2.0e-5) - ref(v)
    np.testing.assert_allclose(u, want, rtol=1e-11, atol=1e-9)
    # on the loop's state: the compensation is f itself, and the learning target is f - f = 0
    x = to_agent_major(torch.from_numpy(q), torch.from_numpy(v))
    ua, comp, std = ctrl.act(x)
    assert std is None
    np.testing.assert_allclose(ua.transpose(0, 1).numpy(), want, rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(comp.transpose(0, 1).numpy(), ref(v), rtol=1e-12, atol=1e-10)
    f = dist.from_state(x)
    assert float(ctrl.learning_target(x, f).abs().max()) == 0.0


def test_oracle_call_with_an_unchecked_disturbance(rng):
    """u(q, v) of the oracle works like f(q, v) does: without a check() first (lazy)."""
    fw, dist, ref = _scenario("tetra")
    ctrl = FlockingController(graph=fw, disturbance=dist, prior="oracle")
    q, v = random_state(rng, fw)
    u = ctrl(torch.from_numpy(q), torch.from_numpy(v)).numpy()
    np.testing.assert_allclose(u, dense_feedback(q, v, fw, 1.0, 2.0e-5) - ref(v), atol=1e-9)


@pytest.mark.parametrize("name", ["cohesion", "tetra"])
def test_callable_prior_is_subtracted(name, rng):
    """A callable f_hat(q, v) on batch-major tensors: u = feedback - f_hat, target f - f_hat."""
    fw, dist, ref = _scenario(name)

    def f_hat(q, v):  # half the true force, plus a position-dependent term
        return 0.5 * torch.from_numpy(ref(v.numpy())) + 1e-3 * q

    ctrl = FlockingController(k_v=0.9, k_e=4.0e-5, graph=fw, prior=f_hat)
    assert isinstance(ctrl.prior, CallablePrior) and ctrl.name == "prior"
    q, v = random_state(rng, fw)
    want_hat = 0.5 * ref(v) + 1e-3 * q
    u = ctrl(torch.from_numpy(q), torch.from_numpy(v)).numpy()
    want = dense_feedback(q, v, fw, 0.9, 4.0e-5) - want_hat
    np.testing.assert_allclose(u, want, rtol=1e-11, atol=1e-9)
    x = to_agent_major(torch.from_numpy(q), torch.from_numpy(v))
    f = dist.from_state(x)
    target = ctrl.learning_target(x, f).transpose(0, 1).numpy()
    np.testing.assert_allclose(target, ref(v) - want_hat, rtol=1e-11, atol=1e-9)
    # the vector field: v' = u + f
    dq, dv = from_agent_major(closed_loop(ctrl, dist)(0.0, x, None))
    np.testing.assert_array_equal(dq.numpy(), v)
    np.testing.assert_allclose(dv.numpy(), want + ref(v), rtol=1e-11, atol=1e-9)


def test_callable_prior_of_the_wrong_shape():
    fw = make_graph("triangle")
    ctrl = FlockingController(graph=fw, prior=lambda q, v: q[..., :1])
    q = fw.q0.unsqueeze(0)
    with pytest.raises(ParameterError) as info:
        ctrl(q, torch.zeros_like(q))
    assert info.value.param == "prior"
    assert str(info.value).startswith("prior=")


CLOSED_LOOP = [
    (name, prior)
    for name in ["cohesion", "alignment", "six", "tetra", "undisturbed"]
    for prior in ["none", None, "oracle"]
    if not (name == "undisturbed" and prior == "oracle")  # the oracle needs a disturbance
]


@pytest.mark.parametrize("name,prior", CLOSED_LOOP, ids=[f"{n}-{p}" for n, p in CLOSED_LOOP])
def test_closed_loop_vector_field(name, prior, rng):
    """x' = [v, u + f]: nominal gives feedback + f, the oracle cancels f exactly."""
    if name == "undisturbed":
        fw, dist, ref = builtin_graph("tetra"), None, None
    else:
        fw, dist, ref = _scenario(name)
    k_v, k_e = 0.8, 5.0e-5
    ctrl = FlockingController(k_v=k_v, k_e=k_e, graph=fw, disturbance=dist, prior=prior)
    assert (ctrl.prior is None) == (prior != "oracle")
    q, v = random_state(rng, fw)
    field = closed_loop(ctrl, dist)
    x = to_agent_major(torch.from_numpy(q), torch.from_numpy(v))
    dq, dv = from_agent_major(field(0.0, x, None))
    want = dense_feedback(q, v, fw, k_v, k_e)
    if ref is not None and prior != "oracle":
        want = want + ref(v)
    np.testing.assert_array_equal(dq.numpy(), v)
    np.testing.assert_allclose(dv.numpy(), want, rtol=1e-11, atol=1e-9)


def test_closed_loop_refuses_an_oracle_of_another_disturbance():
    """The plant's disturbance is the oracle's one truth: an equal copy is not it."""
    fw, dist, _ = _scenario("tetra")
    other = load_disturbance("tetra")
    ctrl = FlockingController(graph=fw, disturbance=dist, prior="oracle")
    with pytest.raises(ValueError, match="oracle"):
        closed_loop(ctrl, other)
    with pytest.raises(ValueError, match="oracle"):
        closed_loop(ctrl, None)
    closed_loop(ctrl, dist)  # its own plant is accepted


def test_float32_controller(rng):
    fw = make_graph("tetra")
    ctrl = FlockingController(graph=fw)
    q, v = random_state(rng, fw)
    u = ctrl(torch.from_numpy(q).float(), torch.from_numpy(v).float())
    assert u.dtype == torch.float32
    want = dense_feedback(q.astype(np.float32).astype(float), v.astype(np.float32), fw, 1.0, 2e-5)
    np.testing.assert_allclose(u.numpy(), want, rtol=1e-3, atol=1e-3 * np.abs(want).max())


@pytest.mark.parametrize(
    "kw,param",
    [
        ({"k_v": 0.0}, "k_v"),
        ({"k_v": -1.0}, "k_v"),
        ({"k_e": 0.0}, "k_e"),
        ({"k_e": float("nan")}, "k_e"),
        ({"k_e": "big"}, "k_e"),
        ({"prior": "psychic"}, "prior"),
        ({"prior": 3.0}, "prior"),
        ({"prior": "oracle"}, "prior"),  # the oracle without the plant's disturbance
        ({"k_v": 1e-320}, "k_v"),  # k_e / k_v overflows
        ({"name": ""}, "name"),
        ({"learner": "exact"}, "learner"),
    ],
    ids=[
        "k_v-0",
        "k_v-neg",
        "k_e-0",
        "k_e-nan",
        "k_e-str",
        "prior",
        "prior-num",
        "oracle-no-dist",
        "k_v-tiny",
        "name-empty",
        "learner-str",
    ],  # fmt: skip
)
def test_bad_controller_arguments(kw, param):
    with pytest.raises(ParameterError) as info:
        FlockingController(graph=make_graph("triangle"), **kw)
    assert info.value.param == param
    assert str(info.value).startswith(f"{param}=")


def test_controller_names():
    fw = make_graph("triangle")
    dist = Disturbance({1: {"x": [{"const": 1.0}]}})
    assert FlockingController(graph=fw).name == "nominal"
    assert FlockingController(graph=fw, prior="none").name == "nominal"
    assert (
        FlockingController(graph=fw, prior="oracle", disturbance=dist).name == "known"
    )  # the paper's "known model"
    assert FlockingController(graph=fw, name="x").name == "x"
    learner = GPLearner()
    ctrl = FlockingController(graph=fw, learner=learner)
    assert ctrl.name == "learning" and ctrl.learner is learner and ctrl.prior is None


def _numpy_posterior(learner, v):
    """Mean and latent std (n, B, d) of the learner's RBF GPs at velocity inputs v (n, B, d),
    by eq. (9) in numpy from its raw-unit hyperparameters (gp.npz's) and its data."""
    h = {k: t.numpy() for k, t in learner.model.hyperparameters().items()}
    y_loc = learner.model.transform.y.loc.numpy()
    X, Y = learner.data.X.numpy(), learner.data.Y.numpy()
    n, B, d = v.shape
    mean, std = np.zeros((n, B, d)), np.zeros((n, B, d))
    for i in range(n):
        for b in range(B):
            for j in range(d):
                ls, os_, s2 = (
                    h["lengthscale"][i, b, j],
                    h["outputscale"][i, b, j],
                    h["noise"][i, b, j],
                )

                def k(a, c, ls=ls, os_=os_):
                    r = (a[:, None, :] - c[None, :, :]) / ls
                    return os_ * np.exp(-0.5 * (r * r).sum(-1))

                K = k(X[i, b], X[i, b]) + s2 * np.eye(X.shape[-2])
                ks = k(v[i, b][None], X[i, b])[0]
                mean[i, b, j] = y_loc[i, b, j] + ks @ np.linalg.solve(
                    K, Y[i, b, :, j] - y_loc[i, b, j]
                )
                std[i, b, j] = np.sqrt(max(os_ - ks @ np.linalg.solve(K, ks), 0.0))
    return mean, std


@pytest.mark.parametrize("prior", [None, "oracle"])
def test_learner_mean_is_compensated(prior, rng):
    """u = feedback - f_hat - mu, with mu and its std the GP posterior of eq. (9) (numpy, from
    the learner's raw-unit hyperparameters and data)."""
    fw, dist, ref = _scenario("cohesion")
    learner = GPLearner(fit=FitOptions(iters=20)).bind(fw.n, 2, fw.dim)
    g = torch.Generator().manual_seed(1)
    X = 20.0 * torch.randn(fw.n, 2, 12, fw.dim, generator=g, dtype=torch.float64)
    learner.fit_offline(X, 50.0 * torch.sin(0.05 * X))
    ctrl = FlockingController(graph=fw, disturbance=dist, prior=prior, learner=learner)
    assert ctrl.name == "learning"
    q, v = random_state(rng, fw, B=2)
    x = to_agent_major(torch.from_numpy(q), torch.from_numpy(v))
    mu, sd = _numpy_posterior(learner, v.transpose(1, 0, 2))  # velocity inputs, (n, B, d)
    assert float(np.abs(mu).max()) > 1.0  # a non-trivial posterior mean
    u, comp, std = ctrl.act(x, with_std=True)
    f_hat = 0.0 if prior is None else ref(v)
    want_comp = f_hat + mu.transpose(1, 0, 2)
    np.testing.assert_allclose(comp.transpose(0, 1).numpy(), want_comp, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(std.numpy(), sd, rtol=1e-7, atol=1e-9)
    want = dense_feedback(q, v, fw, 1.0, 2.0e-5) - want_comp
    np.testing.assert_allclose(u.transpose(0, 1).numpy(), want, rtol=1e-11, atol=1e-9)
    u2, _, std2 = ctrl.act(x)
    assert std2 is None
    torch.testing.assert_close(u2, u, rtol=1e-13, atol=1e-10)
    ub = ctrl(torch.from_numpy(q), torch.from_numpy(v)).numpy()  # batch-major entry point
    np.testing.assert_allclose(ub, want, rtol=1e-11, atol=1e-9)


def test_the_learner_binds_to_the_controllers_shapes_once():
    """The controller binds its learner to (n, B, d, dtype, device) when it binds (a run's
    start); a second binding to another batch is refused, to the same one is a no-op."""
    fw = make_graph("tetra")
    learner = GPLearner(budget=10)
    ctrl = FlockingController(fw, learner=learner)
    assert not learner.bound
    assert ctrl.bind(3, torch.float32) is ctrl
    assert (learner.n, learner.batch, learner.dim) == (4, 3, 3)
    assert learner.model.dtype == torch.float32 and learner.data.X.dtype == torch.float32
    model = learner.model
    ctrl.bind(3, torch.float32)
    assert learner.model is model  # the same binding: nothing rebuilt
    with pytest.raises(ParameterError, match="bound to batch 3") as info:
        ctrl.bind(2, torch.float32)
    assert info.value.param == "batch"
    with pytest.raises(ParameterError, match="make a new GPLearner") as info:
        learner.bind(4, 2, 3, torch.float32)
    assert info.value.param == "learner"


@pytest.mark.parametrize(
    "q_shape,dtype,why",
    [((2, 4, 2), torch.float64, "shape"), ((4, 3), torch.float64, "shape"),
     ((2, 4, 3), torch.long, "floating")],
    ids=["wrong-d", "2d", "long"],
)  # fmt: skip
def test_bad_states_are_refused_naming_the_argument(q_shape, dtype, why):
    fw = make_graph("tetra")
    ctrl = FlockingController(fw)
    q = torch.zeros(q_shape, dtype=dtype)
    with pytest.raises(ParameterError, match=why) as info:
        ctrl(q, q)
    assert info.value.param == "q"
    with pytest.raises(TypeError, match="q must be a tensor"):
        ctrl([[0.0]], q)
