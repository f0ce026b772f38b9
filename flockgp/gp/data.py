"""Online training data D_{i,m(t)}, eq. (10), with a finite budget (Assumption 2).

Every call of :meth:`OnlineDataset.add` appends one sample per GP batch entry (one pair
(p_i, y_i) for every agent and batch member), so all data sets keep the same length m and the
batch of GPs stays rectangular. Storage for ``budget`` samples is preallocated. Once ``budget``
samples are held, :meth:`add` stores nothing and returns False: m(t) stops changing, so the data
set switches only finitely often, as Assumption 2 requires.

A sample in which any value (of any agent, batch member or column) is NaN or infinite is dropped
for the whole batch, with a warning, which keeps the batch rectangular.
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor

from flockgp.errors import check_count

__all__ = ["OnlineDataset"]


class OnlineDataset:
    """Preallocated buffer of GP training data.

    Args:
        batch_shape: leading shape, (n, B) in the loop's layout.
        input_dim: p, the number of GP input columns.
        output_dim: d, the number of outputs (one GP each).
        budget: the most samples held per data set.
        dtype, device: of the storage.
    """

    def __init__(
        self,
        batch_shape: tuple[int, ...] | torch.Size,
        input_dim: int,
        output_dim: int,
        budget: int,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ):
        self.batch_shape = torch.Size(batch_shape)
        self.input_dim = check_count("input_dim", input_dim)
        self.output_dim = check_count("output_dim", output_dim)
        self.budget = check_count("budget", budget)
        z = dict(dtype=dtype, device=device)
        self._X = torch.zeros(*self.batch_shape, self.budget, self.input_dim, **z)
        self._Y = torch.zeros(*self.batch_shape, self.budget, self.output_dim, **z)
        self._m = 0
        #: number of samples dropped because they held NaN or inf
        self.dropped = 0

    @property
    def m(self) -> int:
        """Number of samples held per data set."""
        return self._m

    @property
    def full(self) -> bool:
        return self._m >= self.budget

    @property
    def X(self) -> Tensor:
        """Inputs, shape (*batch_shape, m, p) (a view of the storage)."""
        return self._X[..., : self._m, :]

    @property
    def Y(self) -> Tensor:
        """Targets, shape (*batch_shape, m, d) (a view of the storage)."""
        return self._Y[..., : self._m, :]

    def add(self, x: Tensor, y: Tensor) -> bool:
        """Append one sample per data set; x (*batch_shape, p), y (*batch_shape, d).

        Returns True if the sample was stored, False if the budget is full or the sample held a
        NaN/inf (then it is dropped for the whole batch, with a warning).
        """
        if self.full:
            return False
        want_x = (*self.batch_shape, self.input_dim)
        want_y = (*self.batch_shape, self.output_dim)
        if tuple(x.shape) != want_x or tuple(y.shape) != want_y:
            raise ValueError(
                f"OnlineDataset.add: expected x {want_x} and y {want_y}, "
                f"got {tuple(x.shape)} and {tuple(y.shape)}"
            )
        if not bool(torch.isfinite(x).all() & torch.isfinite(y).all()):
            self.dropped += 1
            warnings.warn(
                f"OnlineDataset: dropped a sample holding NaN/inf for the whole batch "
                f"({self.dropped} dropped so far)",
                RuntimeWarning,
                stacklevel=2,
            )
            return False
        self._X[..., self._m, :] = x
        self._Y[..., self._m, :] = y
        self._m += 1
        return True

    def extend(self, X: Tensor, Y: Tensor) -> int:
        """Append several samples, X (*batch_shape, k, p), Y (*batch_shape, k, d); returns how
        many were stored."""
        return sum(bool(self.add(X[..., j, :], Y[..., j, :])) for j in range(X.shape[-2]))
