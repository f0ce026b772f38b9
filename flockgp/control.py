"""The flocking law, eq. (control-law), computed edge-locally and batched over (B, n, d).

    u = -k_v script-L v - k_e R(z)^T e(z) - f_hat(q, v) - mu(rho | p, D_m)

With w_k = k_v (v_i - v_j) + k_e e_k z_k on edge k = (i, j), both feedback terms are the
incidence matrix applied to w: script-L v = (B (x) I) (B (x) I)^T v and
R^T e = (B (x) I) D(z) e, so -u - f_hat - mu = (B (x) I) w. Agent i thus uses only its
neighbours' relative states and its own model (Remark after Theorem thmain). The product with
B is two `index_add_` calls over the edge list: no dense n x n (or n x |E|) matrix is formed.

Controllers (the `controller` config group):
    nominal   f_hat = mu = 0                                 (the paper's "unknown model")
    oracle    f_hat = f, the true disturbance                (the paper's "known model")
    learning  mu = posterior mean of the per-agent GPs       (Theorem thmain)
"""

from __future__ import annotations

import torch

from flockgp.disturbances import Disturbance
from flockgp.errors import FlockConfigError, check_positive
from flockgp.graphs import Framework

__all__ = ["FlockingController", "EdgeOperator", "closed_loop"]

MODELS = ("none", "oracle")


class EdgeOperator:
    """Gather/scatter along the edge list: (B (x) I_d)^T and (B (x) I_d) as index operations."""

    def __init__(self, edges: torch.Tensor, n: int, device="cpu"):
        self.n = n
        self.tail = edges[:, 0].to(device=device, dtype=torch.long).contiguous()
        self.head = edges[:, 1].to(device=device, dtype=torch.long).contiguous()

    def diff(self, x: torch.Tensor, dim: int = -2) -> torch.Tensor:
        """(B (x) I)^T x along ``dim``: x_tail - x_head for each edge."""
        return x.index_select(dim, self.tail) - x.index_select(dim, self.head)

    def apply(self, w: torch.Tensor) -> torch.Tensor:
        """(B (x) I) w: sum of w_k over edges with tail i minus those with head i."""
        out = w.new_zeros(w.shape[0], self.n, w.shape[-1])
        out.index_add_(1, self.tail, w)
        out.index_add_(1, self.head, w, alpha=-1)
        return out


class FlockingController:
    """u = -k_v script-L v - k_e R(z)^T e(z) - f_hat(q, v) - mu(p), eq. (control-law).

    Args:
        k_v: velocity-consensus gain (alignment term).
        k_e: shape gain on the potential V_k = 1/4 (|z_k|^2 - d_k^2)^2. The paper uses
            k_v = k_e = 1; at its distances of ~300 that loop is extremely stiff, so the
            defaults in conf/controller scale k_e ~ 1/d^2 (see README).
        model: "none" (f_hat = 0) or "oracle" (f_hat = f, the true disturbance).
        learn: whether mu comes from a learner (the `learning` controller).
        graph, disturbance, learner: completed at run time (Hydra ``_partial_``).
    """

    def __init__(
        self,
        k_v: float = 1.0,
        k_e: float = 2.0e-5,
        model: str = "none",
        learn: bool = False,
        name: str | None = None,
        *,
        graph: Framework,
        disturbance: Disturbance | None = None,
        learner=None,
        dtype: torch.dtype = torch.float64,
        device: str | torch.device = "cpu",
    ):
        if model not in MODELS:
            raise FlockConfigError("controller.model", model, f"must be one of {list(MODELS)}")
        self.k_v = check_positive("controller.k_v", k_v)
        self.k_e = check_positive("controller.k_e", k_e)
        self.model, self.learn = model, bool(learn)
        self.name = name or ("learning" if learn else model if model != "none" else "nominal")
        self.graph = graph
        self.disturbance = disturbance
        self.learner = learner
        if self.learn and learner is None:
            raise FlockConfigError("controller.learn", True, "needs a learner (the gp group)")
        self.ops = EdgeOperator(graph.edges, graph.n, device)
        self.d2 = (graph.distances**2).to(dtype=dtype, device=device)

    # ---------------------------------------------------------------- feedback terms
    def edge_weights(self, x: torch.Tensor) -> torch.Tensor:
        """w_k = k_v (v_i - v_j) + k_e e_k z_k for the stacked state x (B, 2, n, d) -> (B,E,d)."""
        dz = self.ops.diff(x)  # (B, 2, E, d): z_k and the relative velocity
        z, dv = dz[:, 0], dz[:, 1]
        e = (z * z).sum(-1).sub_(self.d2)  # eq. (e_k)
        return torch.addcmul(dv.mul_(self.k_v), e.unsqueeze_(-1), z, value=self.k_e)

    def feedback(self, x: torch.Tensor) -> torch.Tensor:
        """-k_v script-L v - k_e R(z)^T e(z) for x (B, 2, n, d) -> (B, n, d)."""
        return self.ops.apply(self.edge_weights(x)).neg_()

    def compensation(self, x: torch.Tensor, f: torch.Tensor | None) -> torch.Tensor | None:
        """f_hat + mu at the state x, given the true force f where the oracle needs it."""
        c = f if self.model == "oracle" else None
        if self.learn:
            mu = self.learner.mean(x[:, 0], x[:, 1])
            c = mu if c is None else c + mu
        return c

    def __call__(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """u(q, v), shapes (B, n, d)."""
        x = torch.stack((q, v), 1)
        f = self.disturbance.from_state(x) if self.model == "oracle" else None
        u = self.feedback(x)
        c = self.compensation(x, f)
        return u if c is None else u - c


def closed_loop(controller: FlockingController, disturbance: Disturbance | None):
    """The vector field of eq. (double) under the law: x' = [v, u + f] for x = [q, v].

    Returns ``field(t, x, args)`` on stacked states of shape (B, 2, n, d), as the integrator
    wants. The oracle's f_hat is subtracted in u and f added back by the plant, as written.
    """

    def field(t, x, args=None):
        f = disturbance.from_state(x) if disturbance is not None else None
        u = controller.feedback(x)
        c = controller.compensation(x, f)
        if c is not None:
            u = u - c
        acc = u if f is None else u + f
        return torch.stack((x[:, 1], acc), 1)

    return field
