"""The GPs are independent and both optimizers move each GP as if it were fitted alone
(:class:`flockgp.gp.fit.FitOptions`), so a fit runs on chunks of agents one after another,
with the same iterations, to the result of one joint fit (to rounding: the batched kernels'
last bits may depend on the batch's layout). A chunk holds at most ``FIT_CHUNK_BYTES`` of the
fit's matrices (:meth:`GPModel.fit_bytes`): the fit's autograd graph, several (GPs, m, m)
(exact) or (GPs, M, m) (sparse) tensors, no longer grows with the number of agents. Each chunk
is a model of the same kind for its agents (:meth:`GPModel._chunk`), warm-started from this
model's parameters and written back into them. The sparse kinds also compute their posterior
caches and q(u) in chunks; the exact GP's cache is its (GPs, m, m) factor itself.
"""

from __future__ import annotations

import torch
from torch import Tensor

from flockgp.gp.normalize import Affine

__all__ = ["FIT_CHUNK_BYTES", "ChunkedFits"]

#: the most bytes of matrices that one chunk of a fit holds (:meth:`GPModel.fit_bytes`): a
#: few hundred MiB, so that a 10,000-agent fit stays within a few GB, with chunks of hundreds
#: to thousands of GPs, large enough for the batched kernels to run at full speed
FIT_CHUNK_BYTES = 256 * 2**20


class ChunkedFits:
    """The chunks of agents of a :class:`flockgp.gp.models.GPModel` (its base): the agent
    ranges, a chunk's own model, and writing a chunk's parameters back."""

    def chunks(self, m: int) -> list[slice]:
        """The agent ranges of the chunks in which m points are fitted: as many agents each
        as ``FIT_CHUNK_BYTES`` allow (:meth:`fit_bytes`), at least one."""
        n = self.gp_shape[0]
        per = max(1, min(n, FIT_CHUNK_BYTES // max(1, self.fit_bytes(m))))
        return [slice(i, min(i + per, n)) for i in range(0, n, per)]

    def _chunk(self, sl: slice, tx: Tensor, ty: Tensor, state: bool = False) -> ChunkedFits:
        """A model of the same kind for the agents ``sl``, with their hyperparameters,
        normalization, mask and data (tx, ty: theirs); ``state``: also their part of the
        module's parameters (the inducing points, q(u))."""
        shape = self.gp_shape
        sub = type(self)(gp_shape=(len(range(shape[0])[sl]), *shape[1:]), **self._args)
        with torch.no_grad():
            sub.kernel.load_state_dict(_sliced(self.kernel.state_dict(), sl, shape))
            sub.likelihood.load_state_dict(_sliced(self.likelihood.state_dict(), sl, shape))
        sub.x_norm = Affine(self.x_norm.loc[sl], self.x_norm.scale[sl])
        sub.y_norm = Affine(self.y_norm.loc[sl], self.y_norm.scale[sl])
        sub.mask = None if self.mask is None else self.mask[sl]
        sub._tx = tx
        with torch.no_grad():
            sub.set_data(tx, ty)
            if state:
                sub.module.load_state_dict(_sliced(self.module.state_dict(), sl, shape))
        return sub

    @torch.no_grad()
    def _take(self, sub: ChunkedFits, sl: slice) -> None:
        """Write the parameters of the chunk model ``sub`` back into the agents ``sl``."""
        for mine, theirs in ((self.module, sub.module), (self.likelihood, sub.likelihood)):
            other = dict(theirs.named_parameters())
            for name, p in mine.named_parameters():
                p[sl].copy_(other[name])

    def _by_chunks(self, tx: Tensor, ty: Tensor, fn) -> tuple[Tensor, ...]:
        """The tensors ``fn(model, tx, ty)`` (each with the batch leading) of this model, or
        of each of its chunk models (with their module state) where the data take several
        chunks, written into tensors for all agents as they come (no second copy: a
        10,000-agent SGPR's caches are about 0.8 GB)."""
        chunks = self.chunks(tx.shape[-2])
        if len(chunks) == 1:
            return tuple(fn(self, tx, ty))
        out: list[Tensor] = []
        for sl in chunks:
            parts = fn(self._chunk(sl, tx[sl], ty[sl], state=True), tx[sl], ty[sl])
            if not out:
                out = [p.new_empty((self.gp_shape[0], *p.shape[1:])) for p in parts]
            for whole, part in zip(out, parts, strict=True):
                whole[sl] = part
            del parts
        return tuple(out)


def _sliced(state: dict[str, Tensor], sl: slice, gp_shape) -> dict[str, Tensor]:
    """A state dict's batch entries (those with the batch ``gp_shape`` leading) for agents
    ``sl``; the others (constraint bounds, flags) as they are."""
    nb = len(gp_shape)
    return {
        k: v[sl] if v.dim() >= nb and tuple(v.shape[:nb]) == tuple(gp_shape) else v
        for k, v in state.items()
    }
