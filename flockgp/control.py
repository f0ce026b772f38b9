"""The flocking law of Theorem 1, eq. (17), computed edge-locally over the agent-major state.

    u = -k_v script-L v - k_e R(z)^T e(z) - f_hat(q, v) - mu(rho | p, D_m)

The loop's state is x of shape (n, B, 2, d) holding [q, v] (:mod:`flockgp.layout`). With
w_k = k_v (v_i - v_j) + k_e e_k z_k on edge k = (i, j), both feedback terms are the incidence
matrix applied to w: script-L v = (B (x) I) (B (x) I)^T v and R^T e = (B (x) I) D(z) e, so the
feedback is -(B (x) I) w, two ``index_add_`` calls over the edge list and no dense n x n (or
n x |E|) matrix. Agent i thus uses only its neighbours' relative states and its own model (the
Remark after Theorem 1).

A controller is a prior model f_hat (:mod:`flockgp.priors`: none, the oracle, or a callable)
plus an optional learner whose posterior mean is mu. :meth:`FlockingController.act` is the one
place that computes u; the vector field, the recorder and ``__call__`` all call it.
"""

from __future__ import annotations

import math
import re

import torch
from torch import Tensor

from flockgp.disturbances import Disturbance
from flockgp.errors import ParameterError, check_count, check_device, check_positive
from flockgp.graphs import Framework
from flockgp.layout import batch_major, to_agent_major
from flockgp.priors import Oracle, make_prior

#: a controller's name, which names its folder in a run dir (``compare/<name>/``)
CONTROLLER_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]*")

__all__ = ["CONTROLLER_NAME", "EdgeOperator", "FlockingController", "closed_loop"]


class EdgeOperator:
    """(B (x) I_d)^T and (B (x) I_d) as row gathers and scatters over the edge list.

    Works on agent-major tensors (n, ...): a gather or scatter then moves whole contiguous rows,
    the access pattern that ``index_select``/``index_add_`` handle best.

    Args:
        edges: (E, 2) ordered pairs (tail, head) of 0-based agent indices.
        n: the number of agents.
        device: where the index tensors live.
    """

    def __init__(self, edges: Tensor, n: int, device="cpu"):
        self.n = n
        self.tail = edges[:, 0].to(device=device, dtype=torch.long).contiguous()
        self.head = edges[:, 1].to(device=device, dtype=torch.long).contiguous()

    def diff(self, x: Tensor) -> Tensor:
        """(B (x) I)^T x: the difference x_tail - x_head along every edge.

        Args:
            x: an agent-major tensor (n, ...), e.g. the state (n, B, 2, d).

        Returns:
            (E, ...), a new tensor.
        """
        return x.index_select(0, self.tail).sub_(x.index_select(0, self.head))

    def apply(self, w: Tensor, out: Tensor | None = None, alpha: float = 1.0) -> Tensor:
        """out + alpha (B (x) I) w: each edge's w added to its tail and subtracted from its head.

        Args:
            w: per-edge values (E, ...).
            out: the agent-major tensor (n, ...) to update in place, contiguous; None: zeros.
            alpha: the factor on (B (x) I) w.

        Returns:
            ``out`` (n, ...), updated (a new tensor where ``out`` is None).
        """
        w2 = w.reshape(w.shape[0], -1)
        o2 = w2.new_zeros(self.n, w2.shape[1]) if out is None else out.view(self.n, -1)
        o2.index_add_(0, self.tail, w2, alpha=alpha)
        o2.index_add_(0, self.head, w2, alpha=-alpha)
        return o2.view(self.n, *w.shape[1:])


class FlockingController:
    """u = -k_v script-L v - k_e R(z)^T e(z) - f_hat(q, v) - mu(p), eq. (17).

    Args:
        graph: the :class:`flockgp.graphs.Framework` (its edges and desired distances d_k).
        k_v: velocity-consensus gain (the alignment term), > 0.
        k_e: shape gain on the potential V_k = 1/4 (|z_k|^2 - d_k^2)^2, > 0. The paper uses
            k_v = k_e = 1; at its distances of ~300 that loop is extremely stiff, so the
            defaults in conf/controller scale k_e ~ 1/d^2 (docs/results.md).
        prior: f_hat: None or "none" (f_hat = 0), "oracle" (f_hat = f, the plant's
            ``disturbance``), a callable f_hat(q, v) on (B, n, d) tensors, or any prior of
            :mod:`flockgp.priors` (a learned model saved by another run among them).
        learner: a :class:`flockgp.gp.GPLearner` whose posterior mean is mu, or None.
        disturbance: the plant's force (needed by the oracle only).
        name: label in results and figures; default from the model: learning, nominal, known
            (the oracle prior: the paper's "known model"), prior.

    The states' batch size, dtype and device bind once, when a run starts (:meth:`bind`,
    which :func:`flockgp.simulate.simulate` calls), and with them the learner's shapes.
    Called as ``controller(q, v)`` on batch-major q, v (B, n, d) it returns u (B, n, d).

    Raises:
        ParameterError: naming the argument at fault: a graph that is not a Framework, gains
            that are not positive (or whose ratio k_e / k_v overflows), a prior
            (:func:`flockgp.priors.make_prior`) or learner of another kind, an empty name.
    """

    def __init__(
        self,
        graph: Framework,
        *,
        k_v: float = 1.0,
        k_e: float = 2.0e-5,
        prior=None,
        learner=None,
        disturbance: Disturbance | None = None,
        name: str | None = None,
    ):
        if not isinstance(graph, Framework):
            raise ParameterError(
                "graph", graph, "must be a Framework (flockgp.framework, henneberg)"
            )
        self.k_v = check_positive("k_v", k_v)
        self.k_e = check_positive("k_e", k_e)
        if not self.k_e / self.k_v < math.inf:
            raise ParameterError("k_v", k_v, f"is too small against k_e={k_e}: k_e / k_v overflows")
        self.prior = self._prior = make_prior(prior, disturbance)
        if learner is not None and not hasattr(learner, "measure"):
            raise ParameterError("learner", learner, "must be a GPLearner or None")
        self.learner = learner
        if name is None:
            name = (
                "learning"
                if learner is not None
                else "nominal"
                if self.prior is None
                else ("known" if isinstance(self.prior, Oracle) else "prior")
            )
        if not isinstance(name, str) or not CONTROLLER_NAME.fullmatch(name) or name == "..":
            raise ParameterError(
                "name", name, "must be a name of letters, digits and _ . + - (it names a folder)"
            )
        self.name = name
        self.graph = graph
        self.batch: int | None = None

    def bind(self, batch: int, dtype: torch.dtype = torch.float64, device="cpu"):
        """Bind to states of ``batch`` members of ``dtype`` on ``device``.

        Builds the edge operator, the desired distances and the learner's GPs
        (:meth:`flockgp.gp.GPLearner.bind`) and binds a prior that binds (a learned one).
        Binding again to the same batch, dtype and device does nothing; a controller without
        a learner may rebind to another.

        Args:
            batch: B, the batch members.
            dtype: the states' floating dtype.
            device: the states' device.

        Returns:
            self.

        Raises:
            ParameterError: ``batch``, for a count that is not positive, or for another batch,
                dtype or device once a controller with a learner is bound; ``device``, for
                one that is not the CPU or an available CUDA device.
        """
        batch = check_count("batch", batch)
        device = check_device("device", device)  # "cuda" is "cuda:0"
        if self.batch is not None:
            if (batch, dtype, device) == (self.batch, self.dtype, self.device):
                return self
            if self.learner is not None:
                raise ParameterError(
                    "batch",
                    batch,
                    f"the controller {self.name!r} and its learner are bound to batch {self.batch}",
                )
        graph = self.graph
        self.ops = EdgeOperator(graph.edges, graph.n, device)
        self.d2_col = (graph.distances**2).to(dtype=dtype, device=device).unsqueeze(1)
        if self.learner is not None:
            self.learner.bind(graph.n, batch, graph.dim, dtype=dtype, device=device)
        if hasattr(self._prior, "bind"):  # a learned prior: its GPs for this batch, a copy
            self.prior = self._prior.bind(graph.n, batch, graph.dim, dtype=dtype, device=device)
        self.batch, self.dtype, self.device = batch, dtype, device
        return self

    def edge_weights(self, x: Tensor) -> Tensor:
        """The edge terms of the feedback, w_k = k_v (v_i - v_j) + k_e e_k z_k.

        Args:
            x: agent-major state (n, B, 2, d) (a bound controller).

        Returns:
            w (E, B, d); the feedback is -(B (x) I) w.
        """
        dz = self.ops.diff(x)  # (E, B, 2, d): z_k and the relative velocity
        z, dv = dz[:, :, 0], dz[:, :, 1]
        e = torch.linalg.vecdot(z, z).sub_(self.d2_col)  # e_k, eq. (2), (E, B)
        # k_v (dv + (k_e / k_v) e z): no in-place op on a view that autograd needs
        return torch.addcmul(dv, e.unsqueeze(-1), z, value=self.k_e / self.k_v).mul_(self.k_v)

    def compensation(
        self, x: Tensor, f: Tensor | None = None, with_std: bool = False
    ) -> tuple[Tensor | None, Tensor | None]:
        """The compensation f_hat + mu of eq. (17) at x, and the posterior std of mu.

        Args:
            x: agent-major state (n, B, 2, d).
            f: the plant's force at x (n, B, d) where the caller has it (the oracle reuses
                it); None: evaluated where needed.
            with_std: also evaluate the std of mu (O(m^2) per GP, against the mean's O(m)).

        Returns:
            tuple: (f_hat + mu, std), each (n, B, d), or None where there is no such term (no
            prior and no learner; no learner or ``with_std`` false).
        """
        comp = None if self.prior is None else self.prior.at(x, f)
        std = None
        if self.learner is not None:
            if with_std:
                mu, std = self.learner.mean_std(x)
            else:
                mu = self.learner.mean(x)
            comp = mu if comp is None else comp + mu
        return comp, std

    def act(
        self, x: Tensor, f: Tensor | None = None, *, out: Tensor | None = None, with_std=False
    ) -> tuple[Tensor, Tensor | None, Tensor | None]:
        """The control u of eq. (17) at the agent-major state x.

        An unbound controller binds to x's batch, dtype and device (:meth:`bind`).

        Args:
            x: agent-major state (n, B, 2, d).
            f: the plant's force at x (n, B, d) where the caller has it (the oracle reuses it).
            out: (n, B, d), contiguous: u is added to it in place and it is returned; the
                vector field passes the plant's force there, so that v' = f + u forms in one
                buffer. None: u in a new tensor.
            with_std: also return the posterior std of mu.

        Returns:
            tuple: (u, f_hat + mu, std), u (n, B, d) (``out`` where given), the compensation and
            the std (n, B, d), or None as in :meth:`compensation`.
        """
        if self.batch is None or (
            self.learner is None
            and (x.shape[1] != self.batch or x.dtype != self.dtype or x.device != self.device)
        ):
            self.bind(x.shape[1], x.dtype, x.device)
        comp, std = self.compensation(x, f, with_std)
        if out is None:
            out = torch.zeros_like(x[:, :, 1], memory_format=torch.contiguous_format)
        if comp is not None:
            out = out - comp if comp is out else out.sub_(comp)
        self.ops.apply(self.edge_weights(x), out, alpha=-1.0)
        return out, comp, std

    def learning_target(self, x: Tensor, f: Tensor) -> Tensor:
        """The GPs' target y = v' - f_hat - u (Section 3) at x, with v' = u + f.

        Args:
            x: agent-major state (n, B, 2, d).
            f: the plant's force at x (n, B, d).

        Returns:
            The residual rho = f - f_hat of eq. (8), (n, B, d) (``f`` itself without a prior).
        """
        return f if self.prior is None else f - self.prior.at(x, f)

    def __call__(self, q: Tensor, v: Tensor) -> Tensor:
        """u(q, v) for batch-major q, v (B, n, d) -> (B, n, d).

        Binds the controller to the states' batch, dtype and device on first use.

        Raises:
            TypeError: q or v not a tensor.
            ParameterError: ``q`` or ``v``, for a shape other than (B, n, d), a dtype that is
                not floating, q and v that differ, or (with a learner) states other than the
                bound batch, dtype and device.
        """
        fw = self.graph
        for name, t in (("q", q), ("v", v)):
            if not isinstance(t, Tensor):
                raise TypeError(
                    f"FlockingController: {name} must be a tensor, got {type(t).__name__}"
                )
            if t.dim() != 3 or tuple(t.shape[1:]) != (fw.n, fw.dim) or not t.is_floating_point():
                raise ParameterError(
                    name,
                    f"a {t.dtype} tensor of shape {tuple(t.shape)}",
                    f"must be floating, of shape (B, {fw.n}, {fw.dim})",
                )
        if q.shape != v.shape or q.dtype != v.dtype:
            raise ParameterError(
                "v",
                f"shape {tuple(v.shape)}, {v.dtype}",
                f"must match q's {tuple(q.shape)}, {q.dtype}",
            )
        if self.batch is None or self.learner is None:
            self.bind(q.shape[0], q.dtype, q.device)
        elif (q.shape[0], q.dtype, q.device) != (self.batch, self.dtype, self.device):
            raise ParameterError(
                "q",
                f"{q.shape[0]} members, {q.dtype}, {q.device}",
                f"the controller is bound to {self.batch} members, {self.dtype}, {self.device}",
            )
        u, _, _ = self.act(to_agent_major(q, v))
        return batch_major(u)


def closed_loop(controller: FlockingController, disturbance: Disturbance | None):
    """The vector field of eq. (6) under the law: x' = [v, u + f] for x = [q, v].

    The plant's ``disturbance`` is the one truth for the oracle: a controller whose prior is
    the oracle of another disturbance is refused.

    Args:
        controller: the law.
        disturbance: the plant's force f; None: f = 0.

    Returns:
        ``field(t, x, args=None)`` -> dx/dt (n, B, 2, d) on agent-major states x
        (n, B, 2, d), as :func:`flockgp.integrate.odeint_rk4` takes it (autonomous: t and
        args are unused).

    Raises:
        ValueError: an oracle prior of another disturbance than the plant's.
    """
    if isinstance(controller.prior, Oracle) and controller.prior.disturbance is not disturbance:
        raise ValueError("closed_loop: the oracle's disturbance is not the plant's")

    def field(t, x, args=None):
        if disturbance is not None:
            acc = disturbance.from_state(x)  # a fresh tensor, ours to update in place
        else:
            acc = torch.zeros_like(x[:, :, 1], memory_format=torch.contiguous_format)
        acc, _, _ = controller.act(x, acc, out=acc)
        return torch.stack((x[:, :, 1], acc), 2)

    return field
