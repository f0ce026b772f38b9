"""Frameworks (G, q): a graph, desired distances and initial states (Section 2 of the paper).

:func:`framework` builds one from plain lists (the ``graph`` config group) and
:func:`henneberg` grows a random minimally rigid one; both check Assumption 1 (connected,
minimally and infinitesimally rigid). Edges are ordered pairs of 0-based agent indices; the
rigidity algebra is in :mod:`flockgp.rigidity`.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from flockgp.errors import ParameterError, check_count, check_nonnegative, check_positive
from flockgp.rigidity import (
    DENSE_RANK_MAX_DOF,
    edge_list,
    incidence,
    is_connected,
    laplacian,
    relative_positions,
    required_rank,
    rigidity_rank,
    unrealizable_triangle,
)

__all__ = ["MAX_AGENTS", "Framework", "framework", "henneberg"]

#: the largest Henneberg graph built (its growth is a Python loop, ~3 ms per agent)
MAX_AGENTS = 100_000


@dataclass
class Framework:
    """A framework (G, q) with desired distances d_k and initial states (Assumption 1).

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
        """Check Assumption 1: connected, minimally and infinitesimally rigid.

        Raises ParameterError naming the parameter and value at fault.
        """
        n, dim = self.n, self.dim
        ok = (self.distances > 0) & torch.isfinite(self.distances)
        if not bool(ok.all()):
            bad = self.distances[~ok].tolist()
            raise ParameterError(
                "distances", bad[:3], "desired distances must be positive and finite"
            )
        if not is_connected(self.edges.numpy(), n):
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
        bad = unrealizable_triangle(self.edges.numpy(), self.distances.numpy())
        if bad is not None and self.shape is None:
            sides = self.distances[_edge_ids(self.edges, bad)].tolist()
            tri = "-".join(str(a + 1) for a in bad)
            raise ParameterError("distances", sides, f"agents {tri}: no triangle has these sides")
        if check_rank == "auto":
            check_rank = n * dim <= DENSE_RANK_MAX_DOF
            if not check_rank and not self.certified:
                warnings.warn(
                    f"graph: {n * dim} degrees of freedom, infinitesimal rigidity not checked "
                    "(pass check_rank=True to force the dense test)",
                    stacklevel=2,
                )
        if check_rank:
            if self.shape is not None:
                where, at = self.shape, "the target shape"
            else:
                # Only distances are known: test generic rigidity at a random configuration.
                gen = torch.Generator().manual_seed(0)
                where, at = torch.randn(n, dim, generator=gen, dtype=torch.float64), "a generic q"
            r = rigidity_rank(where, self.edges)
            if r != need:
                raise ParameterError(
                    "shape" if self.shape is not None else "edges",
                    f"rank R = {r}",
                    f"not infinitesimally rigid at {at}: rank R(z) = {r}, needed {need}",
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
    (n x d positions), d_k = |shape_i - shape_j|. ``v0`` defaults to zeros.
    """
    q0_t = _as_matrix("q0", q0, None, dim)
    n, d = q0_t.shape
    if d not in (2, 3):
        raise ParameterError("dim", d, "must be 2 or 3")
    v0_t = torch.zeros_like(q0_t) if v0 is None else _as_matrix("v0", v0, n, d)
    e = edge_list(edges, n)
    edges_t = torch.from_numpy(e)
    shape_t = None
    if shape is not None:
        shape_t = _as_matrix("shape", shape, n, d)
        dist_t = torch.linalg.vector_norm(relative_positions(shape_t, edges_t), dim=-1)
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
        raise ParameterError("dim", dim, "must be 2 or 3")
    n = check_count("n", n)
    if not dim + 1 <= n <= MAX_AGENTS:
        raise ParameterError("n", n, f"must be an integer from {dim + 1} to {MAX_AGENTS}")
    scale = check_positive("scale", scale)
    spread, speed = check_nonnegative("spread", spread), check_nonnegative("speed", speed)
    jitter, candidates = check_nonnegative("jitter", jitter), check_count("candidates", candidates)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ParameterError("seed", seed, "must be an integer")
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
