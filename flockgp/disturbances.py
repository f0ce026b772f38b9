"""Unknown per-agent forces f_i(q_i, v_i) of the agents' model, eq. (6), batched.

A disturbance is a sum of terms, given per agent and per axis, so that new ones are written in
yaml without code::

    agents:                 # keys are the paper's 1-based agent numbers
      1:
        x: [{fn: sin, of: v_y, amp: -300, freq: 0.01}, {const: -50}]
        y: [{const: -300}]

Term kinds, each adding to f_{i,axis}; a term's kind is fixed by exactly its own fields (any
other key, or the keys of two kinds in one term, is refused)::

    {fn: sin|cos, of: <q_x|q_y|q_z|v_x|v_y|v_z>, amp: A, freq: w[, offset: c]}  A*sin(w*s) + c
    {const: c}                                                                   c
    {drag: c}                                                                    -c * v_{i,axis}

The terms are compiled for a given (n, d) and, per batch size, dtype and device, into index and
coefficient tensors, once, on first use (:meth:`Disturbance.check` compiles and validates
without evaluating).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from flockgp.errors import ParameterError
from flockgp.layout import to_agent_major

__all__ = ["COMPONENTS", "TERMS", "Disturbance"]

AXES = {"x": 0, "y": 1, "z": 2}
#: state components a term may read: position or velocity of the agent itself, per axis.
COMPONENTS = {f"{s}_{a}": (si, ai) for si, s in enumerate("qv") for a, ai in AXES.items()}


@dataclass(frozen=True)
class _Terms:
    """The terms for n agents in R^d: sinusoid k reads state component src[k] = (i, s, c) and
    adds amp sin(freq s + phase) to f[dst[k]] = f[i, a]; const and drag are (n, d) lists."""

    src: list
    dst: list
    amp: list
    freq: list
    phase: list
    const: list
    drag: list


#: the fields of each term kind: (required, optional)
TERMS = {
    "sinusoid": ({"fn", "of", "amp", "freq"}, {"offset"}),
    "const": ({"const"}, set()),
    "drag": ({"drag"}, set()),
}
_TERM_HELP = "a term is {fn: sin|cos, of, amp, freq[, offset]}, {const: c} or {drag: c}"


def _term_kind(param: str, term: Mapping) -> str:
    """The kind of ``term`` by its fields; ParameterError for unknown, missing or mixed ones."""
    keys = {str(k) for k in term}
    kind = "const" if "const" in keys else "drag" if "drag" in keys else "sinusoid"
    required, optional = TERMS[kind]
    extra, missing = sorted(keys - required - optional), sorted(required - keys)
    if extra:
        raise ParameterError(
            f"{param}.{extra[0]}", dict(term), f"is not a field of a {kind} term ({_TERM_HELP})"
        )
    if missing:
        raise ParameterError(
            param, dict(term), f"a {kind} term needs {', '.join(missing)} ({_TERM_HELP})"
        )
    return kind


def _number(param: str, term: Mapping, key: str, default: float | None = None) -> float:
    """``term[key]`` as a finite float; ParameterError naming ``<param>.<key>``."""
    value = term.get(key, default)
    try:
        if isinstance(value, bool):
            raise TypeError
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError(f"{param}.{key}", value, "must be a number") from None
    if not math.isfinite(x):
        raise ParameterError(f"{param}.{key}", value, "must be finite")
    return x


class Disturbance:
    """f(q, v) = a sum of sinusoidal, constant and drag terms per agent and axis, eq. (6).

    Call with batch-major q, v (B, n, d) -> (B, n, d), or, in the simulation loop, with the
    agent-major state x (n, B, 2, d) through :meth:`from_state` -> (n, B, d). The terms are
    checked against a graph on first use or by :meth:`check`.

    Args:
        agents: {agent number (1-based, an int or its string): {axis "x" | "y" | "z": a term
            or a list of terms}} (the module docstring); None or empty: f = 0.
        name: a label; default "custom" (with agents) or "none".

    Raises:
        ParameterError: ``agents`` (or ``agents.<key>``), for a mapping that is not one, or a
            key that is not an agent number >= 1.
    """

    def __init__(self, agents: Mapping | None = None, name: str | None = None):
        self.name = name or ("custom" if agents else "none")
        self.spec: dict[int, Mapping] = {}
        if agents is not None and not isinstance(agents, Mapping):
            raise ParameterError("agents", agents, "must map agent numbers to axes and terms")
        for key, axes in (agents or {}).items():
            if isinstance(key, bool):
                raise ParameterError("agents", key, "agents are numbered 1, 2, ...")
            try:
                agent = int(key)
            except (TypeError, ValueError):
                raise ParameterError("agents", key, "agents are numbered 1, 2, ...") from None
            if agent < 1 or agent != key and str(agent) != str(key):
                raise ParameterError(f"agents.{key}", key, "agents are numbered 1, 2, ...")
            if agent in self.spec:  # 1 and "1" (a preset's key and a command line's literal)
                raise ParameterError(
                    f"agents.{key}",
                    key,
                    f"agent {agent} is given twice; give "
                    "its terms once (a preset's terms: disturbance=custom)",
                )
            self.spec[agent] = axes
        self._compiled: dict[tuple[int, int], _Terms] = {}
        self._tensors: dict[tuple, tuple] = {}

    @property
    def disturbed_agents(self) -> list[int]:
        """0-based indices of the agents with at least one term."""
        return sorted(k - 1 for k in self.spec)

    def offsets(self, n: int, dim: int) -> list[list[float]]:
        """The constant part of each agent's force: its const terms and sinusoid offsets.

        Args:
            n: the number of agents.
            dim: d, the space dimension.

        Returns:
            (n, d) nested lists, force units.
        """
        return [list(row) for row in self._terms(n, dim).const]

    def check(self, n: int, dim: int) -> Disturbance:
        """Validate (and compile) the terms for n agents in R^dim.

        Args:
            n: the number of agents.
            dim: d, the space dimension (2 or 3).

        Returns:
            self.

        Raises:
            ParameterError: naming the term's path (``agents.<i>.<axis>.<k>[.<field>]``), for
                an agent beyond n, an axis beyond d, or a term of unknown, missing, mixed or
                non-numeric fields.
        """
        self._terms(n, dim)
        return self

    def _terms(self, n: int, dim: int) -> _Terms:
        if (n, dim) in self._compiled:
            return self._compiled[(n, dim)]
        t = _Terms(
            [], [], [], [], [], [[0.0] * dim for _ in range(n)], [[0.0] * dim for _ in range(n)]
        )
        for agent, axes in self.spec.items():
            i = agent - 1
            if i >= n:
                raise ParameterError(f"agents.{agent}", agent, f"the graph has only {n} agents")
            if not isinstance(axes, Mapping):
                raise ParameterError(f"agents.{agent}", axes, "must map axes x, y, z to terms")
            for axis, terms in axes.items():
                param = f"agents.{agent}.{axis}"
                if axis not in AXES or AXES[axis] >= dim:
                    raise ParameterError(param, axis, f"axis must be one of {list(AXES)[:dim]}")
                a = AXES[axis]
                if isinstance(terms, Mapping) or not isinstance(terms, Sequence):
                    terms = [terms]
                for k, term in enumerate(terms):
                    where = f"{param}.{k}"
                    if not isinstance(term, Mapping):
                        raise ParameterError(where, term, _TERM_HELP)
                    kind = _term_kind(where, term)
                    if kind == "const":
                        t.const[i][a] += _number(where, term, "const")
                    elif kind == "drag":
                        t.drag[i][a] += _number(where, term, "drag")
                    else:
                        if term["fn"] not in ("sin", "cos"):
                            raise ParameterError(f"{where}.fn", term["fn"], "must be sin or cos")
                        of = term["of"]
                        if of not in COMPONENTS or COMPONENTS[of][1] >= dim:
                            names = [c for c, (_, ax) in COMPONENTS.items() if ax < dim]
                            raise ParameterError(f"{where}.of", of, f"must be one of {names}")
                        s, c = COMPONENTS[of]
                        t.src.append((i, s, c))
                        t.dst.append((i, a))
                        t.amp.append(_number(where, term, "amp"))
                        t.freq.append(_number(where, term, "freq"))
                        t.phase.append(math.pi / 2 if term["fn"] == "cos" else 0.0)
                        t.const[i][a] += _number(where, term, "offset", 0.0)
        self._compiled[(n, dim)] = t
        return t

    def _compile(self, shape: torch.Size, dtype: torch.dtype, device) -> tuple:
        """Flat gather/scatter indices into the agent-major state of ``shape`` (n, B, 2, d),
        and the coefficients, as tensors of ``dtype`` on ``device``."""
        n, B, _, d = shape
        t = self._terms(n, d)
        b = torch.arange(B)
        i_s, s_s, c_s = torch.tensor(t.src, dtype=torch.long).reshape(-1, 3).T
        i_d, a_d = torch.tensor(t.dst, dtype=torch.long).reshape(-1, 2).T
        flat_src = (((i_s[:, None] * B + b) * 2 + s_s[:, None]) * d + c_s[:, None]).reshape(-1)
        flat_dst = ((i_d[:, None] * B + b) * d + a_d[:, None]).reshape(-1)

        def per_batch(values):
            return torch.tensor(values, dtype=dtype).repeat_interleave(B).to(device)

        const = torch.tensor(t.const, dtype=dtype).unsqueeze(1).expand(n, B, d)
        drag = torch.tensor(t.drag, dtype=dtype).unsqueeze(1)
        return (
            flat_src.to(device),
            flat_dst.to(device),
            per_batch(t.amp),
            per_batch(t.freq),
            per_batch(t.phase),
            const.contiguous().to(device),
            drag.to(device) if bool(drag.any()) else None,
        )

    def from_state(self, x: Tensor) -> Tensor:
        """The force f at the agent-major state x = [q, v].

        Args:
            x: agent-major state (n, B, 2, d).

        Returns:
            f (n, B, d), always a new contiguous tensor, which the caller may update in place.

        Raises:
            ParameterError: terms that do not fit x's n and d (:meth:`check`).
        """
        key = (x.shape, x.dtype, x.device)
        if key not in self._tensors:
            self._tensors[key] = self._compile(x.shape, x.dtype, x.device)
        src, dst, amp, freq, phase, const, drag = self._tensors[key]
        f = const.clone()  # (n, B, d), a fresh copy of the constant terms
        if src.numel():
            s = x.reshape(-1).index_select(0, src)
            w = torch.sin(torch.addcmul(phase, freq, s)).mul_(amp)
            f.view(-1).index_add_(0, dst, w)
        if drag is not None:
            f = f.addcmul_(drag, x[:, :, 1], value=-1.0)
        return f

    def __call__(self, q: Tensor, v: Tensor) -> Tensor:
        """f(q, v) with batch-major q, v (B, n, d) -> (B, n, d) (a view of a new tensor)."""
        return self.from_state(to_agent_major(q, v)).transpose(0, 1)

    def __repr__(self) -> str:
        return f"Disturbance(name={self.name!r}, agents={sorted(self.spec)})"
