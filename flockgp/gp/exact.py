"""The exact GP of eq. (9): one per agent, batch member and output, fitted by the exact marginal
likelihood, its posterior factored from chol(K + s^2 I)."""

from __future__ import annotations

import functools

import gpytorch
import torch
from linear_operator import to_dense
from torch import Tensor

from flockgp.gp.fit import closed_form_kernel, exact_mll
from flockgp.gp.linalg import extend_cholesky, masked_gram, robust_cholesky
from flockgp.gp.model import GPModel, ModelKind

__all__ = ["DIRECT_MLL_MAX_M", "Exact"]

#: Exact GPs with at most this many points per GP use the direct Cholesky objective
#: :func:`flockgp.gp.fit.exact_mll` (gpytorch's value, without its lazy-tensor overhead);
#: beyond, gpytorch's ExactMarginalLogLikelihood (which itself switches to CG/Lanczos above
#: its ``max_cholesky_size``, 800).
DIRECT_MLL_MAX_M = 2000


class Exact(GPModel):
    """The exact GP of eq. (9) for a batch (n, B, d): mu = k(x*, X)^T (K + s^2 I)^-1 y.

    The constructor is :class:`flockgp.gp.model.GPModel`'s.

    Args:
        kernel: a kernel factory ``kernel(batch_shape=..., ard_num_dims=...)``
            (:mod:`flockgp.gp.kernels`).
        batch_shape: (n, B, d): agents, batch members and outputs.
        inputs: which part of the state the GPs see (:class:`flockgp.gp.features.Inputs`).
        noise_std: the measurement noise std, in force units: the likelihood's starting point.
        jitter: the first relative jitter tried when a Cholesky fails.
        fit: the hyperparameter fits (:class:`flockgp.gp.fit.FitOptions`); ``fit.members``
            shares the fits of the first members (this kind only).
        seed: of the fits' random number generator.

    Raises:
        ParameterError: as :class:`flockgp.gp.model.GPModel`.
    """

    kind = ModelKind.exact

    @property
    def fit_matrices(self) -> int:
        """The (m, m) matrices per GP that a fit holds at its peak (:meth:`fit_bytes`).

        7 for the closed-form kernels (:func:`flockgp.gp.fit.closed_form_kernel`: the kernel
        matrix, Q, the factor, K + s^2 I, the gradient's inverse and the mask's product, with a
        margin); 20 for the others, whose kernels autograd differentiates, keeping its
        intermediates (the peaks are in docs/performance.md)."""
        return 7 if closed_form_kernel(self.covar_module) else 20

    def objective(self, tx: Tensor, ty: Tensor, index=None) -> Tensor:
        """The negative exact marginal log likelihood per valid point.

        The direct Cholesky objective (:func:`flockgp.gp.fit.exact_mll`) for ragged data and
        up to :data:`DIRECT_MLL_MAX_M` points; gpytorch's ExactMarginalLogLikelihood beyond or
        with hyperparameter priors.

        Args:
            tx: normalized training inputs (n, B, d, m, p).
            ty: normalized targets (n, B, d, m) (0 at masked slots).
            index: the GPs to evaluate (the direct objective only, :meth:`takes_index`), as
                :meth:`flockgp.gp.model.GPModel.take` takes them; None: all.

        Returns:
            (n, B, d), differentiable in the hyperparameters; (k,) for an ``index``.

        Raises:
            NotImplementedError: ragged data with hyperparameter priors.
            ValueError: an ``index`` where the objective is gpytorch's.
        """
        w = self.training_data()[2]
        priors = any(True for _ in self.named_priors())
        if index is not None:
            if not _direct_applies(priors, w, ty.shape[-1]):
                raise ValueError("a subset of the GPs is evaluated by the direct objective only")
            x, y, w = self.take(tx, index), self.take(ty, index), self.take(w, index)
            if closed_form_kernel(self.covar_module):  # the subset's hyperparameters taken
                subset = functools.partial(self.take, where=index)
                return -exact_mll(
                    self.covar_module, self.likelihood, x, y, w, self.jitter, subset=subset
                )
            return -self.on_subset(index, self._direct, x, y, w)
        if w is not None:  # ragged data: the direct objective on the valid points
            if priors:
                raise NotImplementedError("masked exact GP with hyperparameter priors")
            return -exact_mll(
                self.covar_module, self.likelihood, tx, ty, mask=w, jitter=self.jitter
            )
        if ty.shape[-1] <= DIRECT_MLL_MAX_M and not priors:
            return -exact_mll(self.covar_module, self.likelihood, tx, ty, jitter=self.jitter)
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(self.likelihood, self)
        return -mll(self.forward(tx), ty)

    def _direct(self, covar_module, likelihood, x, y, w) -> Tensor:
        return exact_mll(covar_module, likelihood, x, y, mask=w, jitter=self.jitter)

    def takes_index(self, m: int) -> bool:
        """Whether the objective evaluates a subset of the GPs: the direct one does.

        The direct objective is that of ragged data, or of up to :data:`DIRECT_MLL_MAX_M`
        points, without hyperparameter priors.

        Args:
            m: the data width.

        Returns:
            Whether it does at width ``m``.
        """
        priors = any(True for _ in self.named_priors())
        return _direct_applies(priors, self.training_data()[2], m)

    def _build_posterior(self, tx: Tensor, ty: Tensor) -> None:
        """chol(K + s^2 I) of eq. (9) and w = (K + s^2 I)^-1 y. Where the data only grew since
        the last posterior and the hyperparameters are the same, the factor is extended by
        the new rows (a block Cholesky update, O(m^2 k) for k new points, against O(m^3)).

        With a mask w (ragged data) the factor is that of the masked Gram matrix
        (:func:`flockgp.gp.linalg.masked_gram`), whose rows and columns at masked slots are
        the identity's; ty is 0 there, so the weights are 0 there exactly and the mean needs
        no mask. The variance multiplies k(x*, Z) by the mask."""
        noise = self.likelihood.noise.unsqueeze(-1)
        hyper = torch.cat([p.detach().flatten() for p in self.trainable()])
        w = self.training_data()[2]
        chol = self._extended_factor(tx, noise, hyper) if w is None else None
        if chol is None:
            a = to_dense(self.covar_module(tx, tx)) + noise * _eye(tx.shape[-2], tx)
            a = masked_gram(a, w)
            chol, info = torch.linalg.cholesky_ex(a)
            if bool((info > 0).any()) or not bool(torch.isfinite(chol).all()):
                chol, hyper = robust_cholesky(a, jitter=self.jitter, mask=w), None  # no reuse
        self._last = None if hyper is None or w is not None else (tx, chol, hyper)
        self.post_weights = torch.cholesky_solve(ty.unsqueeze(-1), chol).squeeze(-1)
        self.post_factor, self.post_root = chol, None

    def data_factor(self) -> Tensor:
        """The posterior's own factor, chol(K + s^2 I) of the training data.

        Returns:
            (n, B, d, m, m), masked slots the identity's.
        """
        return self.post_factor

    def _extended_factor(self, tx: Tensor, noise: Tensor, hyper: Tensor) -> Tensor | None:
        """[[L, 0], [B^T, C]] with B = L^-1 K_on and C = chol(K_nn + s^2 I - B^T B), or None
        where the last factor does not apply (other hyperparameters, changed old points)."""
        if self._last is None:
            return None
        tx0, factor, hyper0 = self._last
        m0, m = tx0.shape[-2], tx.shape[-2]
        if m <= m0 or not torch.equal(hyper, hyper0) or not torch.equal(tx[..., :m0, :], tx0):
            return None
        new = tx[..., m0:, :]
        corner = to_dense(self.covar_module(new, new)) + noise * _eye(m - m0, tx)
        return extend_cholesky(factor, to_dense(self.covar_module(tx0, new)), corner)


def _direct_applies(priors: bool, mask: Tensor | None, m: int) -> bool:
    """Whether the direct objective applies: no priors, and ragged data or at most
    :data:`DIRECT_MLL_MAX_M` points."""
    return not priors and (mask is not None or m <= DIRECT_MLL_MAX_M)


def _eye(m: int, like: Tensor) -> Tensor:
    return torch.eye(m, dtype=like.dtype, device=like.device)
