"""The flocking law, eq. (control-law), computed edge-locally and batched over (B, n, d).

    u = -k_v script-L v - k_e R(z)^T e(z) - f_hat(q, v) - mu(rho | p, D_m)

The loop's state is agent-major, x of shape (n, B, 2, d) holding [q, v], so that the edge
gathers and scatters below move whole rows. With w_k = k_v (v_i - v_j) + k_e e_k z_k on edge
k = (i, j), both feedback terms are the incidence matrix applied to w:
script-L v = (B (x) I) (B (x) I)^T v and R^T e = (B (x) I) D(z) e, so that
-u - f_hat - mu = (B (x) I) w. Agent i thus uses only its neighbours' relative states and its
own model (Remark after Theorem thmain). The product with B is two `index_add_` calls over the
edge list: no dense n x n (or n x |E|) matrix is formed.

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

__all__ = [
    "FlockingController",
    "EdgeOperator",
    "closed_loop",
    "to_agent_major",
    "from_agent_major",
]

MODELS = ("none", "oracle")


class EdgeOperator:
    """(B (x) I_d)^T and (B (x) I_d) as row gathers and scatters over the edge list.

    Works on agent-major tensors (n, ...): a gather or scatter then moves whole contiguous rows,
    the fastest form of ``index_select``/``index_add_`` on the CPU and the GPU.
    """

    def __init__(self, edges: torch.Tensor, n: int, device="cpu"):
        self.n = n
        self.tail = edges[:, 0].to(device=device, dtype=torch.long).contiguous()
        self.head = edges[:, 1].to(device=device, dtype=torch.long).contiguous()

    def diff(self, x: torch.Tensor) -> torch.Tensor:
        """(B (x) I)^T x for x of shape (n, ...): x_tail - x_head, shape (E, ...)."""
        return x.index_select(0, self.tail).sub_(x.index_select(0, self.head))

    def apply(self, w: torch.Tensor, out: torch.Tensor | None = None, alpha: float = 1.0):
        """out + alpha (B (x) I) w for w of shape (E, ...): tail edges minus head edges.

        ``out`` (n, ...) is updated in place; a zero tensor when None.
        """
        w2 = w.reshape(w.shape[0], -1)
        o2 = w2.new_zeros(self.n, w2.shape[1]) if out is None else out.view(self.n, -1)
        o2.index_add_(0, self.tail, w2, alpha=alpha)
        o2.index_add_(0, self.head, w2, alpha=-alpha)
        return o2.view(self.n, *w.shape[1:])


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
        self.d2_col = (graph.distances**2).to(dtype=dtype, device=device).unsqueeze(1)

    # ---------------------------------------------------------------- feedback terms
    def edge_weights(self, x: torch.Tensor) -> torch.Tensor:
        """w_k = k_v (v_i - v_j) + k_e e_k z_k for the agent-major state x (n, B, 2, d).

        Returns (E, B, d).
        """
        dz = self.ops.diff(x)  # (E, B, 2, d): z_k and the relative velocity
        z, dv = dz[:, :, 0], dz[:, :, 1]
        e = torch.linalg.vecdot(z, z).sub_(self.d2_col)  # eq. (e_k), (E, B)
        # k_v (dv + (k_e / k_v) e z): no in-place op on a view that autograd needs
        return torch.addcmul(dv, e.unsqueeze(-1), z, value=self.k_e / self.k_v).mul_(self.k_v)

    def feedback(self, x: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
        """-k_v script-L v - k_e R(z)^T e(z) for x (n, B, 2, d) -> (n, B, d).

        With ``out`` (n, B, d, contiguous), the feedback is added to it in place.
        """
        return self.ops.apply(self.edge_weights(x), out, alpha=-1.0)

    def compensation(self, x: torch.Tensor, f: torch.Tensor | None) -> torch.Tensor | None:
        """f_hat + mu at the agent-major state x (n, B, 2, d), given the true force f (n, B, d)
        where the oracle needs it. Returns (n, B, d) or None."""
        c = f if self.model == "oracle" else None
        if self.learn:
            q, v = x[:, :, 0].transpose(0, 1), x[:, :, 1].transpose(0, 1)  # (B, n, d) views
            mu = self.learner.mean(q, v).transpose(0, 1)
            c = mu if c is None else c + mu
        return c

    def __call__(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """u(q, v) for q, v of shape (B, n, d) -> (B, n, d)."""
        x = to_agent_major(q, v)
        f = self.disturbance.from_state(x) if self.model == "oracle" else None
        u = self.feedback(x)
        c = self.compensation(x, f)
        return (u if c is None else u - c).transpose(0, 1)


def closed_loop(controller: FlockingController, disturbance: Disturbance | None):
    """The vector field of eq. (double) under the law: x' = [v, u + f] for x = [q, v].

    Returns ``field(t, x, args)`` on agent-major stacked states x of shape (n, B, 2, d), as the
    integrator wants. v' = f - (f_hat + mu) - (B (x) I) w is accumulated into one buffer: the
    plant's f, minus the controller's compensation, plus its feedback, scattered in place.
    """

    def field(t, x, args=None):
        if disturbance is not None:
            acc = disturbance.from_state(x)  # a fresh tensor, ours to update in place
        else:
            acc = torch.zeros_like(x[:, :, 1], memory_format=torch.contiguous_format)
        c = controller.compensation(x, acc if controller.model == "oracle" else None)
        if c is not None:
            acc = acc - c
        controller.feedback(x, out=acc)
        return torch.stack((x[:, :, 1], acc), 2)

    return field


def to_agent_major(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Stack q, v of shape (B, n, d) into the loop's agent-major state x of shape (n, B, 2, d)."""
    return torch.stack((q, v), 2).transpose(0, 1).contiguous()


def from_agent_major(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(q, v) of shape (B, n, d), as views of the agent-major state x (n, B, 2, d)."""
    return x[:, :, 0].transpose(0, 1), x[:, :, 1].transpose(0, 1)
