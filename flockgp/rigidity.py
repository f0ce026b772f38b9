"""Rigidity of a framework (G, q), Section 2 of the paper, batched over leading axes.

An edge k is an ordered pair (i, j) of 0-based agent indices with tail i and head j: the
incidence matrix B (n x |E|) has b_ik = +1 and b_jk = -1, and the relative position is
z_k = q_i - q_j = ((B (x) I_d)^T q)_k. States are (..., n, d) and edge quantities (..., E, d)
(batch-major, see :mod:`flockgp.layout`). Dense matrices here are for checks and tests; the
simulation loop never forms them.
"""

from __future__ import annotations

import numpy as np
import torch

from flockgp.errors import ParameterError

__all__ = [
    "distance_map",
    "edge_list",
    "incidence",
    "is_connected",
    "laplacian",
    "relative_positions",
    "required_rank",
    "rigidity_matrix",
    "rigidity_rank",
    "squared_distance_error",
    "unrealizable_triangle",
]

#: Above this many degrees of freedom d*n the dense rank test is skipped by default
#: (an SVD of a 3n x 3n matrix); Henneberg graphs carry a construction certificate instead.
DENSE_RANK_MAX_DOF = 1500


def required_rank(n: int, dim: int) -> int:
    """rank R(z) of an infinitesimally rigid framework: 2n-3 in 2D, 3n-6 in 3D (Section 2).

    For n <= d the framework is a simplex and the count is n(n-1)/2.
    """
    if n <= dim:
        return n * (n - 1) // 2
    return dim * n - dim * (dim + 1) // 2


def incidence(edges: torch.Tensor | np.ndarray, n: int) -> torch.Tensor:
    """Incidence matrix B (n x |E|): +1 at the edge's tail, -1 at its head (Section 2)."""
    edges = torch.as_tensor(np.asarray(edges), dtype=torch.long)
    B = torch.zeros(n, edges.shape[0], dtype=torch.float64)
    k = torch.arange(edges.shape[0])
    B[edges[:, 0], k] = 1.0
    B[edges[:, 1], k] = -1.0
    return B


def laplacian(edges: torch.Tensor | np.ndarray, n: int) -> torch.Tensor:
    """Graph Laplacian L = B B^T (Section 2)."""
    B = incidence(edges, n)
    return B @ B.T


def relative_positions(q: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """z = (B (x) I_d)^T q: z_k = q_i - q_j for edge k = (i, j). (..., n, d) -> (..., E, d)."""
    return q[..., edges[:, 0], :] - q[..., edges[:, 1], :]


def distance_map(q: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """ell_G(q) = (|q_i - q_j|^2)_{(i,j) in E}, shape (..., E)."""
    z = relative_positions(q, edges)
    return (z * z).sum(-1)


def squared_distance_error(
    q: torch.Tensor, edges: torch.Tensor, distances: torch.Tensor
) -> torch.Tensor:
    """e_k = |z_k|^2 - d_k^2, eq. (2). Shape (..., E)."""
    return distance_map(q, edges) - distances**2


def rigidity_matrix(q: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """R(z) = D(z)^T (B (x) I_d) = 1/2 d ell_G / d q, eq. (1), shape (..., E, n*d).

    Dense: for checks and tests, never used in the simulation loop.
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
    """Numerical rank of R(z) at one configuration q (n, d), in float64."""
    R = rigidity_matrix(torch.as_tensor(q, dtype=torch.float64), edges)
    return int(torch.linalg.matrix_rank(R).item())


def is_connected(edges: np.ndarray, n: int) -> bool:
    """Whether the undirected graph on n vertices is connected (union-find)."""
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in np.asarray(edges).reshape(-1, 2):
        parent[find(int(i))] = find(int(j))
    return len({find(i) for i in range(n)}) == 1


def edge_list(edges, n: int) -> np.ndarray:
    """``edges`` as an (E, 2) int array of 0-based pairs of n agents: integers in range, no
    self-loop, no duplicate (in either order); else ParameterError("edges")."""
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


def unrealizable_triangle(edges: np.ndarray, distances: np.ndarray, rtol: float = 1e-9):
    """The first triangle (i, j, k) of the graph whose desired side lengths break the triangle
    inequality, so that no configuration realizes the distances; None if there is none."""
    d = {(int(i), int(j)): float(x) for (i, j), x in zip(edges, distances, strict=True)}
    d.update({(j, i): x for (i, j), x in list(d.items())})
    nbrs: dict[int, set[int]] = {}
    for i, j in d:
        nbrs.setdefault(i, set()).add(j)
    for (i, j), dij in d.items():
        for k in nbrs[i] & nbrs[j]:
            if i < j < k and 2 * max(dij, d[i, k], d[j, k]) > (1 + rtol) * (
                dij + d[i, k] + d[j, k]
            ):
                return i, j, k
    return None
