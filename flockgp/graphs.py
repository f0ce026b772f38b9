"""Frameworks (G, q): graphs, desired distances, rigidity (paper, section 2).

Conventions. Agents are indexed 0..n-1 (the paper's agent i is index i-1). An edge k is an
ordered pair (i, j) with tail i and head j, so that the incidence matrix has b_ik = +1 and
b_jk = -1 and the relative position is z_k = q_i - q_j = (B (x) I_d)^T q. Batched tensors have
shape (B, n, d) for states and (B, E, d) for edge quantities.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from flockgp.errors import FlockConfigError

__all__ = [
    "Framework",
    "framework",
    "henneberg",
    "incidence",
    "laplacian",
    "relative_positions",
    "squared_distance_error",
    "distance_map",
    "rigidity_matrix",
    "rigidity_rank",
    "required_rank",
    "is_connected",
]

#: Above this many degrees of freedom d*n the dense rank test is skipped by default
#: (an SVD of a 3n x 3n matrix); Henneberg graphs carry a construction certificate instead.
DENSE_RANK_MAX_DOF = 1500


def required_rank(n: int, dim: int) -> int:
    """rank R(z) of an infinitesimally rigid framework: 2n-3 in 2D, 3n-6 in 3D (section 2).

    For n <= d the framework is a simplex and the count is n(n-1)/2.
    """
    if n <= dim:
        return n * (n - 1) // 2
    return dim * n - dim * (dim + 1) // 2


def incidence(edges: torch.Tensor | np.ndarray, n: int) -> torch.Tensor:
    """Incidence matrix B (n x |E|): +1 at the edge's tail, -1 at its head (section 2)."""
    edges = torch.as_tensor(np.asarray(edges), dtype=torch.long)
    B = torch.zeros(n, edges.shape[0], dtype=torch.float64)
    k = torch.arange(edges.shape[0])
    B[edges[:, 0], k] = 1.0
    B[edges[:, 1], k] = -1.0
    return B


def laplacian(edges: torch.Tensor | np.ndarray, n: int) -> torch.Tensor:
    """Graph Laplacian L = B B^T (section 2)."""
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
    """e_k = |z_k|^2 - d_k^2, eq. (e_k). Shape (..., E)."""
    return distance_map(q, edges) - distances**2


def rigidity_matrix(q: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """R(z) = D(z)^T (B (x) I_d) = 1/2 d ell_G / d q, shape (..., E, n*d) (section 2).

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


@dataclass
class Framework:
    """A framework (G, q) with desired distances d_k and initial states (Assumption ass:0).

    Attributes:
        edges: (E, 2) long tensor of ordered pairs (tail, head), 0-based.
        distances: (E,) desired distances d_k > 0.
        q0, v0: (n, d) initial positions and velocities.
        shape: (n, d) target shape the distances were taken from, or None.
        name: label used in figures.
    """

    edges: torch.Tensor
    distances: torch.Tensor
    q0: torch.Tensor
    v0: torch.Tensor
    shape: torch.Tensor | None = None
    name: str = "custom"
    certified: bool = field(default=False, repr=False)

    @property
    def n(self) -> int:
        return self.q0.shape[0]

    @property
    def dim(self) -> int:
        return self.q0.shape[1]

    @property
    def num_edges(self) -> int:
        return self.edges.shape[0]

    def incidence(self) -> torch.Tensor:
        return incidence(self.edges, self.n)

    def laplacian(self) -> torch.Tensor:
        return laplacian(self.edges, self.n)

    def validate(self, check_rank: bool | str = "auto") -> Framework:
        """Check Assumption ass:0: connected, minimally and infinitesimally rigid.

        Raises FlockConfigError with the key and value at fault.
        """
        n, dim = self.n, self.dim
        if not torch.all(self.distances > 0) or not torch.all(torch.isfinite(self.distances)):
            bad = self.distances[~(self.distances > 0)].tolist()
            raise FlockConfigError("graph.distances", bad[:3], "desired distances must be positive")
        if not is_connected(self.edges.numpy(), n):
            raise FlockConfigError(
                "graph.edges", self.edges.tolist(), f"graph on {n} agents is not connected"
            )
        need = required_rank(n, dim)
        if self.num_edges != need:
            raise FlockConfigError(
                "graph.edges",
                f"{self.num_edges} edges",
                f"not minimally rigid: {n} agents in {dim}D need exactly {need} edges "
                f"(|E| = {'2n-3' if dim == 2 else '3n-6'})",
            )
        if check_rank == "auto":
            check_rank = n * dim <= DENSE_RANK_MAX_DOF
            if not check_rank and not self.certified:
                warnings.warn(
                    f"graph: {n * dim} degrees of freedom, infinitesimal rigidity not checked "
                    "(set graph.check_rank=true to force the dense test)",
                    stacklevel=2,
                )
        if check_rank:
            if self.shape is not None:
                where, at = self.shape, "the target shape graph.shape"
            else:
                # Only distances are known: test generic rigidity at a random configuration.
                gen = torch.Generator().manual_seed(0)
                where, at = torch.randn(n, dim, generator=gen, dtype=torch.float64), "a generic q"
            r = rigidity_rank(where, self.edges)
            if r != need:
                raise FlockConfigError(
                    "graph.shape" if self.shape is not None else "graph.edges",
                    f"rank R = {r}",
                    f"not infinitesimally rigid at {at}: rank R(z) = {r}, needed {need}",
                )
        return self


def _as_matrix(key: str, value, rows: int | None, cols: int | None) -> torch.Tensor:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FlockConfigError(key, value, "must be a list of numeric rows") from None
    if (
        arr.ndim != 2
        or (rows is not None and arr.shape[0] != rows)
        or (cols is not None and arr.shape[1] != cols)
    ):
        want = f"({rows if rows is not None else 'n'}, {cols if cols is not None else 'd'})"
        raise FlockConfigError(key, f"shape {arr.shape}", f"must have shape {want}")
    if not np.all(np.isfinite(arr)):
        raise FlockConfigError(key, value, "must be finite")
    return torch.from_numpy(arr)


def framework(
    q0: Sequence[Sequence[float]],
    edges: Sequence[Sequence[int]],
    dim: int | None = None,
    distances: Sequence[float] | None = None,
    shape: Sequence[Sequence[float]] | None = None,
    v0: Sequence[Sequence[float]] | None = None,
    name: str = "custom",
    check_rank: bool | str = "auto",
) -> Framework:
    """Build and validate a framework from plain lists (the `graph` config group's target).

    Desired distances come from ``distances`` (one per edge) or from the target ``shape``
    (n x d positions), d_k = |shape_i - shape_j|. ``v0`` defaults to zeros.
    """
    q0_t = _as_matrix("graph.q0", q0, None, dim)
    n, d = q0_t.shape
    if d not in (2, 3):
        raise FlockConfigError("graph.dim", d, "must be 2 or 3")
    v0_t = torch.zeros_like(q0_t) if v0 is None else _as_matrix("graph.v0", v0, n, d)
    try:
        e = np.asarray(edges, dtype=np.int64)
    except (TypeError, ValueError):
        raise FlockConfigError("graph.edges", edges, "must be a list of [i, j] pairs") from None
    if e.ndim != 2 or e.shape[1] != 2:
        raise FlockConfigError("graph.edges", edges, "must be a list of [i, j] pairs")
    bad = e[(e < 0).any(1) | (e >= n).any(1)]
    if len(bad):
        raise FlockConfigError(
            "graph.edges", bad[0].tolist(), f"names an agent outside 0..{n - 1} (n = {n})"
        )
    if (e[:, 0] == e[:, 1]).any():
        raise FlockConfigError("graph.edges", e[e[:, 0] == e[:, 1]][0].tolist(), "is a self-loop")
    key = np.sort(e, axis=1)
    if len(np.unique(key, axis=0)) != len(key):
        raise FlockConfigError("graph.edges", edges, "contains a duplicate edge")
    edges_t = torch.from_numpy(e)
    shape_t = None
    if shape is not None:
        shape_t = _as_matrix("graph.shape", shape, n, d)
        dist_t = torch.linalg.vector_norm(relative_positions(shape_t, edges_t), dim=-1)
        if distances is not None:
            raise FlockConfigError(
                "graph.distances", distances, "give distances or shape, not both"
            )
    elif distances is not None:
        dist_t = torch.as_tensor(np.asarray(distances, dtype=np.float64))
        if dist_t.shape != (len(e),):
            raise FlockConfigError(
                "graph.distances", f"{dist_t.numel()} values", f"needs one per edge ({len(e)})"
            )
    else:
        raise FlockConfigError("graph.distances", None, "give graph.distances or graph.shape")
    fw = Framework(edges_t, dist_t, q0_t, v0_t, shape_t, name=name)
    return fw.validate(check_rank)


def _apexes(P: np.ndarray, rng, jitter: float) -> np.ndarray:
    """The two points that complete the base P (an edge in 2D, a triangle in 3D) into an
    equilateral triangle / regular tetrahedron, jittered by N(0, jitter^2)."""
    dim = P.shape[1]
    c = P.mean(0)
    if dim == 2:
        t = P[1] - P[0]
        nrm = np.array([-t[1], t[0]]) / np.linalg.norm(t)
        h = np.sqrt(3.0) / 2.0 * np.linalg.norm(t)
    else:
        nrm = np.cross(P[1] - P[0], P[2] - P[0])
        nrm /= np.linalg.norm(nrm)
        side = np.mean([np.linalg.norm(P[i] - P[j]) for i, j in ((0, 1), (0, 2), (1, 2))])
        h = np.sqrt(2.0 / 3.0) * side
    return np.stack([c + h * nrm, c - h * nrm]) + rng.normal(0, jitter, (2, dim))


def henneberg(
    n: int,
    dim: int = 2,
    seed: int = 0,
    scale: float = 300.0,
    spread: float = 0.3,
    speed: float = 10.0,
    check_rank: bool | str = "auto",
    name: str | None = None,
    jitter: float = 0.1,
    candidates: int = 8,
) -> Framework:
    """A random minimally rigid framework grown by Henneberg type-I vertex additions.

    Starts from an edge (2D) or a triangle (3D) of side ``scale``. Each new vertex is joined to
    the ``dim`` vertices of a base, an existing edge (2D) or triangle (3D), and placed near the
    apex that makes it an equilateral triangle (regular tetrahedron), jittered by
    ``jitter * scale`` so that the shape is generic. Of ``candidates`` random bases, the apex
    nearest the centroid that keeps 0.6 * scale from every agent wins, so the flock grows as a
    compact, well-conditioned patch rather than a floppy chain. Each addition keeps
    |E| = dn - d(d+1)/2 and, since the apex is off the base's line (plane), infinitesimal
    rigidity: the construction's certificate (the dense rank test still runs where
    d*n <= DENSE_RANK_MAX_DOF).

    Initial state: positions are the shape perturbed by ``spread * scale`` (Gaussian) and
    velocities are Gaussian with standard deviation ``speed``.
    """
    if dim not in (2, 3):
        raise FlockConfigError("graph.dim", dim, "must be 2 or 3")
    if int(n) != n or n < dim + 1:
        raise FlockConfigError("graph.n", n, f"must be an integer >= {dim + 1} in {dim}D")
    n = int(n)
    rng = np.random.default_rng(seed)
    pos = np.empty((n, dim))
    base = dim  # 2 vertices + 1 edge in 2D, a triangle in 3D
    start = np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]]) * scale
    pos[:base] = start[:base, :dim]
    edges = [(i, j) for i in range(base) for j in range(i + 1, base)]
    bases = [tuple(range(base))]
    grid: dict[tuple, list[int]] = {}  # spatial hash of cell size `scale` for the spacing test

    def cell(p):
        return tuple(np.floor(p / scale).astype(int))

    for i in range(base):
        grid.setdefault(cell(pos[i]), []).append(i)
    offsets = np.array(np.meshgrid(*[[-1, 0, 1]] * dim)).reshape(dim, -1).T
    centroid_sum = pos[:base].sum(0)
    for k in range(base, n):
        centroid = centroid_sum / k
        best, best_d = None, np.inf
        tries = 0
        while best is None:
            tries += 1
            if tries > 200:  # pragma: no cover - a patch always has a free side
                raise RuntimeError("henneberg: could not place a vertex")
            for b in (bases[j] for j in rng.integers(len(bases), size=candidates)):
                for p in _apexes(pos[list(b)], rng, jitter * scale):
                    c0 = np.array(cell(p))
                    near = [j for o in offsets for j in grid.get(tuple(c0 + o), ())]
                    if near and np.min(((pos[near] - p) ** 2).sum(1)) < (0.6 * scale) ** 2:
                        continue
                    dc = ((p - centroid) ** 2).sum()
                    if dc < best_d:
                        best, best_d = (b, p), dc
        b, p = best
        pos[k] = p
        centroid_sum += p
        grid.setdefault(cell(p), []).append(k)
        edges.extend((int(j), k) for j in b)
        if dim == 2:
            bases.extend([(b[0], k), (b[1], k)])
        else:
            bases.extend([(b[0], b[1], k), (b[0], b[2], k), (b[1], b[2], k)])
    shape = torch.from_numpy(pos - pos.mean(0))
    e = torch.tensor(edges, dtype=torch.long)
    dist = torch.linalg.vector_norm(relative_positions(shape, e), dim=-1)
    q0 = shape + torch.from_numpy(rng.normal(0, spread * scale, (n, dim)))
    v0 = torch.from_numpy(rng.normal(0, speed, (n, dim)))
    fw = Framework(e, dist, q0, v0, shape, name=name or f"henneberg{dim}d-{n}", certified=True)
    return fw.validate(check_rank)
