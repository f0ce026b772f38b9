"""Independent numpy references for the core tests (no flockgp imports).

Everything here is written from the paper (sections 2 and 5) with loops and dense matrices, so
that the package's index-based, batched tensors are checked against a second implementation.
Agents are 0-based here; the paper's agent i is index i-1.
"""

from __future__ import annotations

import numpy as np


def incidence_np(edges, n: int) -> np.ndarray:
    """B (n x |E|): +1 at the tail i, -1 at the head j of edge k = (i, j)."""
    edges = np.asarray(edges)
    B = np.zeros((n, len(edges)))
    for k, (i, j) in enumerate(edges):
        B[i, k] = 1.0
        B[j, k] = -1.0
    return B


def laplacian_np(edges, n: int) -> np.ndarray:
    """Degree matrix minus adjacency matrix, built entry by entry."""
    A = np.zeros((n, n))
    for i, j in np.asarray(edges):
        A[i, j] = A[j, i] = 1.0
    return np.diag(A.sum(1)) - A


def rigidity_np(q: np.ndarray, edges) -> np.ndarray:
    """R(z) (|E| x nd): row k holds z_k at agent i's block and -z_k at agent j's block."""
    n, d = q.shape
    edges = np.asarray(edges)
    R = np.zeros((len(edges), n * d))
    for k, (i, j) in enumerate(edges):
        z = q[i] - q[j]
        R[k, i * d : (i + 1) * d] = z
        R[k, j * d : (j + 1) * d] = -z
    return R


def shape_error_np(q: np.ndarray, edges, distances) -> np.ndarray:
    """|e| with e_k = |q_i - q_j|^2 - d_k^2, for q of shape (..., n, d)."""
    edges = np.asarray(edges)
    z = q[..., edges[:, 0], :] - q[..., edges[:, 1], :]
    e = (z**2).sum(-1) - np.asarray(distances) ** 2
    return np.linalg.norm(e, axis=-1)


def disagreement_np(v: np.ndarray) -> np.ndarray:
    """|delta| with delta_i = v_i - mean(v), for v of shape (..., n, d)."""
    delta = v - v.mean(-2, keepdims=True)
    return np.sqrt((delta**2).sum(axis=(-2, -1)))


def nominal_accel_np(q, v, edges, distances, k_v, k_e) -> np.ndarray:
    """u = -k_v (L (x) I_d) v - k_e R(z)^T e for one state q, v (n, d), per-edge gradients.

    The shape term is the gradient of k_e * sum_k 1/4 (|z_k|^2 - d_k^2)^2, written edge by edge.
    """
    n, d = q.shape
    L = laplacian_np(edges, n)
    u = -k_v * (np.kron(L, np.eye(d)) @ v.reshape(-1)).reshape(n, d)
    for (i, j), dk in zip(np.asarray(edges), np.asarray(distances), strict=True):
        z = q[i] - q[j]
        e = z @ z - dk**2
        u[i] -= k_e * e * z
        u[j] += k_e * e * z
    return u


# ------------------------------------------------------------------ paper Section 5
def _zeros(v):
    return np.zeros_like(v)


def f_cohesion(v):
    """Section 5, 3 agents in 2D, losses in cohesion: agents 1 and 3."""
    f = _zeros(v)
    f[..., 0, 0] = -300 * np.sin(0.01 * v[..., 0, 1]) - 50
    f[..., 0, 1] = -300
    f[..., 2, 0] = 300 * np.sin(0.01 * v[..., 2, 1])
    f[..., 2, 1] = 300
    return f


def f_alignment(v):
    """Section 5, 3 agents in 2D, losses in alignment: agent 1."""
    f = _zeros(v)
    f[..., 0, 0] = -300 * np.sin(0.01 * v[..., 0, 1]) - 100
    f[..., 0, 1] = -300 * np.sin(0.01 * v[..., 0, 0]) - 100
    return f


def f_alignment200(v):
    """Section 5, 3 agents in 2D, the variant of Fig. 2b: agent 1 ("v_{1,X}" read as v_{1,x})."""
    f = _zeros(v)
    f[..., 0, 0] = -200 * np.sin(0.01 * v[..., 0, 1])
    f[..., 0, 1] = -200 * np.sin(0.01 * v[..., 0, 0])
    return f


def f_separation(v):
    """Section 5, 3 agents in 2D, separation: agents 2 and 3 (f_2 reads agent 2's own velocity:
    the agents' model is f_i(q_i, v_i))."""
    f = _zeros(v)
    f[..., 1, 0] = -30 * np.sin(0.01 * v[..., 1, 1])
    f[..., 1, 1] = 100 * np.sin(0.01 * v[..., 1, 0]) + 50
    f[..., 2, 0] = -300 * np.sin(0.01 * v[..., 2, 0]) - 200
    f[..., 2, 1] = 300
    return f


def f_six(v):
    """Section 5, 6 agents in 2D: agents 1, 3 and 4."""
    f = _zeros(v)
    f[..., 0, 0] = 300 * np.sin(0.2 * v[..., 0, 1])
    f[..., 0, 1] = -200
    f[..., 2, 0] = 300 * np.sin(0.2 * v[..., 2, 1])
    f[..., 2, 1] = -200
    f[..., 3, 0] = -300 * np.sin(0.2 * v[..., 3, 1])
    f[..., 3, 1] = 300 * np.cos(0.2 * v[..., 3, 0])
    return f


def f_tetra(v):
    """Section 5, 4 agents in 3D: agents 1 and 3."""
    f = _zeros(v)
    f[..., 0, 0] = 300 * np.sin(0.2 * v[..., 0, 1])
    f[..., 0, 1] = 300 * np.cos(0.2 * v[..., 0, 0])
    f[..., 0, 2] = 10
    f[..., 2, 0] = 300 * np.sin(0.2 * v[..., 2, 1])
    f[..., 2, 1] = -200
    f[..., 2, 2] = 300 * np.sin(0.2 * v[..., 2, 1])
    return f


#: name -> (closed form f(v) on (..., n, d), graph it belongs to, n, d)
PAPER_DISTURBANCES = {
    "cohesion": (f_cohesion, "triangle", 3, 2),
    "alignment": (f_alignment, "triangle", 3, 2),
    "alignment200": (f_alignment200, "triangle", 3, 2),
    "separation": (f_separation, "triangle", 3, 2),
    "six": (f_six, "six", 6, 2),
    "tetra": (f_tetra, "tetra", 4, 3),
}
