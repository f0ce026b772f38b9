"""GP input features p_i built from the agent state (q_i, v_i).

The paper's GP inputs are p_i = [q_i, v_i] (eq. estimation-error, eq. for:dataset). Because the
flock translates, positions leave the region where data were taken, so the input set is a choice:
``"state"`` (the paper's p_i, 2d columns), ``"velocity"`` (v_i, d columns) or ``"position"``
(q_i, d columns).
"""

from __future__ import annotations

import torch
from torch import Tensor

from flockgp.errors import FlockConfigError

__all__ = ["INPUTS", "gp_inputs", "input_dim"]

#: Number of input columns per space dimension for each choice of ``gp.inputs``.
INPUTS = {"state": 2, "velocity": 1, "position": 1}


def _check(inputs: str) -> str:
    if inputs not in INPUTS:
        raise FlockConfigError("gp.inputs", inputs, f"must be one of {sorted(INPUTS)}")
    return inputs


def input_dim(inputs: str, dim: int) -> int:
    """Number of GP input columns p for ``inputs`` in R^dim."""
    return INPUTS[_check(inputs)] * int(dim)


def gp_inputs(q: Tensor, v: Tensor, inputs: str = "velocity") -> Tensor:
    """GP inputs of every agent, shape (B, n, p), from q, v of shape (B, n, d).

    ``"velocity"`` and ``"position"`` return the input tensor itself (no copy: this runs in the
    RK4 hot path); ``"state"`` concatenates [q, v] along the last axis.
    """
    if inputs == "velocity":
        return v
    if inputs == "position":
        return q
    if inputs == "state":
        return torch.cat((q, v), dim=-1)
    _check(inputs)
    raise AssertionError("unreachable")
