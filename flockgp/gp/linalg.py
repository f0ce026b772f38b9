"""The linear algebra of the GP kinds, each formula written once: the masked Gram matrix of
ragged data sets, Cholesky factorizations with escalating jitter and by block updates, and the
posterior variance of the latent function.

Shapes: a batch of GPs leads every tensor, (*batch,); matrices are (*batch, m, m).
"""

from __future__ import annotations

import math
import warnings

import torch
from torch import Tensor

from flockgp.errors import NumericalError

__all__ = [
    "GPCholeskyError",
    "add_product_",
    "extend_cholesky",
    "jittered_cholesky",
    "latent_variance",
    "masked_gram",
    "robust_cholesky",
    "triangular_inverse",
]


def add_product_(x: Tensor, left: Tensor, right: Tensor) -> Tensor:
    """x += left @ right in place, with no temporary of x's size.

    ``baddbmm_`` takes one batch dimension, so the batch is flattened into it.

    Args:
        x: contiguous (*, r, c), updated in place.
        left: (*, r, k), of x's batch shape.
        right: (*, k, c), of x's batch shape.

    Returns:
        x itself, updated.
    """
    r, c = x.shape[-2:]
    flat = x.view(-1, r, c)
    flat.baddbmm_(left.reshape(-1, r, left.shape[-1]), right.reshape(-1, right.shape[-2], c))
    return x


def masked_gram(a: Tensor, mask: Tensor | None, inplace: bool = False) -> Tensor:
    """The Gram matrix of a ragged data set: (w w^T) * a + diag(1 - w).

    Args:
        a: matrices (*batch, m, m), e.g. K + s^2 I.
        mask: w (*batch, m), 1 at valid slots and 0 at masked ones; None: every slot valid.
        inplace: write the result into ``a`` (of the result's shape; not for autograd), the
            same values without two m x m temporaries.

    Returns:
        The matrices (*batch, m, m), the block of the valid slots and the identity at masked
        ones, so that a masked slot adds nothing to a quadratic form, a log-determinant or a
        solve whose right-hand side is 0 there (``a`` itself where ``mask`` is None).
    """
    if mask is None:
        return a
    if inplace:  # adding the off-diagonal zeros of diag(1 - w) changes no value
        a.mul_(mask.unsqueeze(-1) * mask.unsqueeze(-2))
        a.diagonal(dim1=-2, dim2=-1).add_(1.0 - mask)
        return a
    return a * (mask.unsqueeze(-1) * mask.unsqueeze(-2)) + torch.diag_embed(1.0 - mask)


def _which_gp(index: tuple[int, ...]) -> str:
    """A GP of the (n, B, d) batch, named as in the paper (agents from 1) and by output axis."""
    if len(index) == 3:
        agent, member, out = index
        return f"agent {agent + 1}, batch member {member}, output {'xyz'[out]}"
    return f"batch index {index}"


class GPCholeskyError(NumericalError, torch.linalg.LinAlgError):
    """A Cholesky factorization failed even with the largest jitter (a numerical failure).

    A failure of the run, not bad input; a ``torch.linalg.LinAlgError`` too, so that a fit's
    L-BFGS rejects the trial step that raised it (:func:`flockgp.gp.lbfgs.batched_lbfgs`).

    Args:
        what: the matrix, as a formula (``"K + s^2 I"``).
        index: the batch index of the first failing GP.
        jitter: the largest relative jitter tried.
    """

    def __init__(self, what: str, index: tuple[int, ...], jitter: float):
        self.what, self.index, self.jitter = what, index, jitter
        super().__init__(
            f"Cholesky of {what} failed for the GP of {_which_gp(index)} even with relative "
            f"jitter {jitter:.0e}; raise the noise std or the jitter, lower the budget, or check "
            "the data for duplicates and NaN"
        )


def _finite_diagonal(factor: Tensor) -> Tensor:
    """Whether each Cholesky factor (*, m, m) is finite, from its diagonal alone: a NaN or an
    infinity anywhere in row i of the factor (or in its input's lower triangle) reaches
    L_ii = sqrt(a_ii - sum_k L_ik^2), so that m checks stand for m^2."""
    return torch.isfinite(factor.diagonal(dim1=-2, dim2=-1)).all(-1)


def jittered_cholesky(
    a: Tensor, *, jitter: float = 1e-8, max_jitter: float = 1e-2, mask: Tensor | None = None
) -> tuple[Tensor, Tensor, float]:
    """Batched lower Cholesky factor of a, with an escalating jitter on the failing matrices.

    The matrices that fail are retried, alone, with jitter * mean(diag) added to their
    diagonal, for jitter = jitter, 10 jitter, ... up to max_jitter (as gpytorch's
    ``psd_safe_cholesky``, but relative to each matrix's scale). For a masked Gram matrix
    (:func:`masked_gram`) the mean is over the valid slots alone, so that a GP's jitter does
    not depend on how many masked slots the batch's widest data set gave it.

    Args:
        a: symmetric matrices (*batch, m, m).
        jitter: the first relative jitter.
        max_jitter: the last.
        mask: the valid slots (*batch, m) as 0/1 of a masked Gram matrix; None: all.

    Returns:
        tuple: (factor, failed, used), the factor (*batch, m, m) of a + e I (e 0 where a factors as
        it is), the mask (*batch,) of the matrices that failed even with max_jitter (their
        factor is not finite), and the largest relative jitter used (0.0 if none). Raises and
        warns nothing, so that a fit's objective stays defined; :func:`robust_cholesky`
        reports.
    """
    if a.dim() == 2:  # one matrix: a batch of one
        m1 = None if mask is None else mask.unsqueeze(0)
        factor, bad, j = jittered_cholesky(
            a.unsqueeze(0), jitter=jitter, max_jitter=max_jitter, mask=m1
        )
        return factor[0], bad[0], j
    factor, info = torch.linalg.cholesky_ex(a)
    bad = (info > 0) | ~_finite_diagonal(factor)
    if not bool(bad.any()):
        return factor, bad, 0.0
    lapack = factor  # its layout (column-major), which the operations downstream round by
    diag = a.diagonal(dim1=-2, dim2=-1)
    if mask is None:
        scale = diag.mean(-1)
    else:  # the valid slots' mean (the masked slots' 1 left out; none valid: 1)
        w = mask.to(a.dtype).expand(diag.shape)
        scale = torch.where(w.sum(-1) > 0, (diag * w).sum(-1) / w.sum(-1).clamp_min(1.0), 1.0)
    scale = scale.abs().clamp_min(torch.finfo(a.dtype).tiny)
    scale = scale.detach()  # the jitter is a constant of the factorized matrix
    eye = torch.eye(a.shape[-1], dtype=a.dtype, device=a.device)
    j = float(jitter)
    while True:
        # the matrices still failing, alone (out of place: differentiable): one that a
        # smaller jitter fixed keeps its factor
        retry = bad.nonzero(as_tuple=True)
        f2, info = torch.linalg.cholesky_ex(a[retry] + (j * scale[retry])[:, None, None] * eye)
        fixed = (info == 0) & _finite_diagonal(f2)
        done = tuple(i[fixed] for i in retry)
        factor = factor.index_put(done, f2[fixed])
        bad = bad.index_put(done, torch.zeros((), dtype=torch.bool, device=bad.device))
        if not bool(bad.any()) or j >= max_jitter * (1 - 1e-9):
            # a factor that failed is NaN: LAPACK leaves a finite partial one
            factor = factor.masked_fill(bad[..., None, None], math.nan)
            return torch.empty_like(lapack).copy_(factor), bad, j
        j = min(j * 10.0, max_jitter)


def robust_cholesky(
    a: Tensor,
    *,
    what: str = "K + s^2 I",
    jitter: float = 1e-8,
    max_jitter: float = 1e-2,
    mask: Tensor | None = None,
) -> Tensor:
    """Batched lower Cholesky factor of a, jittered where needed; raises where even that fails.

    The failing matrices get the escalating jitter of :func:`jittered_cholesky`, with a
    RuntimeWarning where any jitter was needed.

    Args:
        a: symmetric matrices (*batch, m, m).
        what: the matrix's name in messages.
        jitter: the first relative jitter (:func:`jittered_cholesky`).
        max_jitter: the last.
        mask: the valid slots (*batch, m) of a masked Gram matrix (:func:`jittered_cholesky`).

    Returns:
        The factor, (*batch, m, m).

    Raises:
        GPCholeskyError: naming the first GP that fails even with ``max_jitter``.
    """
    factor, bad, j = jittered_cholesky(a, jitter=jitter, max_jitter=max_jitter, mask=mask)
    if bool(bad.any()):
        raise GPCholeskyError(what, tuple(int(i) for i in torch.nonzero(bad)[0]), j)
    if j > 0:
        warnings.warn(
            f"Cholesky of {what} needed relative jitter {j:.0e}", RuntimeWarning, stacklevel=3
        )
    return factor


def extend_cholesky(factor: Tensor, cross: Tensor, corner: Tensor) -> Tensor | None:
    """The lower Cholesky factor of [[A, K], [K^T, C]] by a block update of chol(A).

    [[L, 0], [B^T, chol(C - B^T B)]] with B = L^-1 K: O(m^2 k) instead of O((m + k)^3).

    Args:
        factor: L = chol(A), (*batch, m, m).
        cross: K (*batch, m, k).
        corner: C (*batch, k, k).

    Returns:
        The factor (*batch, m + k, m + k), or None where C - B^T B is not positive definite in
        floating point (then factor afresh, with jitter).
    """
    b = torch.linalg.solve_triangular(factor, cross, upper=False)
    c, info = torch.linalg.cholesky_ex(corner - b.mT @ b)
    if bool((info > 0).any()) or not bool(torch.isfinite(c).all()):
        return None
    m, k = factor.shape[-1], corner.shape[-1]
    out = factor.new_zeros(*factor.shape[:-2], m + k, m + k)
    out[..., :m, :m] = factor
    out[..., m:, :m] = b.mT
    out[..., m:, m:] = c
    return out


def triangular_inverse(lower: Tensor) -> Tensor:
    """L^-1 of lower-triangular factors L.

    Args:
        lower: L (*batch, m, m), lower triangular and nonsingular.

    Returns:
        L^-1 (*batch, m, m), lower triangular.
    """
    eye = torch.eye(lower.shape[-1], dtype=lower.dtype, device=lower.device)
    return torch.linalg.solve_triangular(lower, eye.expand_as(lower), upper=False)


def latent_variance(
    kss: Tensor, k: Tensor, factor: Tensor, root: Tensor | None = None, diag_jitter: float = 0.0
) -> Tensor:
    """The posterior variance of the latent function, for every kind (eq. (9): the exact GP).

        var(x*) = k(x*, x*) + diag_jitter - |F^-1 k(Z, x*)|^2 + |P k(Z, x*)|^2

    with Z the training inputs (exact GP: F = chol(K + s^2 I), no P) or the inducing points
    (SGPR and SVGP: F = chol(K_uu), P the posterior-covariance root). Normalized units.

    Args:
        kss: k(x*, x*), (*batch, S).
        k: k(Z, x*) as columns, (*batch, M, S) (masked points' rows zeroed by the caller).
        factor: F (*batch, M, M), lower triangular.
        root: P (*batch, M, M) or None.
        diag_jitter: added to k(x*, x*) (SVGP's inducing jitter).

    Returns:
        var (*batch, S), clamped at 0.
    """
    explained = torch.linalg.solve_triangular(factor, k, upper=False)
    var = kss + diag_jitter - explained.square().sum(-2)
    if root is not None:
        var = var + (root @ k).square().sum(-2)
    return var.clamp_min(0.0)
