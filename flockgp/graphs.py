"""Frameworks (G, q): a graph, desired distances and initial states (Section 2 of the paper).

:func:`framework` builds one from plain lists (the ``graph`` config group) and
:func:`henneberg` grows a random minimally rigid one; both check Assumption 1 (connected,
minimally and infinitesimally rigid). Edges are ordered pairs of 0-based agent indices; the
rigidity algebra is in :mod:`flockgp.rigidity`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from flockgp.errors import (
    ParameterError,
    check_count,
    check_nonnegative,
    check_positive,
    check_seed,
)
from flockgp.rigidity import (
    edge_list,
    incidence,
    is_connected,
    laplacian,
    rank_shortfall,
    rank_test,
    relative_positions,
    required_rank,
    unrealizable_simplex,
)

__all__ = ["MAX_AGENTS", "Framework", "framework", "henneberg"]

#: the largest Henneberg graph built: bounds the time and memory of its growth and of its
#: sparse rank test (``benchmarks/graph_build.py`` times both)
MAX_AGENTS = 100_000


@dataclass
class Framework:
    """A framework (G, q) with desired distances d_k and initial states (Assumption 1).

    Attributes:
        edges: (E, 2) long tensor of ordered pairs (tail, head), 0-based.
        distances: (E,) desired distances d_k > 0.
        q0: (n, d) initial positions.
        v0: (n, d) initial velocities.
        shape: (n, d) target shape the distances were taken from, or None.
        name: label used in figures.

    The constructor checks nothing: :meth:`validate` (which :func:`framework` and
    :func:`henneberg` call) checks Assumption 1.
    """

    edges: torch.Tensor
    distances: torch.Tensor
    q0: torch.Tensor
    v0: torch.Tensor
    shape: torch.Tensor | None = None
    name: str = "custom"

    @property
    def n(self) -> int:
        """The number of agents."""
        return self.q0.shape[0]

    @property
    def dim(self) -> int:
        """d, the space dimension (2 or 3)."""
        return self.q0.shape[1]

    @property
    def num_edges(self) -> int:
        """E, the number of edges."""
        return self.edges.shape[0]

    def incidence(self) -> torch.Tensor:
        """The incidence matrix B (n, E), float64 (:func:`flockgp.rigidity.incidence`).

        Returns:
            B (n, E), +1 at each edge's tail and -1 at its head.
        """
        return incidence(self.edges, self.n)

    def laplacian(self) -> torch.Tensor:
        """The graph Laplacian L = B B^T (n, n), float64 (:func:`flockgp.rigidity.laplacian`).

        Returns:
            L (n, n).
        """
        return laplacian(self.edges, self.n)

    def validate(self, check_rank: bool | str = "auto") -> Framework:
        """Check Assumption 1: connected, minimally and infinitesimally rigid.

        Args:
            check_rank: the test of rank R(z) = |E| (:func:`flockgp.rigidity.rank_test`):
                "auto" or True (dense or sparse by size), "dense", "sparse", or False (none).
                R(z) is taken at the target ``shape``, or at a generic (seeded random) q where
                only distances are given.

        Returns:
            self.

        Raises:
            ParameterError: naming the parameter at fault (``distances``, ``edges``,
                ``shape``): distances that are not positive and finite, a graph that is not
                connected, an edge count other than 2n-3 (2D) or 3n-6 (3D), a triangle's or (3D)
                a tetrahedron's sides that no simplex has
                (:func:`flockgp.rigidity.unrealizable_simplex`), or a rank below |E|. Distances
                that pass are not proven realizable as a whole: that is NP-hard in general.
        """
        n, dim = self.n, self.dim
        ok = (self.distances > 0) & torch.isfinite(self.distances)
        if not bool(ok.all()):
            bad = self.distances[~ok].tolist()
            raise ParameterError(
                "distances", bad[:3], "desired distances must be positive and finite"
            )
        edges = self.edges.numpy()
        if not is_connected(edges, n):
            raise ParameterError(
                "edges", self.edges.tolist(), f"graph on {n} agents is not connected"
            )
        need = required_rank(n, dim)
        if self.num_edges != need:
            raise ParameterError(
                "edges",
                f"{self.num_edges} edges",
                f"not minimally rigid: {n} agents in {dim}D need exactly {need} edges "
                f"(|E| = {'2n-3' if dim == 2 else '3n-6'})",
            )
        bad = None
        if self.shape is None:
            bad = unrealizable_simplex(edges, self.distances.numpy(), dim)
        if bad is not None:
            sides = self.distances[_edge_ids(self.edges, bad)].tolist()
            which = "-".join(str(a + 1) for a in bad)
            simplex = "triangle" if len(bad) == 3 else "tetrahedron"
            raise ParameterError(
                "distances", sides, f"agents {which}: no {simplex} has these sides"
            )
        test = rank_test(check_rank, n * dim)
        if test is not None:
            where, at = self.shape, "the target shape"
            if self.shape is None:  # only distances: test generic rigidity at a random q
                gen = torch.Generator().manual_seed(0)
                where, at = torch.randn(n, dim, generator=gen, dtype=torch.float64), "a generic q"
            rank = rank_shortfall(where, self.edges, test)
            if rank is not None:
                raise ParameterError(
                    "shape" if self.shape is not None else "edges",
                    f"rank R {rank}",
                    f"not infinitesimally rigid at {at}: rank R(z) {rank}, needed {need}",
                )
        return self


def _edge_ids(edges: torch.Tensor, agents) -> list[int]:
    """The indices of the edges among ``agents``."""
    ids = set(agents)
    return [k for k, (i, j) in enumerate(edges.tolist()) if i in ids and j in ids]


def _as_matrix(key: str, value, rows: int | None, cols: int | None) -> torch.Tensor:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(key, value, "must be a list of numeric rows") from None
    if (
        arr.ndim != 2
        or (rows is not None and arr.shape[0] != rows)
        or (cols is not None and arr.shape[1] != cols)
    ):
        want = f"({rows if rows is not None else 'n'}, {cols if cols is not None else 'd'})"
        raise ParameterError(key, f"shape {arr.shape}", f"must have shape {want}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(key, value, "must be finite")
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
    """Build and validate a framework from plain lists (the ``graph`` config group's target).

    Desired distances come from ``distances`` (one per edge) or from the target ``shape``
    (n x d positions), d_k = |shape_i - shape_j|; exactly one of the two is given.

    Args:
        q0: initial positions, n rows of d numbers.
        edges: [i, j] pairs of 0-based agent indices.
        dim: d (2 or 3), checked against q0's columns (a mismatch is named ``q0``, the
            message naming both); None: q0's.
        distances: one desired distance d_k per edge, or None.
        shape: the target shape, n rows of d numbers, or None.
        v0: initial velocities, n rows of d numbers; None: zeros.
        name: label used in figures.
        check_rank: the rank test of :meth:`Framework.validate`.

    Returns:
        The validated :class:`Framework` (float64 tensors).

    Raises:
        ParameterError: naming the argument at fault: a matrix of another shape or with
            non-finite entries, d not 2 or 3, bad edges (:func:`flockgp.rigidity.edge_list`),
            both or neither of distances and shape, or a framework that fails
            :meth:`Framework.validate`.
    """
    q0_t = _as_matrix("q0", q0, None, None)
    n, d = q0_t.shape
    dim = d if dim is None else dim
    if dim not in (2, 3):
        raise ParameterError("dim", dim, "must be 2 or 3")
    if d != dim:
        raise ParameterError(
            "q0",
            f"shape {tuple(q0_t.shape)}",
            f"its {n} rows have {d} coordinates, but dim={dim}: give q0 (and shape or "
            f"distances, v0) in {dim}D, or dim={d}",
        )
    v0_t = torch.zeros_like(q0_t) if v0 is None else _as_matrix("v0", v0, n, d)
    e = edge_list(edges, n)
    edges_t = torch.from_numpy(e)
    shape_t = None
    if shape is not None:
        shape_t = _as_matrix("shape", shape, n, d)
        dist_t = torch.linalg.vector_norm(relative_positions(shape_t, edges_t), dim=-1)
        bad = ~(torch.isfinite(dist_t) & (dist_t > 0))
        if bool(bad.any()):
            k = int(bad.nonzero()[0])
            i, j = (int(a) for a in edges_t[k])
            why = "coincide" if float(dist_t[k]) == 0 else "are too far apart (overflow)"
            raise ParameterError("shape", f"rows {i} and {j}", f"agents {i} and {j} {why}")
        if distances is not None:
            raise ParameterError(
                "distances", distances, "give distances or shape, not both (set the other to null)"
            )
    elif distances is not None:
        try:
            dist_t = torch.as_tensor(np.asarray(distances, dtype=np.float64))
        except (TypeError, ValueError):
            raise ParameterError("distances", distances, "must be a list of numbers") from None
        if dist_t.shape != (len(e),):
            raise ParameterError(
                "distances", f"{dist_t.numel()} values", f"needs one per edge ({len(e)})"
            )
    else:
        raise ParameterError("distances", None, "give distances or shape")
    fw = Framework(edges_t, dist_t, q0_t, v0_t, shape_t, name=name)
    return fw.validate(check_rank)


def _apexes(P: np.ndarray) -> np.ndarray:
    """The two points that complete each base P (..., d, d), its rows an edge in 2D or a
    triangle in 3D, into an equilateral triangle / regular tetrahedron: (..., 2, d)."""
    c, u = P.mean(-2), P[..., 1, :] - P[..., 0, :]
    if P.shape[-1] == 2:
        h = np.sqrt(3.0) / 2.0 * np.stack([-u[..., 1], u[..., 0]], -1)
    else:
        v = P[..., 2, :] - P[..., 0, :]
        nrm = np.cross(u, v)
        side = sum(np.linalg.norm(x, axis=-1, keepdims=True) for x in (u, v, v - u)) / 3.0
        h = np.sqrt(2.0 / 3.0) * side * nrm / np.linalg.norm(nrm, axis=-1, keepdims=True)
    return np.stack([c + h, c - h], -2)


def _grow(n: int, dim: int, rng, scale: float, jitter: float, candidates: int):
    """Positions (n, d) and edges (dn - d(d+1)/2, 2) of the growth described in henneberg."""
    from scipy.spatial import cKDTree  # scipy comes with gpytorch (see flockgp.rigidity)

    r, nb, ne = 0.6 * scale, 1 + dim * (n - dim), dim * (dim - 1) // 2
    pos = np.empty((n, dim))
    pos[:dim] = (np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]]) * scale)[:dim, :dim]
    edges = np.empty((required_rank(n, dim), 2), dtype=np.int64)
    edges[:ne] = [(0, 1), (0, 2), (1, 2)][:ne]
    bases = np.empty((nb, dim), dtype=np.int64)  # every base, in the order the vertices made them
    apex = np.empty((2 * nb, dim))  # apex 2i + s of base i: its side s = 0 or 1, unjittered
    near = np.full(2 * nb, np.inf)  # distance from an apex to its nearest agent, if < r, when seen
    bases[0], apex[:2], nb = range(dim), _apexes(pos[:dim]), 1
    faces = np.array([[0], [1]] if dim == 2 else [[0, 1], [0, 2], [1, 2]])  # kept by new bases
    k, total, stalls = dim, pos[:dim].sum(0), 0
    while k < n:
        slots = min(n - k, max(1, k // 8))  # the vertices tried at once
        tree = cKDTree(pos[:k], balanced_tree=False)
        c = (2 * rng.integers(nb, size=(slots, candidates, 1)) + [0, 1]).reshape(slots, -1)
        eps = rng.normal(0.0, jitter * scale, (*c.shape, dim))
        # the candidate apex + eps is blocked if an agent is within near + |eps| < r of it, and
        # free if none is within r + |eps| of the apex; the others are looked up themselves
        e = np.linalg.norm(eps, axis=-1)
        s, j = np.nonzero(near[c] + e >= r)
        a, e = c[s, j], e[s, j]
        da = tree.query(apex[a], distance_upper_bound=r + e.max(initial=0.0))[0]
        near[a] = np.where(da < r, da, np.inf)
        free, ask = da >= r + e, (da >= r - e) & (da < r + e)
        p = apex[a] + eps[s, j]
        free[ask] = np.isinf(tree.query(p[ask], distance_upper_bound=r)[0])
        s, a, p = s[free], a[free], p[free]
        dc = ((p - total / k) ** 2).sum(1)  # to the centroid
        o = np.lexsort((dc, s))
        o = o[np.diff(s[o], prepend=-1) != 0]  # each slot's free candidate nearest it
        o = o[np.argsort(dc[o])]  # and these winners, best first
        keep = np.ones(len(o), dtype=bool)  # unless within r of a better one of this round's
        keep[cKDTree(p[o]).query_pairs(r, output_type="ndarray").max(1, initial=-1)] = False
        w, base, m = p[o[keep]], bases[a[o[keep]] // 2], int(keep.sum())
        stalls = stalls + 1 if m == 0 else 0
        if stalls > 200:  # pragma: no cover - a patch always has a free side
            raise RuntimeError("henneberg: could not place a vertex")
        new = np.arange(k, k + m)
        pos[new], total = w, total + w.sum(0)
        edges[ne : ne + dim * m] = np.stack([base, new[:, None].repeat(dim, 1)], -1).reshape(-1, 2)
        made = np.concatenate([base[:, faces], new[:, None, None].repeat(dim, 1)], -1)
        bases[nb : nb + dim * m] = made.reshape(-1, dim)
        apex[2 * nb : 2 * (nb + dim * m)] = _apexes(pos[made]).reshape(-1, dim)
        k, nb, ne = k + m, nb + dim * m, ne + dim * m
    return pos, edges


@dataclass
class Growth:
    """How :func:`henneberg` places each new vertex.

    Args:
        jitter: the apex's Gaussian jitter, in units of ``scale`` (keeps the shape generic).
        candidates: random bases tried per added vertex; the most central free apex wins.

    Raises:
        ParameterError: ``jitter`` < 0 or ``candidates`` not a positive integer.
    """

    jitter: float = 0.1
    candidates: int = 8

    def __post_init__(self):
        self.jitter = check_nonnegative("jitter", self.jitter)
        self.candidates = check_count("candidates", self.candidates)


def henneberg(
    n: int,
    dim: int = 2,
    seed: int = 0,
    scale: float = 300.0,
    spread: float = 0.3,
    speed: float = 10.0,
    growth: Growth | None = None,
    check_rank: bool | str = "auto",
    name: str | None = None,
) -> Framework:
    """A random minimally rigid framework grown by Henneberg type-I vertex additions.

    Starts from an edge (2D) or a triangle (3D) of side ``scale``. Each new vertex is joined to
    the ``dim`` vertices of a base, an existing edge (2D) or triangle (3D), and placed near the
    apex that makes it an equilateral triangle (regular tetrahedron), jittered by
    N(0, (jitter * scale)^2) so that the shape is generic. Of ``candidates`` random bases, the
    apex nearest the centroid that keeps 0.6 * scale from every agent wins, so the flock grows
    as a compact, well-conditioned patch rather than a floppy chain. Vertices are added in
    rounds, vectorized: with k agents placed, about k/8 new ones (one while k < 16) each draw
    their bases, and a winner within 0.6 * scale of a better one of the same round waits for
    the next. Each addition keeps |E| = dn - d(d+1)/2, and infinitesimal rigidity since the
    apex is off the base's line (plane); ``check_rank`` then tests it (Framework.validate).

    Initial state: positions are the shape perturbed by ``spread * scale`` (Gaussian) and
    velocities are Gaussian with standard deviation ``speed``.

    Args:
        n: the number of agents, from dim + 1 to :data:`MAX_AGENTS`.
        dim: d, 2 or 3.
        seed: of the growth and of the initial state.
        scale: the side of the first edge or triangle, and the unit of the growth [position].
        spread: the initial positions' perturbation, in units of ``scale``.
        speed: the initial velocities' standard deviation [velocity].
        growth: how each vertex is placed (:class:`Growth`); None: its defaults.
        check_rank: the rank test of :meth:`Framework.validate`.
        name: label used in figures; None: ``henneberg<d>d-<n>``.

    Returns:
        The validated :class:`Framework`, its target shape centred at the origin.

    Raises:
        ParameterError: naming the argument at fault (a dim, n, scale, spread, speed,
            growth or seed out of range or of the wrong type).
    """
    if dim not in (2, 3):
        raise ParameterError("dim", dim, "must be 2 or 3")
    n = check_count("n", n)
    if not dim + 1 <= n <= MAX_AGENTS:
        raise ParameterError("n", n, f"must be an integer from {dim + 1} to {MAX_AGENTS}")
    scale = check_positive("scale", scale)
    if scale > 1e100:  # the squared distances of the growth overflow long before 1e154
        raise ParameterError("scale", scale, "must be at most 1e100")
    spread, speed = check_nonnegative("spread", spread), check_nonnegative("speed", speed)
    growth = Growth() if growth is None else growth
    if not isinstance(growth, Growth):
        raise ParameterError("growth", growth, "must be a Growth(jitter, candidates)")
    jitter, candidates = growth.jitter, growth.candidates
    seed = check_seed("seed", seed)
    rng = np.random.default_rng(seed)
    pos, e = _grow(n, dim, rng, scale, jitter, candidates)
    shape = torch.from_numpy(pos - pos.mean(0))
    e = torch.from_numpy(e)
    dist = torch.linalg.vector_norm(relative_positions(shape, e), dim=-1)
    q0 = shape + torch.from_numpy(rng.normal(0, spread * scale, (n, dim)))
    v0 = torch.from_numpy(rng.normal(0, speed, (n, dim)))
    fw = Framework(e, dist, q0, v0, shape, name=name or f"henneberg{dim}d-{n}")
    return fw.validate(check_rank)
