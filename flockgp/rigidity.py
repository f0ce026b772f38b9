"""Rigidity of a framework (G, q), Section 2 of the paper, batched over leading axes.

An edge k is an ordered pair (i, j) of 0-based agent indices with tail i and head j: the
incidence matrix B (n x |E|) has b_ik = +1 and b_jk = -1, and the relative position is
z_k = q_i - q_j = ((B (x) I_d)^T q)_k. States are (..., n, d) and edge quantities (..., E, d)
(batch-major, see :mod:`flockgp.layout`). Dense matrices here are for checks and tests; the
simulation loop never forms them. Large frameworks are checked by a sparse rank test,
:func:`rigidity_full_rank`, on scipy.sparse (scipy comes with gpytorch, a core dependency: its
package metadata requires scipy, so ``import scipy`` works wherever flockgp is installed).
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import torch

from flockgp.errors import ParameterError

__all__ = [
    "distance_map",
    "edge_list",
    "incidence",
    "is_connected",
    "laplacian",
    "rank_shortfall",
    "rank_test",
    "relative_positions",
    "required_rank",
    "rigidity_full_rank",
    "rigidity_margin",
    "rigidity_matrix",
    "rigidity_matrix_sparse",
    "rigidity_rank",
    "squared_distance_error",
    "trivial_motions",
    "unrealizable_simplex",
]

#: Above this many degrees of freedom d*n the rank test is the sparse one, not a dense SVD.
DENSE_RANK_MAX_DOF = 1500


def required_rank(n: int, dim: int) -> int:
    """rank R(z) of an infinitesimally rigid framework: 2n-3 in 2D, 3n-6 in 3D (Section 2).

    Args:
        n: the number of agents.
        dim: d, the space dimension.

    Returns:
        dn - d(d+1)/2, the edge count of a minimally rigid graph; n(n-1)/2 for n <= d (a
        simplex).
    """
    if n <= dim:
        return n * (n - 1) // 2
    return dim * n - dim * (dim + 1) // 2


def incidence(edges: torch.Tensor | np.ndarray, n: int) -> torch.Tensor:
    """Incidence matrix B (n x |E|): +1 at the edge's tail, -1 at its head (Section 2).

    Args:
        edges: (E, 2) ordered pairs (tail, head), 0-based.
        n: the number of agents.

    Returns:
        B (n, E), float64.
    """
    edges = torch.as_tensor(np.asarray(edges), dtype=torch.long)
    B = torch.zeros(n, edges.shape[0], dtype=torch.float64)
    k = torch.arange(edges.shape[0])
    B[edges[:, 0], k] = 1.0
    B[edges[:, 1], k] = -1.0
    return B


def laplacian(edges: torch.Tensor | np.ndarray, n: int) -> torch.Tensor:
    """Graph Laplacian L = B B^T (Section 2).

    Args:
        edges: (E, 2) pairs of 0-based agent indices.
        n: the number of agents.

    Returns:
        L (n, n), float64.
    """
    B = incidence(edges, n)
    return B @ B.T


def relative_positions(q: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """z = (B (x) I_d)^T q: z_k = q_i - q_j for edge k = (i, j).

    Args:
        q: positions (..., n, d), batch-major.
        edges: (E, 2) long tensor of ordered pairs (tail, head).

    Returns:
        z (..., E, d).
    """
    return q[..., edges[:, 0], :] - q[..., edges[:, 1], :]


def distance_map(q: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """The distance map ell_G(q) = (|q_i - q_j|^2)_{(i,j) in E}, eq. (1).

    Args:
        q: positions (..., n, d).
        edges: (E, 2) long tensor of ordered pairs.

    Returns:
        The squared edge lengths (..., E).
    """
    z = relative_positions(q, edges)
    return (z * z).sum(-1)


def squared_distance_error(
    q: torch.Tensor, edges: torch.Tensor, distances: torch.Tensor
) -> torch.Tensor:
    """The squared-distance error e_k = |z_k|^2 - d_k^2, eq. (2).

    Args:
        q: positions (..., n, d).
        edges: (E, 2) long tensor of ordered pairs.
        distances: desired distances d_k (E,).

    Returns:
        e (..., E).
    """
    return distance_map(q, edges) - distances**2


def rigidity_matrix(q: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """The rigidity matrix R(z) = D(z)^T (B (x) I_d) = 1/2 d ell_G / d q, eq. (1).

    Dense: for checks and tests, never used in the simulation loop.

    Args:
        q: positions (..., n, d).
        edges: (E, 2) ordered pairs (a tensor or anything ``torch.as_tensor`` takes).

    Returns:
        R (..., E, n*d), of q's dtype; columns ordered agent-first (agent i's d coordinates
        at i*d .. i*d + d - 1).
    """
    edges = torch.as_tensor(edges, dtype=torch.long, device=q.device)
    n, d = q.shape[-2], q.shape[-1]
    E = edges.shape[0]
    z = relative_positions(q, edges)  # (..., E, d)
    R = q.new_zeros(*q.shape[:-2], E, n, d)
    k = torch.arange(E, device=q.device)
    R[..., k, edges[:, 0], :] = z
    R[..., k, edges[:, 1], :] = -z
    return R.reshape(*q.shape[:-2], E, n * d)


def rigidity_rank(q: torch.Tensor, edges: torch.Tensor) -> int:
    """Numerical rank of R(z) at one configuration, in float64.

    Args:
        q: positions (n, d).
        edges: (E, 2) ordered pairs.

    Returns:
        The rank by ``torch.linalg.matrix_rank`` (its default tolerance).
    """
    R = rigidity_matrix(torch.as_tensor(q, dtype=torch.float64), edges)
    return int(torch.linalg.matrix_rank(R).item())


def rigidity_matrix_sparse(q, edges):
    """R(z) of eq. (1) as a scipy.sparse CSR matrix, |E| x n*d with 2d nonzeros a row.

    Args:
        q: positions (n, d), array-like.
        edges: (E, 2) ordered pairs, array-like.

    Returns:
        R, a ``scipy.sparse.csr_matrix`` of shape (E, n*d), float64, columns as in
        :func:`rigidity_matrix`.
    """
    from scipy import sparse

    q, e = np.asarray(q, dtype=np.float64), np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    (n, d), E = q.shape, len(e)
    z = q[e[:, 0]] - q[e[:, 1]]
    cols = (d * e)[:, :, None] + np.arange(d)  # (E, 2, d): the tail's, then the head's coordinates
    rows = np.repeat(np.arange(E), 2 * d)
    vals = np.stack([z, -z], 1).ravel()
    return sparse.csr_matrix((vals, (rows, cols.ravel())), shape=(E, n * d))


def trivial_motions(q) -> np.ndarray:
    """The trivial infinitesimal motions at q: translations and rotations about the centroid.

    They move every framework on q without changing its edge lengths to first order, so they
    lie in the null space of R(z).

    Args:
        q: positions (n, d), array-like.

    Returns:
        A float64 array (n*d, d(d+1)/2) of unit columns, d translations then d(d-1)/2
        rotations.
    """
    q = np.asarray(q, dtype=np.float64)
    n, d = q.shape
    c = q - q.mean(0)
    cols = [np.zeros((n, d)) for _ in range(d * (d + 1) // 2)]
    for a in range(d):
        cols[a][:, a] = 1.0
    for w, (a, b) in zip(cols[d:], combinations(range(d), 2), strict=True):
        w[:, a], w[:, b] = -c[:, b], c[:, a]
    T = np.stack([w.ravel() for w in cols], 1)
    return T / np.maximum(np.linalg.norm(T, axis=0), np.finfo(np.float64).tiny)


def rigidity_margin(q, edges) -> float:
    """The relative smallest singular value sigma_min(M) / |M|_2 of M = [R(z); P].

    With |E| = dn - d(d+1)/2, M is square, and nonsingular iff rank R(z) = |E|. P pins
    d(d+1)/2 coordinates, picked by a pivoted QR of the trivial motions T so that T's rows
    there form a nonsingular block, at the rms norm of R's rows (sqrt 2 times the rms edge
    length: row k is (z_k^T, -z_k^T)). If rank R = |E|, M x = 0 makes
    x = T c trivial and P x = 0 then gives c = 0; if rank R < |E|, rank M < dn. sigma_min comes
    from Lanczos on (M^T M)^-1 through a sparse LU of M (SuperLU): its floor is eps |M|, as in a
    dense SVD (R R^T would square the condition number). |M|_2 <= sqrt(|M|_1 |M|_inf) is used.

    Args:
        q: positions (n, d), array-like.
        edges: (E, 2) ordered pairs, array-like, with E = dn - d(d+1)/2.

    Returns:
        The margin, an estimate in [0, 1]; 0 where M is exactly singular.

    Raises:
        ValueError: an edge count other than dn - d(d+1)/2.
    """
    from scipy import linalg, sparse
    from scipy.sparse import linalg as sla

    q = np.asarray(q, dtype=np.float64)
    R, T = rigidity_matrix_sparse(q, edges), trivial_motions(q)
    (E, dof), D = R.shape, T.shape[1]
    if E + D != dof:
        raise ValueError(f"{E} edges: the sparse rank test needs |E| = dn - d(d+1)/2 = {dof - D}")
    pins = linalg.qr(T.T, mode="r", pivoting=True)[1][:D]
    pin = np.sqrt(R.multiply(R).sum() / E)  # rms row norm of R: sqrt(2) x rms edge length
    P = sparse.csr_matrix((np.full(D, pin), (np.arange(D), pins)), shape=(D, dof))
    M = sparse.vstack([R, P], format="csc")
    try:
        lu = sla.splu(M)
    except RuntimeError:  # "Factor is exactly singular"
        return 0.0
    inv = sla.LinearOperator(M.shape, lambda x: lu.solve(lu.solve(x, trans="T")), dtype=float)
    v0 = np.random.default_rng(0).normal(size=dof)  # the largest eigenvalue, 1 / sigma_min^2
    mu = sla.eigsh(inv, 1, which="LA", ncv=min(8, dof), tol=1e-3, v0=v0)[0][0]
    bound = np.sqrt(abs(M).sum(0).max() * abs(M).sum(1).max())
    return float(1.0 / np.sqrt(mu) / bound) if np.isfinite(mu) and mu > 0 else 0.0


def rigidity_full_rank(q, edges, rtol: float | None = None) -> bool:
    """Whether R(z) at q has full row rank |E| = dn - d(d+1)/2, by the sparse test that scales.

    Full rank means the framework is minimally and infinitesimally rigid (Assumption 1). True
    when :func:`rigidity_margin` exceeds ``rtol``, by default dn * eps, the relative tolerance
    of :func:`rigidity_rank` (torch.linalg.matrix_rank). The two sides are far apart: a
    singular M gives a margin at round-off level (or 0), while a generic rigid shape keeps it
    orders of magnitude above dn * eps.

    Args:
        q: positions (n, d), array-like.
        edges: (E, 2) ordered pairs, E = dn - d(d+1)/2.
        rtol: the margin's threshold; None: dn * eps.

    Returns:
        Whether the margin exceeds ``rtol``.

    Raises:
        ValueError: an edge count other than dn - d(d+1)/2 (:func:`rigidity_margin`).
    """
    q = np.asarray(q, dtype=np.float64)
    rtol = q.size * np.finfo(np.float64).eps if rtol is None else rtol
    return rigidity_margin(q, edges) > rtol


def rank_test(check_rank: bool | str | None, dof: int) -> str | None:
    """The rank test that ``check_rank`` asks for at d*n = dof.

    Args:
        check_rank: "auto" or True (dense, an SVD, where dof <= DENSE_RANK_MAX_DOF, sparse
            beyond), "dense", "sparse", or False / None (no test).
        dof: d*n, the framework's degrees of freedom.

    Returns:
        "dense", "sparse" or None.

    Raises:
        ParameterError: ``check_rank``, for any other value.
    """
    if check_rank in ("auto", True):
        return "dense" if dof <= DENSE_RANK_MAX_DOF else "sparse"
    if check_rank in ("dense", "sparse", False, None):
        return check_rank or None
    raise ParameterError("check_rank", check_rank, 'must be "auto", "dense", "sparse" or false')


def rank_shortfall(q: torch.Tensor, edges: torch.Tensor, test: str) -> str | None:
    """How far R(z) at q falls short of rank required_rank(n, d), by ``test``.

    Args:
        q: positions (n, d).
        edges: (E, 2) long tensor of ordered pairs.
        test: "dense" (:func:`rigidity_rank`) or "sparse" (:func:`rigidity_full_rank`).

    Returns:
        None where the rank is full, else "= r" (dense, the rank found) or "< needed"
        (sparse: the required rank), for messages.
    """
    need = required_rank(*q.shape)
    if test == "dense":
        r = rigidity_rank(q, edges)
        return None if r == need else f"= {r}"
    return None if rigidity_full_rank(q.cpu().numpy(), edges.cpu().numpy()) else f"< {need}"


def is_connected(edges: np.ndarray, n: int) -> bool:
    """Whether the undirected graph on n vertices is connected (scipy.sparse.csgraph).

    Args:
        edges: (E, 2) pairs of 0-based vertex indices, array-like.
        n: the number of vertices.

    Returns:
        True where the graph has one connected component.
    """
    from scipy.sparse import coo_matrix, csgraph

    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return csgraph.connected_components(adj, directed=False, return_labels=False) == 1


def edge_list(edges, n: int) -> np.ndarray:
    """Check an edge list: integer pairs of n agents in range, no self-loop, no duplicate.

    Args:
        edges: [i, j] pairs of 0-based agent indices, array-like (an edge counts once in
            either order).
        n: the number of agents.

    Returns:
        The edges as an (E, 2) int64 array.

    Raises:
        ParameterError: ``edges``, for anything but a list of distinct integer pairs of
            indices in 0..n-1 without self-loops.
    """
    try:
        ef = np.asarray(edges, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError("edges", edges, "must be a list of [i, j] pairs") from None
    if ef.size and not np.array_equal(ef, np.round(ef)):
        raise ParameterError("edges", edges, "agent indices must be integers")
    e = ef.astype(np.int64)
    if e.ndim != 2 or e.shape[1] != 2:
        raise ParameterError("edges", edges, "must be a list of [i, j] pairs")
    bad = e[(e < 0).any(1) | (e >= n).any(1)]
    if len(bad):
        raise ParameterError(
            "edges",
            bad[0].tolist(),
            f"index outside 0..{n - 1}: edges are 0-based pairs of the {n} agents",
        )
    if (e[:, 0] == e[:, 1]).any():
        raise ParameterError("edges", e[e[:, 0] == e[:, 1]][0].tolist(), "is a self-loop")
    key = np.sort(e, axis=1)
    if len(np.unique(key, axis=0)) != len(key):
        raise ParameterError("edges", edges, "contains a duplicate edge")
    return e


def unrealizable_simplex(edges: np.ndarray, distances: np.ndarray, dim: int, rtol: float = 1e-9):
    """The first clique of the graph whose desired sides no simplex in R^dim has.

    The cliques checked are the triangles and, in 3D, the tetrahedra (K4): the largest cliques
    a minimally rigid graph holds, since K_(d+2) has one edge more than the d n - d (d + 1) / 2
    that minimal rigidity allows on its n = d + 2 agents.
    Sides d_ab of points p_0..p_k are realized in R^k iff the Gram matrix
    G_ab = (d_0a^2 + d_0b^2 - d_ab^2) / 2 (a, b = 1..k) is positive semidefinite (Schoenberg's
    criterion; for a triangle it is the triangle inequality, for a tetrahedron that and a
    Cayley-Menger determinant 288 V^2 >= 0). A failing clique means that no configuration
    realizes the distances; the converse does not hold for the graph as a whole.

    Args:
        edges: (E, 2) pairs of 0-based agent indices.
        distances: the desired distances d_k (E,).
        dim: d, 2 or 3.
        rtol: the slack on G's smallest eigenvalue, relative to the clique's largest squared
            side (round-off of flat simplices).

    Returns:
        the clique's agents (i, j, k) or (i, j, k, l), 0-based and increasing, triangles
        first; or None if every clique is realizable.
    """
    d = {(int(i), int(j)): float(x) for (i, j), x in zip(edges, distances, strict=True)}
    d.update({(j, i): x for (i, j), x in list(d.items())})
    nbrs: dict[int, set[int]] = {}
    for i, j in d:
        nbrs.setdefault(i, set()).add(j)
    triangles = [(i, j, k) for (i, j) in d if i < j for k in sorted(nbrs[i] & nbrs[j]) if k > j]
    cliques = [triangles]
    if dim == 3:
        cliques.append(
            [
                (*t, m)
                for t in triangles
                for m in sorted(nbrs[t[0]] & nbrs[t[1]] & nbrs[t[2]])
                if m > t[2]
            ]
        )
    for found in cliques:
        if not found:
            continue
        pts = np.asarray(found)  # (C, k + 1)
        sq = np.array(
            [[d[a, b] ** 2 if a != b else 0.0 for b in row] for row in found for a in row]
        )
        sq = sq.reshape(len(found), pts.shape[1], pts.shape[1])
        gram = 0.5 * (sq[:, 0, 1:, None] + sq[:, 0, None, 1:] - sq[:, 1:, 1:])
        low = np.linalg.eigvalsh(gram)[:, 0]
        bad = np.flatnonzero(low < -rtol * sq.max(axis=(1, 2)))
        if bad.size:
            return tuple(int(a) for a in pts[bad[0]])
    return None
