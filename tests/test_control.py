"""The flocking law, eq. (control-law), against the dense formula of section 2.

u = -k_v (L (x) I_d) v - k_e R(z)^T e(z) - f_hat, with L and R(z) built densely in numpy.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _helpers import BUILTIN_GRAPHS, builtin_graph, load_disturbance
from _reference import PAPER_DISTURBANCES, laplacian_np, rigidity_np

from flockgp.control import FlockingController, closed_loop, from_agent_major, to_agent_major
from flockgp.errors import FlockConfigError
from flockgp.graphs import henneberg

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
    # the loop's entry point, on the stacked agent-major state
    fb = ctrl.feedback(to_agent_major(torch.from_numpy(q), torch.from_numpy(v)))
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
    ctrl.feedback(x)
    np.testing.assert_array_equal(qt.numpy(), q)
    np.testing.assert_array_equal(vt.numpy(), v)
    torch.testing.assert_close(x, x0, rtol=0, atol=0)


def _scenario(name):
    ref, graph, _, _ = PAPER_DISTURBANCES[name]
    return builtin_graph(graph), load_disturbance(name), ref


@pytest.mark.parametrize("name", ["cohesion", "separation", "six", "tetra"])
def test_oracle_subtracts_the_true_force(name, rng):
    fw, dist, ref = _scenario(name)
    dist.bind(fw.n, fw.dim)
    ctrl = FlockingController(graph=fw, disturbance=dist, model="oracle")
    q, v = random_state(rng, fw)
    u = ctrl(torch.from_numpy(q), torch.from_numpy(v)).numpy()
    want = dense_feedback(q, v, fw, 1.0, 2.0e-5) - ref(v)
    np.testing.assert_allclose(u, want, rtol=1e-11, atol=1e-9)


def test_oracle_call_with_an_unbound_disturbance(rng):
    """u(q, v) of the oracle works like f(q, v) does: without an explicit bind() first."""
    fw, dist, ref = _scenario("tetra")
    ctrl = FlockingController(graph=fw, disturbance=dist, model="oracle")
    q, v = random_state(rng, fw)
    u = ctrl(torch.from_numpy(q), torch.from_numpy(v)).numpy()
    np.testing.assert_allclose(u, dense_feedback(q, v, fw, 1.0, 2.0e-5) - ref(v), atol=1e-9)


@pytest.mark.parametrize("model", ["none", "oracle"])
@pytest.mark.parametrize("name", ["cohesion", "alignment", "six", "tetra", "undisturbed"])
def test_closed_loop_vector_field(name, model, rng):
    """x' = [v, u + f]: nominal gives feedback + f, the oracle cancels f exactly."""
    if name == "undisturbed":
        fw, dist, ref = builtin_graph("tetra"), None, None
    else:
        fw, dist, ref = _scenario(name)
        dist.bind(fw.n, fw.dim)
    k_v, k_e = 0.8, 5.0e-5
    ctrl = FlockingController(k_v=k_v, k_e=k_e, graph=fw, disturbance=dist, model=model)
    q, v = random_state(rng, fw)
    field = closed_loop(ctrl, dist)
    x = to_agent_major(torch.from_numpy(q), torch.from_numpy(v))
    dq, dv = from_agent_major(field(0.0, x, None))
    want = dense_feedback(q, v, fw, k_v, k_e)
    if ref is not None and model == "none":
        want = want + ref(v)
    np.testing.assert_array_equal(dq.numpy(), v)
    np.testing.assert_allclose(dv.numpy(), want, rtol=1e-11, atol=1e-9)


def test_float32_controller(rng):
    fw = make_graph("tetra")
    ctrl = FlockingController(graph=fw, dtype=torch.float32)
    q, v = random_state(rng, fw)
    u = ctrl(torch.from_numpy(q).float(), torch.from_numpy(v).float())
    assert u.dtype == torch.float32
    want = dense_feedback(q.astype(np.float32).astype(float), v.astype(np.float32), fw, 1.0, 2e-5)
    np.testing.assert_allclose(u.numpy(), want, rtol=1e-3, atol=1e-3 * np.abs(want).max())


@pytest.mark.parametrize(
    "kw,key",
    [
        ({"k_v": 0.0}, "controller.k_v"),
        ({"k_v": -1.0}, "controller.k_v"),
        ({"k_e": 0.0}, "controller.k_e"),
        ({"k_e": float("nan")}, "controller.k_e"),
        ({"k_e": "big"}, "controller.k_e"),
        ({"model": "psychic"}, "controller.model"),
        ({"learn": True}, "controller.learn"),
    ],
    ids=["k_v-0", "k_v-neg", "k_e-0", "k_e-nan", "k_e-str", "model", "learn-no-learner"],
)
def test_bad_controller_arguments(kw, key):
    with pytest.raises(FlockConfigError) as info:
        FlockingController(graph=make_graph("triangle"), **kw)
    assert info.value.key == key


def test_controller_names():
    fw = make_graph("triangle")
    assert FlockingController(graph=fw).name == "nominal"
    assert FlockingController(graph=fw, model="oracle").name == "oracle"
    assert FlockingController(graph=fw, name="x").name == "x"
