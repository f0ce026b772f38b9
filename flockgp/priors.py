"""Prior models f_hat(q, v) of the unknown force: the estimate of Section 3 that the control law
(17) compensates before the GPs learn the remainder rho = f - f_hat, eq. (8).

A prior is ``None`` (f_hat = 0, the paper's "unknown model"), :class:`Oracle` (f_hat = f, the
paper's "known model": the plant's own disturbance) or any callable ``f_hat(q, v)`` on
batch-major (B, n, d) tensors, wrapped by :class:`CallablePrior`. Both evaluate at the loop's
agent-major state x (n, B, 2, d) and return (n, B, d).
"""

from __future__ import annotations

from collections.abc import Callable

from torch import Tensor

from flockgp.disturbances import Disturbance
from flockgp.errors import ParameterError
from flockgp.layout import agent_major, from_agent_major

__all__ = ["CallablePrior", "Oracle", "make_prior"]


class Oracle:
    """f_hat = f: the plant's disturbance itself, which cancels the force exactly.

    ``at(x, f)`` reuses the plant's force f at x when the caller has it, so that the vector
    field evaluates the disturbance once.
    """

    def __init__(self, disturbance: Disturbance):
        self.disturbance = disturbance

    def at(self, x: Tensor, f: Tensor | None = None) -> Tensor:
        return self.disturbance.from_state(x) if f is None else f


class CallablePrior:
    """A user's model ``f_hat(q, v) -> (B, n, d)`` on batch-major tensors."""

    def __init__(self, fn: Callable[[Tensor, Tensor], Tensor]):
        self.fn = fn

    def at(self, x: Tensor, f: Tensor | None = None) -> Tensor:
        q, v = from_agent_major(x)
        out = self.fn(q, v)
        if tuple(out.shape) != tuple(q.shape):
            raise ParameterError(
                "prior", self.fn, f"returned shape {tuple(out.shape)}, expected {tuple(q.shape)}"
            )
        return agent_major(out)


def make_prior(prior, disturbance: Disturbance | None):
    """The prior model for ``prior`` = None / "none", "oracle" or a callable f_hat(q, v)."""
    if prior is None or prior == "none":
        return None
    if prior == "oracle":
        if disturbance is None:
            raise ParameterError("prior", prior, "the oracle needs the plant's disturbance")
        return Oracle(disturbance)
    if isinstance(prior, Oracle | CallablePrior):
        return prior
    if callable(prior):
        return CallablePrior(prior)
    raise ParameterError("prior", prior, "must be 'none', 'oracle' or a callable f_hat(q, v)")
