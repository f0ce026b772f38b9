"""Unknown per-agent forces f_i(q_i, v_i) of eq. (double), batched as (B, n, d).

A disturbance is a sum of terms, given per agent and per axis, so that new ones are written in
yaml without code:

    agents:                 # keys are the paper's 1-based agent numbers
      1:
        x: [{fn: sin, of: v_y, amp: -300, freq: 0.01}, {const: -50}]
        y: [{const: -300}]

Term kinds, each adding to f_{i,axis}:
    {fn: sin|cos, of: <q_x|q_y|q_z|v_x|v_y|v_z>, amp: A, freq: w, offset: c}  A*sin(w*s) + c
    {const: c}                                                                 c
    {drag: c}                                                                  -c * v_{i,axis}
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch

from flockgp.errors import FlockConfigError

__all__ = ["Disturbance", "COMPONENTS"]

AXES = {"x": 0, "y": 1, "z": 2}
#: state components a term may read: position or velocity of the agent itself, per axis.
COMPONENTS = {f"{s}_{a}": (si, ai) for si, s in enumerate("qv") for a, ai in AXES.items()}


class Disturbance:
    """f(q, v) = sum of sinusoidal, constant and drag terms, eq. (double).

    Call with q, v of shape (B, n, d) -> (B, n, d), or, in the simulation loop, with the
    agent-major stacked state x of shape (n, B, 2, d) through :meth:`from_state` -> (n, B, d).
    """

    def __init__(self, agents: Mapping | None = None, name: str = "custom"):
        self.name = name
        self.spec = {} if agents is None else {int(k): v for k, v in dict(agents).items()}
        for k in self.spec:
            if k < 1:
                raise FlockConfigError(f"disturbance.agents.{k}", k, "agents are numbered from 1")
        self._bound = None
        self.n = self.dim = None

    # ------------------------------------------------------------------ compile to tensors
    def bind(self, n: int, dim: int, dtype=torch.float64, device="cpu") -> Disturbance:
        """Compile the terms into index and coefficient tensors for n agents in R^dim."""
        src, dst, amp, freq, phase = [], [], [], [], []
        const = torch.zeros(n, dim, dtype=dtype)
        drag = torch.zeros(n, dim, dtype=dtype)
        for agent, axes in self.spec.items():
            i = agent - 1
            if i >= n:
                raise FlockConfigError(
                    f"disturbance.agents.{agent}", agent, f"the graph has only {n} agents"
                )
            for axis, terms in dict(axes).items():
                key = f"disturbance.agents.{agent}.{axis}"
                if axis not in AXES or AXES[axis] >= dim:
                    raise FlockConfigError(key, axis, f"axis must be one of {list(AXES)[:dim]}")
                a = AXES[axis]
                if isinstance(terms, Mapping) or not isinstance(terms, Sequence):
                    terms = [terms]
                for term in terms:
                    term = dict(term)
                    if "const" in term:
                        const[i, a] += float(term["const"])
                    elif "drag" in term:
                        drag[i, a] += float(term["drag"])
                    elif term.get("fn") in ("sin", "cos"):
                        of = term.get("of")
                        if of not in COMPONENTS or COMPONENTS[of][1] >= dim:
                            raise FlockConfigError(f"{key}.of", of, "unknown state component")
                        s, c = COMPONENTS[of]
                        src.append((i, s, c))
                        dst.append((i, a))
                        amp.append(float(term.get("amp", 1.0)))
                        freq.append(float(term.get("freq", 1.0)))
                        phase.append(math.pi / 2 if term["fn"] == "cos" else 0.0)
                        const[i, a] += float(term.get("offset", 0.0))
                    else:
                        raise FlockConfigError(
                            key, term, "a term is {fn: sin|cos, of, amp, freq}, {const} or {drag}"
                        )

        self.n, self.dim, self.dtype, self.device = n, dim, dtype, torch.device(device)
        # term k reads component (i_k, s_k, c_k) of the state and adds to f[i_k, a_k]
        self._terms = (src, dst, amp, freq, phase)
        self._const = const.to(device).unsqueeze(1)  # (n, 1, d), broadcast over the batch
        self._drag = drag.to(device).unsqueeze(1) if bool(drag.any()) else None
        self._per_batch: dict[int, tuple] = {}
        self._bound = True
        return self

    def _indices(self, B: int) -> tuple:
        """Flat gather/scatter indices into the agent-major (n, B, 2, d) state, for batch B."""
        if B not in self._per_batch:
            src, dst, amp, freq, phase = self._terms
            d = self.dim
            b = torch.arange(B)
            i_s, s_s, c_s = torch.tensor(src, dtype=torch.long).reshape(-1, 3).T
            i_d, a_d = torch.tensor(dst, dtype=torch.long).reshape(-1, 2).T
            flat_src = (((i_s[:, None] * B + b) * 2 + s_s[:, None]) * d + c_s[:, None]).reshape(-1)
            flat_dst = ((i_d[:, None] * B + b) * d + a_d[:, None]).reshape(-1)

            def rep(x):
                return torch.tensor(x, dtype=self.dtype).repeat_interleave(B).to(self.device)

            self._per_batch[B] = (
                flat_src.to(self.device),
                flat_dst.to(self.device),
                rep(amp),
                rep(freq),
                rep(phase),
                self._const.expand(self.n, B, d).contiguous(),
            )
        return self._per_batch[B]

    # ------------------------------------------------------------------ evaluation
    def from_state(self, x: torch.Tensor) -> torch.Tensor:
        """f for the agent-major stacked state x = [q, v] of shape (n, B, 2, d) -> (n, B, d).

        Always returns a new contiguous tensor, which the caller may update in place.
        """
        if self._bound is None:
            self.bind(x.shape[0], x.shape[-1], x.dtype, x.device)
        B = x.shape[1]
        src, dst, amp, freq, phase, const = self._indices(B)
        f = const.clone()  # (n, B, d), a fresh copy of the constant terms
        if self._terms[0]:
            s = x.reshape(-1).index_select(0, src)
            w = torch.sin(torch.addcmul(phase, freq, s)).mul_(amp)
            f.view(-1).index_add_(0, dst, w)
        if self._drag is not None:
            f = f.addcmul_(self._drag, x[:, :, 1], value=-1.0)
        return f

    def __call__(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """f(q, v) with q, v of shape (B, n, d) -> (B, n, d)."""
        if self._bound is None or (self.n, self.dim) != (q.shape[-2], q.shape[-1]):
            self.bind(q.shape[-2], q.shape[-1], q.dtype, q.device)
        x = torch.stack((q, v), 2).transpose(0, 1).contiguous()
        return self.from_state(x).transpose(0, 1)

    @property
    def disturbed_agents(self) -> list[int]:
        """0-based indices of the agents with at least one term."""
        return sorted(k - 1 for k in self.spec)

    def __repr__(self) -> str:
        return f"Disturbance(name={self.name!r}, agents={sorted(self.spec)})"
