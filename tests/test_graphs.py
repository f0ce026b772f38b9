"""Frameworks and rigidity (paper, Section 2) against autograd, dense numpy and PyRigi."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _helpers import BUILTIN_GRAPHS, builtin_graph, graph_values
from _reference import incidence_np, laplacian_np, rigidity_np
from pyrigi import Framework as RFramework
from pyrigi import Graph as RGraph
from scipy.spatial.distance import pdist

from flockgp.control import EdgeOperator
from flockgp.errors import ParameterError
from flockgp.graphs import framework, henneberg
from flockgp.rigidity import (
    DENSE_RANK_MAX_DOF,
    distance_map,
    incidence,
    is_connected,
    laplacian,
    rank_test,
    relative_positions,
    required_rank,
    rigidity_full_rank,
    rigidity_margin,
    rigidity_matrix,
    rigidity_matrix_sparse,
    rigidity_rank,
    squared_distance_error,
    trivial_motions,
    unrealizable_simplex,
)

RFramework.silence_numerical_coord_warns = True

#: Graphs for the algebraic identities: the built-ins and a few Henneberg graphs.
GRAPH_CASES = list(BUILTIN_GRAPHS) + ["hb2d-7", "hb3d-9", "hb2d-40"]


def make_graph(label: str):
    if label.startswith("hb"):
        dim, n = int(label[2]), int(label.split("-")[1])
        return henneberg(n, dim, seed=3)
    return builtin_graph(label)


@pytest.fixture(params=GRAPH_CASES)
def graph(request):
    return make_graph(request.param)


# ------------------------------------------------------------------ algebra of Section 2
def test_rigidity_matrix_is_half_jacobian_of_distance_map(graph, rng):
    """R(z) = 1/2 d ell_G / d q at random configurations (autograd Jacobian)."""
    n, d = graph.n, graph.dim
    for _ in range(3):
        q = torch.from_numpy(rng.normal(0.0, 100.0, (n, d)))
        jac = torch.autograd.functional.jacobian(
            lambda x: distance_map(x.reshape(n, d), graph.edges), q.reshape(-1)
        )
        R = rigidity_matrix(q, graph.edges)
        assert R.shape == (graph.num_edges, n * d)
        torch.testing.assert_close(R, 0.5 * jac, rtol=1e-12, atol=1e-9)


def test_rigidity_matrix_dense_and_batched(graph, rng):
    """R(z) = D(z)^T (B (x) I_d)^T with D = blockdiag(z_k); batched R equals per-member R."""
    n, d, E = graph.n, graph.dim, graph.num_edges
    edges = graph.edges.numpy()
    q = rng.normal(0.0, 100.0, (4, n, d))
    Bbar = np.kron(incidence_np(edges, n), np.eye(d))  # (nd, Ed)
    R = rigidity_matrix(torch.from_numpy(q), graph.edges).numpy()
    assert R.shape == (4, E, n * d)
    for b in range(4):
        z = (Bbar.T @ q[b].reshape(-1)).reshape(E, d)
        D = np.zeros((E * d, E))
        for k in range(E):
            D[k * d : (k + 1) * d, k] = z[k]
        np.testing.assert_allclose(R[b], D.T @ Bbar.T, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(R[b], rigidity_np(q[b], edges), rtol=1e-12, atol=1e-9)


def test_incidence_sign_convention():
    edges = np.array([[0, 1], [2, 1], [3, 0], [1, 3]])
    B = incidence(edges, 4).numpy()
    expected = np.array(
        [
            [1, 0, -1, 0],
            [-1, -1, 0, 1],
            [0, 1, 0, 0],
            [0, 0, 1, -1],
        ],
        dtype=float,
    )
    np.testing.assert_array_equal(B, expected)
    np.testing.assert_array_equal(B.sum(0), np.zeros(4))


def test_incidence_and_laplacian_against_hand_built(graph):
    n, edges = graph.n, graph.edges.numpy()
    np.testing.assert_array_equal(incidence(graph.edges, n).numpy(), incidence_np(edges, n))
    np.testing.assert_array_equal(laplacian(graph.edges, n).numpy(), laplacian_np(edges, n))
    np.testing.assert_array_equal(graph.laplacian().numpy(), laplacian_np(edges, n))
    np.testing.assert_array_equal(graph.incidence().numpy(), incidence_np(edges, n))
    B = incidence(graph.edges, n)
    np.testing.assert_array_equal((B @ B.T).numpy(), laplacian_np(edges, n))  # L = B B^T


def test_relative_positions_and_script_laplacian(graph, rng):
    """z = (B (x) I)^T q, and script-L v = (L (x) I_d) v through the edge operator.

    The edge operator works on agent-major tensors (n, B, d) -> (E, B, d) and back.
    """
    n, d, E = graph.n, graph.dim, graph.num_edges
    edges = graph.edges.numpy()
    Bbar = np.kron(incidence_np(edges, n), np.eye(d))
    Lbar = np.kron(laplacian_np(edges, n), np.eye(d))
    q = rng.normal(0.0, 50.0, (3, n, d))
    v = rng.normal(0.0, 5.0, (3, n, d))
    ops = EdgeOperator(graph.edges, n)
    z = relative_positions(torch.from_numpy(q), graph.edges).numpy()
    v_am = torch.from_numpy(v.transpose(1, 0, 2).copy())  # (n, B, d)
    zv = ops.diff(v_am).numpy().transpose(1, 0, 2)
    Lv = ops.apply(ops.diff(v_am)).numpy().transpose(1, 0, 2)
    for b in range(3):
        np.testing.assert_allclose(z[b].reshape(-1), Bbar.T @ q[b].reshape(-1), rtol=1e-13)
        np.testing.assert_allclose(zv[b].reshape(-1), Bbar.T @ v[b].reshape(-1), rtol=1e-13)
        np.testing.assert_allclose(
            Lv[b].reshape(-1), Lbar @ v[b].reshape(-1), rtol=1e-12, atol=1e-10
        )
    w = rng.normal(size=(3, E, d))
    Bw = ops.apply(torch.from_numpy(w.transpose(1, 0, 2).copy())).numpy().transpose(1, 0, 2)
    for b in range(3):
        np.testing.assert_allclose(Bw[b].reshape(-1), Bbar @ w[b].reshape(-1), atol=1e-12)


def test_squared_distance_error_by_hand(graph, rng):
    q = rng.normal(0.0, 200.0, (2, graph.n, graph.dim))
    e = squared_distance_error(torch.from_numpy(q), graph.edges, graph.distances).numpy()
    dist = graph.distances.numpy()
    for b in range(2):
        for k, (i, j) in enumerate(graph.edges.numpy()):
            want = np.sum((q[b, i] - q[b, j]) ** 2) - dist[k] ** 2
            assert e[b, k] == pytest.approx(want, rel=1e-12, abs=1e-8)


def test_distances_come_from_the_shape(graph):
    """d_k = |shape_i - shape_j| and e = 0 at the target shape."""
    shape = graph.shape.numpy()
    for k, (i, j) in enumerate(graph.edges.numpy()):
        assert float(graph.distances[k]) == pytest.approx(np.linalg.norm(shape[i] - shape[j]))
    e = squared_distance_error(graph.shape, graph.edges, graph.distances)
    assert float(e.abs().max()) < 1e-8 * float(graph.distances.max()) ** 2


@pytest.mark.parametrize(
    "n,dim,want", [(2, 2, 1), (3, 2, 3), (4, 2, 5), (10, 2, 17), (3, 3, 3), (4, 3, 6), (10, 3, 24)]
)
def test_required_rank(n, dim, want):
    assert required_rank(n, dim) == want


@pytest.mark.parametrize("seed", range(6))
def test_is_connected_against_bfs(seed):
    rng = np.random.default_rng(seed)
    n = 9
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    pick = rng.choice(len(pairs), size=7 + seed, replace=False)
    edges = np.array([pairs[p] for p in pick])
    seen, stack = {0}, [0]
    while stack:  # breadth-first search, by hand
        a = stack.pop()
        for i, j in edges:
            for x, y in ((i, j), (j, i)):
                if x == a and y not in seen:
                    seen.add(y)
                    stack.append(y)
    assert is_connected(edges, n) == (len(seen) == n)


# ------------------------------------------------------------------ built-in graphs
def _pyrigi(edges, positions=None, n=None):
    G = RGraph([tuple(map(int, e)) for e in edges])
    if n is not None:
        G.add_nodes_from(range(n))
    if positions is None:
        return G, None
    return G, RFramework(G, {i: list(map(float, p)) for i, p in enumerate(positions)})


@pytest.mark.parametrize("label", ["triangle", "six", "tetra"])
def test_builtin_graphs_rigid_by_pyrigi(label):
    fw = builtin_graph(label)
    G, F = _pyrigi(fw.edges.numpy(), fw.shape.numpy())
    assert G.is_min_rigid(dim=fw.dim)
    assert F.is_inf_rigid(numerical=True)
    assert F.is_min_inf_rigid(numerical=True)
    assert rigidity_rank(fw.shape, fw.edges) == required_rank(fw.n, fw.dim)
    assert fw.num_edges == fw.dim * fw.n - fw.dim * (fw.dim + 1) // 2


def test_builtin_initial_positions_are_the_papers():
    """Section 5 gives the 6-agent and tetrahedron initial positions."""
    six = builtin_graph("six").q0.numpy()
    np.testing.assert_array_equal(
        six, [[450, 200], [510, 100], [590, 300], [450, 0], [250, 650], [265, 400]]
    )
    tetra = builtin_graph("tetra").q0.numpy()
    np.testing.assert_array_equal(tetra, [[100, 0, 0], [0, 0, 200], [0, -300, 0], [100, 0, -300]])
    assert builtin_graph("triangle").n == 3


# ------------------------------------------------------------------ Henneberg graphs
HB_SIZES = [(n, d) for d in (2, 3) for n in (d + 1, 5, 8, 12, 50, 200)]


@pytest.mark.parametrize("n,dim", HB_SIZES, ids=[f"{d}d-n{n}" for n, d in HB_SIZES])
def test_henneberg_counts_and_rank(n, dim, single_thread):
    fw = henneberg(n, dim, seed=n + dim)
    need = dim * n - dim * (dim + 1) // 2
    edges = fw.edges.numpy()
    assert fw.q0.shape == (n, dim) and fw.v0.shape == (n, dim) and fw.shape.shape == (n, dim)
    assert edges.shape == (need, 2)
    assert edges.min() >= 0 and edges.max() < n
    assert len({tuple(sorted(e)) for e in edges.tolist()}) == need  # no duplicates
    assert all(i != j for i, j in edges)
    R = rigidity_np(fw.shape.numpy(), edges)
    assert np.linalg.matrix_rank(R) == need  # full row rank at the target shape
    assert bool(torch.all(fw.distances > 0))


@pytest.mark.parametrize("n,dim", [(n, d) for n, d in HB_SIZES if n <= 12])
@pytest.mark.parametrize("seed", [0, 1])
def test_henneberg_rigid_by_pyrigi(n, dim, seed):
    """PyRigi: the framework at its target shape is minimally infinitesimally rigid, and the
    graph is generically minimally rigid (PyRigi's randomized 3D test is only run on n <= 8,
    it takes tens of seconds beyond)."""
    fw = henneberg(n, dim, seed=seed)
    G, F = _pyrigi(fw.edges.numpy(), fw.shape.numpy())
    assert F.is_inf_rigid(numerical=True)
    assert F.is_min_inf_rigid(numerical=True)
    if dim == 2 or n <= 8:
        assert G.is_min_rigid(dim=dim, algorithm="default" if dim == 2 else "randomized")


@pytest.mark.parametrize(
    "bad,param",
    [
        ({"n": 2, "dim": 2}, "n"),
        ({"n": 3, "dim": 3}, "n"),
        ({"n": 5.5, "dim": 2}, "n"),
        ({"n": 5, "dim": 4}, "dim"),
        ({"n": 5, "dim": 1}, "dim"),
    ],
    ids=["n2-2d", "n3-3d", "n5.5", "dim4", "dim1"],
)
def test_henneberg_bad_arguments(bad, param):
    with pytest.raises(ParameterError) as info:
        henneberg(**bad)
    assert info.value.param == param
    assert str(info.value).startswith(f"{param}=")


# ------------------------------------------------------------------ rank checks and errors
def _framework(**kw):
    # conf/graph/custom.yaml: a 2D triangle given by its target shape; here by distances 300
    base = {**graph_values("custom"), "shape": None, "distances": [300.0] * 3}
    base.update(kw)
    return framework(**base)


def _expect_error(param: str, **kw):
    with pytest.raises(ParameterError) as info:
        _framework(**kw)
    assert info.value.param == param
    assert str(info.value).startswith(param + "=")
    return info.value


def test_custom_default_is_valid():
    fw = _framework()
    assert (fw.n, fw.dim, fw.num_edges) == (3, 2, 3)


def test_four_cycle_is_flexible():
    """A 4-cycle in 2D is flexible: rank 4 < 5, PyRigi agrees, and framework() rejects it."""
    edges = [[0, 1], [1, 2], [2, 3], [3, 0]]
    square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    G, F = _pyrigi(edges, square)
    assert not G.is_rigid(dim=2) and not F.is_inf_rigid(numerical=True)
    assert rigidity_rank(torch.tensor(square, dtype=torch.float64), torch.tensor(edges)) == 4
    assert required_rank(4, 2) == 5
    err = _expect_error("edges", edges=edges, q0=square, distances=None, shape=square)
    assert "minimally rigid" in err.why


def test_collinear_triangle_is_not_infinitesimally_rigid():
    shape = [[0.0, 0.0], [100.0, 0.0], [200.0, 0.0]]
    _, F = _pyrigi([[0, 1], [1, 2], [0, 2]], shape)
    assert not F.is_inf_rigid(numerical=True)
    err = _expect_error("shape", shape=shape, distances=None)
    assert "infinitesimally rigid" in err.why


def test_degenerate_3d_shape_is_not_infinitesimally_rigid():
    """K4 with a planar target shape in 3D: rank 5 < 6."""
    shape = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]
    edges = [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    _, F = _pyrigi(edges, shape)
    assert not F.is_inf_rigid(numerical=True)
    with pytest.raises(ParameterError) as info:
        framework(q0=shape, edges=edges, dim=3, shape=shape)
    assert info.value.param == "shape"
    assert str(info.value).startswith("shape=")


@pytest.mark.parametrize(
    "edges,n",
    [
        ([[0, 1], [1, 2]], 3),  # a path: too few
        ([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], 4),  # K4 in 2D: too many
    ],
    ids=["too-few", "too-many"],
)
def test_wrong_edge_count(edges, n, rng):
    q0 = rng.normal(0, 100, (n, 2)).tolist()
    err = _expect_error("edges", edges=edges, q0=q0, distances=[300.0] * len(edges))
    assert "minimally rigid" in err.why
    G, _ = _pyrigi(edges, n=n)
    assert not G.is_min_rigid(dim=2)


def test_disconnected_graph(rng):
    """K5 minus one edge plus an isolated agent: 9 = 2n-3 edges but not connected."""
    edges = [[i, j] for i in range(5) for j in range(i + 1, 5) if (i, j) != (3, 4)]
    assert len(edges) == 2 * 6 - 3
    q0 = rng.normal(0, 100, (6, 2)).tolist()
    err = _expect_error("edges", edges=edges, q0=q0, distances=[300.0] * 9)
    assert "connected" in err.why


def test_generic_rank_check_without_shape():
    """With distances only, rigidity is tested at a generic q: the 2D triangle passes."""
    fw = _framework(distances=[300.0, 250.0, 200.0])
    assert fw.shape is None
    np.testing.assert_array_equal(fw.distances.numpy(), [300.0, 250.0, 200.0])


@pytest.mark.parametrize(
    "kw,param",
    [
        ({"edges": [[0, 1], [1, 2], [0, 3]]}, "edges"),  # agent 3 does not exist
        ({"edges": [[0, 1], [1, 2], [-1, 2]]}, "edges"),
        ({"edges": [[0, 1], [1, 1], [0, 2]]}, "edges"),  # self-loop
        ({"edges": [[0, 1], [1, 0], [0, 2]]}, "edges"),  # duplicate
        ({"edges": [[0, 1, 2]]}, "edges"),
        ({"edges": [[0, 1.7], [1, 2], [0, 2]]}, "edges"),  # not an agent index
        ({"edges": [[0, "b"], [1, 2], [0, 2]]}, "edges"),
        # dim 2 given, q0 in 3D: named q0 (the message names dim too)
        ({"q0": [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 0.0, 1.0]]}, "q0"),
        ({"dim": 4}, "dim"),
        ({"q0": [[0.0, 0.0], [1.0, 1.0], [2.0]]}, "q0"),  # ragged
        ({"q0": [0.0, 1.0, 2.0]}, "q0"),
        ({"q0": [[0.0, 0.0], [1.0, float("nan")], [2.0, 0.0]]}, "q0"),
        ({"v0": [[0.0, 0.0], [1.0, 1.0]]}, "v0"),
        ({"distances": None, "shape": [[0.0, 0.0], [1.0, 0.0]]}, "shape"),
        ({"distances": [300.0, 0.0, 300.0]}, "distances"),
        ({"distances": [300.0, -5.0, 300.0]}, "distances"),
        ({"distances": [300.0, float("nan"), 300.0]}, "distances"),
        ({"distances": [300.0, 300.0]}, "distances"),
        ({"distances": [300.0, "x", 300.0]}, "distances"),  # not a number
        ({"distances": [300.0, float("inf"), 300.0]}, "distances"),
        ({"distances": None}, "distances"),
        ({"shape": [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]}, "distances"),  # both given
        ({"dim": None, "q0": [[0.0] * 4, [1.0] * 4, [2.0, 0.0, 1.0, 3.0]]}, "dim"),
    ],
    ids=lambda x: x if isinstance(x, str) else "-".join(x),
)
def test_bad_input_names_the_parameter(kw, param):
    _expect_error(param, **kw)


def test_infinite_distance_is_named_in_the_message():
    """The message names the offending value, not an empty list."""
    err = _expect_error("distances", distances=[300.0, float("inf"), 300.0])
    assert "inf" in str(err.value) and "finite" in err.why


def test_zero_length_edge_in_shape_is_rejected():
    """Two agents at the same target point give d_k = 0: the shape is named, not the
    distances the user never set."""
    _expect_error("shape", distances=None, shape=[[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])


# ------------------------------------------------------------------ realizable distances
K4 = [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]


def _heron_16_area_sq(a, b, c):
    """16 A^2 of a triangle with sides a, b, c (Heron's formula): negative where none has them."""
    return (a + b + c) * (-a + b + c) * (a - b + c) * (a + b - c)


def _cayley_menger_288_volume_sq(sides):
    """288 V^2 of a tetrahedron with the K4 sides d_01, d_02, d_03, d_12, d_13, d_23: the
    Cayley-Menger determinant, a 5 x 5 bordered determinant of the squared sides."""
    sq = np.zeros((4, 4))
    for (i, j), x in zip(K4, sides, strict=True):
        sq[i, j] = sq[j, i] = x**2
    cm = np.ones((5, 5))
    cm[0, 0], cm[1:, 1:] = 0.0, sq
    return np.linalg.det(cm)


def test_triangle_sides_realizable_as_heron_says(rng):
    """A 2D triangle's sides are refused exactly where Heron's 16 A^2 is negative."""
    refused = 0
    for _ in range(200):
        sides = rng.uniform(0.2, 2.0, 3)
        area = _heron_16_area_sq(*sides) / sides.max() ** 4
        if abs(area) < 1e-6:
            continue
        got = unrealizable_simplex(np.array([[0, 1], [1, 2], [0, 2]]), sides, 2)
        assert (got == (0, 1, 2)) == (area < 0), sides
        refused += got is not None
    assert 20 < refused < 180  # both outcomes drawn


def test_tetrahedron_sides_realizable_as_cayley_menger_says(rng):
    """A K4's sides are refused exactly where a face breaks Heron or 288 V^2 < 0 (the
    Cayley-Menger determinant): sides near 1, so that most faces are triangles."""
    faces = [(0, 1, 3), (0, 2, 4), (1, 2, 5), (3, 4, 5)]  # side indices of each face
    verdicts = {"face": 0, "volume": 0, "realizable": 0}
    for _ in range(400):
        sides = rng.uniform(0.5, 1.6, 6)
        face = min(_heron_16_area_sq(*sides[list(f)]) for f in faces) / sides.max() ** 4
        volume = _cayley_menger_288_volume_sq(sides) / sides.max() ** 6
        if abs(face) < 1e-6 or abs(volume) < 1e-6:
            continue
        got = unrealizable_simplex(np.array(K4), sides, 3)
        kind = "face" if face < 0 else "volume" if volume < 0 else "realizable"
        assert (got is None) == (kind == "realizable"), (sides, kind, got)
        if kind == "face":
            assert len(got) == 3  # the triangle, found before the tetrahedron
        verdicts[kind] += 1
    assert min(verdicts.values()) > 10, verdicts  # each case drawn


@pytest.mark.parametrize("dim,flat", [(2, 0.0), (3, 0.0), (3, 1e-6)], ids=["2d", "3d", "3d-flat"])
def test_realizable_distances_pass(dim, flat, rng):
    """Sides taken from a configuration pass, a near-flat tetrahedron included."""
    for _ in range(20):
        fw = henneberg(12, dim, seed=int(rng.integers(1000)))
        q = fw.shape.numpy().copy()
        if flat:
            q[:, 2] *= flat  # squash onto a plane: every tetrahedron nearly flat
        e = fw.edges.numpy()
        sides = np.linalg.norm(q[e[:, 0]] - q[e[:, 1]], axis=1)
        assert unrealizable_simplex(e, sides, dim) is None


def test_tetrahedron_no_shape_has_is_refused():
    """K4 with one side 1.99 and five sides 1: every face is a triangle (1.99 < 2), but the
    two faces on the long side are too flat to close around it: 288 V^2 < 0."""
    sides = [1.99, 1.0, 1.0, 1.0, 1.0, 1.0]
    assert _heron_16_area_sq(1.99, 1.0, 1.0) > 0 > _cayley_menger_288_volume_sq(sides)
    q0 = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    with pytest.raises(ParameterError) as info:
        framework(q0=q0, edges=K4, dim=3, distances=sides)
    assert info.value.param == "distances"
    assert "agents 1-2-3-4: no tetrahedron" in str(info.value)
    # a regular tetrahedron's sides pass
    assert framework(q0=q0, edges=K4, dim=3, distances=[1.0] * 6).shape is None


# ------------------------------------------------------------------ the sparse rank test
def _on_base(fw):
    """The shape with its last agent moved onto its base's line (2D) or plane (3D)."""
    q, base = fw.shape.numpy().copy(), fw.edges.numpy()[-fw.dim :, 0]
    q[-1] = q[base].mean(0) + 0.3 * (q[base[0]] - q[base[1]])
    return q


def _swap_edge(fw):
    """The edges with one of the last agent's removed (it hinges) and a redundant one added
    among the others, which span a Henneberg graph of their own: same |E|, rank |E| - 1."""
    n, edges = fw.n, fw.edges.numpy()
    have = {tuple(sorted(e)) for e in edges.tolist()}
    extra = next((i, j) for i in range(n - 1) for j in range(i + 1, n - 1) if (i, j) not in have)
    return np.vstack([edges[:-1], extra])


def rank_case(label: str):
    """(q, edges, rigid) for the rank tests: rigid frameworks, then flexible or degenerate ones."""
    kind, _, rest = label.partition(":")
    if kind in BUILTIN_GRAPHS:
        fw = builtin_graph(kind)
        return fw.shape.numpy(), fw.edges.numpy(), True
    if kind == "collinear-triangle":
        return np.array([[0.0, 0.0], [100.0, 0.0], [200.0, 0.0]]), np.array(TRIANGLE), False
    if kind == "planar-k4":
        return np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]), np.array(K4), False
    dim, n = int(kind[2]), int(kind.split("-")[1])
    fw = henneberg(n, dim, seed=n)
    if rest == "generic":  # a random configuration: generic, so rigid too
        return np.random.default_rng(n).normal(0.0, 100.0, (n, dim)), fw.edges.numpy(), True
    if rest == "on-base":
        return _on_base(fw), fw.edges.numpy(), False
    if rest == "swap":
        return fw.shape.numpy(), _swap_edge(fw), False
    return fw.shape.numpy(), fw.edges.numpy(), True


TRIANGLE = [[0, 1], [1, 2], [0, 2]]
K4 = [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
RANK_CASES = (
    ["triangle", "six", "tetra", "hb2d-3", "hb2d-7", "hb2d-40", "hb3d-4", "hb3d-9", "hb3d-30"]
    + ["hb2d-25:generic", "hb3d-20:generic"]
    + ["collinear-triangle", "planar-k4", "hb2d-12:on-base", "hb2d-40:on-base"]
    + ["hb3d-9:on-base", "hb3d-30:on-base", "hb2d-6:swap", "hb2d-40:swap", "hb3d-8:swap"]
    + ["hb3d-30:swap"]
)


@pytest.mark.parametrize("label", RANK_CASES)
def test_sparse_rank_test_agrees_with_dense_and_pyrigi(label, single_thread):
    """rigidity_full_rank = (torch.linalg.matrix_rank of R(z) = |E|) = PyRigi's numerical
    infinitesimal rigidity, on rigid frameworks and on flexible or degenerate ones."""
    q, edges, rigid = rank_case(label)
    n, d = q.shape
    assert len(edges) == required_rank(n, d)  # every case has the minimally rigid count
    dense = rigidity_rank(torch.from_numpy(q), torch.from_numpy(edges)) == len(edges)
    _, F = _pyrigi(edges, q)
    assert rigidity_full_rank(q, edges) == dense == F.is_inf_rigid(numerical=True) == rigid
    # and by a wide margin either way: ~1e-17 when singular, not near the tolerance
    margin = rigidity_margin(q, edges)
    assert margin > 1e-8 if rigid else margin < 1e-14


@pytest.mark.parametrize("label", ["hb2d-30", "hb3d-20", "hb2d-25:generic", "hb3d-9:on-base"])
def test_sparse_rigidity_matrix_and_trivial_motions(label):
    """The sparse R(z) equals the dense one, and the trivial motions are in its null space."""
    q, edges, _ = rank_case(label)
    R = rigidity_matrix_sparse(q, edges)
    dense = rigidity_matrix(torch.from_numpy(q), torch.from_numpy(edges)).numpy()
    np.testing.assert_array_equal(R.toarray(), dense)
    T = trivial_motions(q)
    assert T.shape == (q.size, q.shape[1] * (q.shape[1] + 1) // 2)
    np.testing.assert_allclose(np.linalg.norm(T, axis=0), 1.0)
    assert np.linalg.matrix_rank(T) == T.shape[1]
    np.testing.assert_allclose(R @ T, 0.0, atol=1e-9 * np.abs(dense).max())


def test_sparse_rank_test_needs_the_minimally_rigid_count():
    q, edges, _ = rank_case("hb2d-7")
    with pytest.raises(ValueError, match="needs"):
        rigidity_margin(q, edges[:-1])


@pytest.mark.parametrize(
    "check_rank,dof,want",
    [
        ("auto", DENSE_RANK_MAX_DOF, "dense"),
        ("auto", DENSE_RANK_MAX_DOF + 1, "sparse"),
        (True, 10, "dense"),
        (True, 30_000, "sparse"),
        ("dense", 30_000, "dense"),
        ("sparse", 10, "sparse"),
        (False, 10, None),
        (None, 30_000, None),
    ],
)
def test_rank_test_choice(check_rank, dof, want):
    assert rank_test(check_rank, dof) == want


def test_bad_check_rank_is_named():
    with pytest.raises(ParameterError) as info:
        henneberg(5, 2, check_rank="maybe")
    assert info.value.param == "check_rank"


HB_LARGE = [(n, d) for d in (2, 3) for n in (d + 1, 12, 200, 800, 3000)]


@pytest.mark.parametrize("n,dim", HB_LARGE, ids=[f"{d}d-n{n}" for n, d in HB_LARGE])
def test_henneberg_spacing_connectivity_and_sparse_rank(n, dim, single_thread):
    """Any size: |E| = dn - d(d+1)/2, connected, agents 0.6 * scale apart at the target shape,
    and full row rank of R(z) by the sparse test (which "auto" runs beyond the dense size)."""
    scale = 300.0
    fw = henneberg(n, dim, seed=n + dim, scale=scale)
    edges, shape = fw.edges.numpy(), fw.shape.numpy()
    assert fw.num_edges == dim * n - dim * (dim + 1) // 2
    assert len({tuple(sorted(e)) for e in edges.tolist()}) == fw.num_edges
    assert is_connected(edges, n)
    assert pdist(shape).min() >= 0.6 * scale * (1 - 1e-12)
    assert rigidity_full_rank(shape, edges)
    assert rank_test("auto", n * dim) == ("sparse" if n * dim > DENSE_RANK_MAX_DOF else "dense")


def test_large_framework_is_checked_by_the_sparse_test(single_thread):
    """Above the dense-test size, framework() runs the sparse test: it passes at the target
    shape and at a generic q, and names the shape where the target shape is degenerate."""
    fw = henneberg(800, 2, seed=0, check_rank=False)
    assert 800 * 2 > DENSE_RANK_MAX_DOF
    lists = {"q0": fw.q0.tolist(), "edges": fw.edges.tolist(), "dim": 2}
    assert framework(**lists, shape=fw.shape.tolist()).num_edges == 1597
    assert framework(**lists, distances=fw.distances.tolist()).shape is None
    with pytest.raises(ParameterError) as info:
        framework(**lists, shape=_on_base(fw).tolist())
    assert info.value.param == "shape" and "rank R(z) < 1597" in info.value.why
