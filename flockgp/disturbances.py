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

    Call with q, v of shape (B, n, d), or with the stacked state x of shape (B, 2, n, d)
    through :meth:`from_state`; returns (B, n, d).
    """

    def __init__(self, agents: Mapping | None = None, name: str = "custom"):
        self.name = name
        self.spec = {} if agents is None else {int(k): v for k, v in dict(agents).items()}
        for k in self.spec:
            if k < 1:
                raise FlockConfigError(f"disturbance.agents.{k}", k, "agents are numbered from 1")
        self._bound: tuple | None = None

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
                        src.append((s * n + i) * dim + c)
                        dst.append(i * dim + a)
                        amp.append(float(term.get("amp", 1.0)))
                        freq.append(float(term.get("freq", 1.0)))
                        phase.append(math.pi / 2 if term["fn"] == "cos" else 0.0)
                        const[i, a] += float(term.get("offset", 0.0))
                    else:
                        raise FlockConfigError(
                            key, term, "a term is {fn: sin|cos, of, amp, freq}, {const} or {drag}"
                        )

        def t(x, dt=dtype):
            return torch.tensor(x, dtype=dt, device=device)

        self.n, self.dim = n, dim
        self._src = t(src, torch.long)
        self._dst = t(dst, torch.long)
        self._amp, self._freq, self._phase = t(amp), t(freq), t(phase)
        self._const = const.to(device).reshape(n * dim)
        self._drag = drag.to(device) if bool(drag.any()) else None
        self._has_wave = len(src) > 0
        self._bound = (n, dim, dtype, torch.device(device))
        return self

    # ------------------------------------------------------------------ evaluation
    def from_state(self, x: torch.Tensor) -> torch.Tensor:
        """f for the stacked state x = [q, v] of shape (B, 2, n, d) -> (B, n, d)."""
        B = x.shape[0]
        f = self._const.expand(B, -1)
        if self._has_wave:
            s = x.reshape(B, -1).index_select(1, self._src)
            w = torch.sin(torch.addcmul(self._phase, self._freq, s)).mul_(self._amp)
            f = f.index_add(1, self._dst, w)
        f = f.reshape(B, self.n, self.dim)
        if self._drag is not None:
            f = f - self._drag * x[:, 1]
        return f

    def __call__(self, q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """f(q, v) with q, v of shape (B, n, d) -> (B, n, d)."""
        if self._bound is None or self._bound[:2] != (q.shape[-2], q.shape[-1]):
            self.bind(q.shape[-2], q.shape[-1], q.dtype, q.device)
        return self.from_state(torch.stack((q, v), 1))

    @property
    def disturbed_agents(self) -> list[int]:
        """0-based indices of the agents with at least one term."""
        return sorted(k - 1 for k in self.spec)

    def __repr__(self) -> str:
        return f"Disturbance(name={self.name!r}, agents={sorted(self.spec)})"
