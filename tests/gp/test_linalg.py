"""The GP kinds' linear algebra (flockgp/gp/linalg.py): the masked Gram matrix of ragged data,
the block Cholesky update against a factorization from scratch, and Cholesky failures that
name the GP."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import Tensor

from flockgp.errors import NumericalError
from flockgp.gp import GPCholeskyError, extend_cholesky, masked_gram, robust_cholesky
from flockgp.gp.linalg import jittered_cholesky, triangular_inverse

DT = torch.float64


# ------------------------------------------------------------------ masked_gram
@pytest.mark.parametrize("inplace", [False, True])
def test_masked_gram_by_hand(inplace):
    """(w w^T) * a + diag(1 - w) for w = (1, 0, 1): the valid block, the identity's row and
    column at the masked slot; None leaves a as it is. In place: the same values, in a."""
    a = torch.tensor([[4.0, 1.0, 2.0], [1.0, 5.0, 3.0], [2.0, 3.0, 6.0]], dtype=DT)
    want = torch.tensor([[4.0, 0.0, 2.0], [0.0, 1.0, 0.0], [2.0, 0.0, 6.0]], dtype=DT)
    into = a.clone()
    got = masked_gram(into, torch.tensor([1.0, 0.0, 1.0], dtype=DT), inplace=inplace)
    torch.testing.assert_close(got, want, rtol=0, atol=0)
    assert (got is into) is inplace
    assert masked_gram(a, None, inplace=inplace) is a
    # batched, one mask per matrix: all valid, none valid, the last slot masked
    masks = torch.tensor([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0]], dtype=DT)
    got = masked_gram(a.expand(3, 3, 3).clone(), masks, inplace=inplace)
    last = torch.tensor([[4.0, 1.0, 0.0], [1.0, 5.0, 0.0], [0.0, 0.0, 1.0]], dtype=DT)
    torch.testing.assert_close(got, torch.stack((a, torch.eye(3, dtype=DT), last)), rtol=0, atol=0)
    # a solve with a right-hand side 0 at the masked slot is the valid block's solve
    y = torch.tensor([1.0, 0.0, -2.0], dtype=DT)
    full = torch.linalg.solve(masked_gram(a, torch.tensor([1.0, 0.0, 1.0], dtype=DT)), y)
    block = torch.linalg.solve(a[[0, 2]][:, [0, 2]], y[[0, 2]])
    torch.testing.assert_close(full[[0, 2]], block, rtol=1e-14, atol=1e-14)
    assert float(full[1]) == 0.0


def test_triangular_inverse(gen):
    b = torch.randn(2, 3, 5, 5, generator=gen, dtype=DT)
    lower = torch.linalg.cholesky(b @ b.mT + 5 * torch.eye(5, dtype=DT))
    inv = triangular_inverse(lower)
    torch.testing.assert_close(inv @ lower, torch.eye(5, dtype=DT).expand(2, 3, 5, 5))
    assert bool((inv.triu(1) == 0).all())


# ------------------------------------------------------------------ extend_cholesky
@pytest.mark.parametrize(("m", "k"), [(1, 1), (5, 2), (40, 1), (40, 13)])
def test_extend_cholesky_equals_cholesky_of_the_whole(m, k, gen):
    a = torch.randn(3, m + k, m + k, generator=gen, dtype=DT)
    a = a @ a.mT + (m + k) * torch.eye(m + k, dtype=DT)
    ref = torch.linalg.cholesky(a)
    out = extend_cholesky(torch.linalg.cholesky(a[:, :m, :m]), a[:, :m, m:], a[:, m:, m:])
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)


def test_extend_cholesky_refuses_an_indefinite_corner(gen):
    a = torch.eye(4, dtype=DT).expand(2, 4, 4).clone()
    a[1, 3, 3] = -1.0  # the second matrix is indefinite
    assert (
        extend_cholesky(torch.eye(3, dtype=DT).expand(2, 3, 3), a[:, :3, 3:], a[:, 3:, 3:]) is None
    )


# ------------------------------------------------------------------ robust_cholesky
def test_cholesky_failure_names_agent_member_output_and_jitter():
    """A (n, B, d) = (1, 2, 2) batch whose GP (agent 0, member 1, output 0) is indefinite."""
    a = torch.eye(3, dtype=DT).repeat(1, 2, 2, 1, 1)
    a[0, 1, 0] = torch.tensor([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=DT)
    with pytest.raises(GPCholeskyError) as info:
        robust_cholesky(a)
    err = info.value
    assert isinstance(err, NumericalError) and isinstance(err, RuntimeError)
    assert not isinstance(err, ValueError)
    assert err.index == (0, 1, 0) and err.what == "K + s^2 I"
    assert err.jitter == pytest.approx(1e-2, rel=1e-9)
    assert str(err) == (
        "Cholesky of K + s^2 I failed for the GP of agent 1, batch member 1, output x even "
        "with relative jitter 1e-02; raise the noise std or the jitter, lower the budget, or "
        "check the data for duplicates and NaN"
    )


@pytest.mark.parametrize(("out", "axis"), [(1, "y"), (2, "z")])
def test_cholesky_failure_names_output_axis(out, axis):
    a = torch.eye(2, dtype=DT).repeat(3, 1, 3, 1, 1)  # (n, B, d) = (3, 1, 3)
    a[2, 0, out] = torch.tensor([[1.0, -3.0], [-3.0, 1.0]], dtype=DT)
    with pytest.raises(
        GPCholeskyError, match=f"for the GP of agent 3, batch member 0, output {axis} "
    ):
        robust_cholesky(a, what="K_uu")


def test_cholesky_failure_of_generic_batch_names_index():
    a = torch.eye(2, dtype=DT).repeat(2, 2, 1, 1)  # a (2, 2) batch, not (n, B, d)
    a[1, 0] = torch.tensor([[1.0, 3.0], [3.0, 1.0]], dtype=DT)
    with pytest.raises(GPCholeskyError, match=r"for the GP of batch index \(1, 0\) ") as info:
        robust_cholesky(a, what="K_uu")
    assert info.value.index == (1, 0) and str(info.value).startswith("Cholesky of K_uu failed")


def _indefinite(deficit: float, rotation: Tensor) -> Tensor:
    """Q diag(1, 1, 1, -deficit) Q^T: its Cholesky fails until a jitter beyond deficit."""
    return rotation @ torch.diag(torch.tensor([1.0, 1.0, 1.0, -deficit], dtype=DT)) @ rotation.mT


@pytest.mark.parametrize("order", [(0, 1, 2, 3), (3, 2, 1, 0), (2, 0, 3, 1)])
def test_each_matrix_keeps_the_smallest_jitter_that_factors_it(order, gen):
    """Matrices that need different jitters each get the smallest that factors them: one
    that a small jitter fixed is not retried without it (and reported failed) while another
    still needs more. The oracle: scipy's Cholesky of a + j mean(diag a) I, j by hand (the
    mean diagonal is 3/4 - deficit/4: a relative jitter j adds about 0.75 j)."""
    scipy_linalg = pytest.importorskip("scipy.linalg")
    rotation = torch.linalg.qr(torch.randn(4, 4, generator=gen, dtype=DT))[0]
    # deficit -> the first relative jitter (from 1e-8, by tens) with 0.75 j > deficit
    cases = [(0.0, None), (1e-6, 1e-5), (3e-4, 1e-3), (5e-3, 1e-2)]
    mats = [torch.eye(4, dtype=DT) if d == 0.0 else _indefinite(d, rotation) for d, _ in cases]
    a = torch.stack([mats[i] for i in order]).reshape(2, 2, 4, 4)
    factor, bad, used = jittered_cholesky(a, jitter=1e-8, max_jitter=1e-2)
    assert not bool(bad.any()) and used == pytest.approx(1e-2)
    # in LAPACK's layout, as a factor that needed no jitter: the operations downstream round
    # by it (a row-major factor moved a sparse run's late |delta| by 0.5% through its fits)
    assert factor.stride() == torch.linalg.cholesky_ex(a)[0].stride()
    for k, i in enumerate(order):
        jit = cases[i][1] or 0.0
        m = mats[i].numpy()
        want = scipy_linalg.cholesky(m + jit * m.diagonal().mean() * np.eye(4), lower=True)
        torch.testing.assert_close(factor.reshape(4, 4, 4)[k], torch.from_numpy(want))
    # robust_cholesky factors them all, warning once
    with pytest.warns(RuntimeWarning, match="jitter 1e-02"):
        torch.testing.assert_close(robust_cholesky(a), factor, rtol=0, atol=0)


def test_a_matrix_that_fails_even_the_largest_jitter_has_a_nan_factor(gen):
    """The failed factor is NaN (LAPACK leaves a finite partial one), the others are kept."""
    rotation = torch.linalg.qr(torch.randn(4, 4, generator=gen, dtype=DT))[0]
    eye = torch.eye(4, dtype=DT)
    a = torch.stack([_indefinite(1e-6, rotation), _indefinite(0.5, rotation), eye])
    factor, bad, used = jittered_cholesky(a, jitter=1e-8, max_jitter=1e-2)
    assert bad.tolist() == [False, True, False] and used == pytest.approx(1e-2)
    assert bool(torch.isnan(factor[1]).all()) and bool(torch.isfinite(factor[[0, 2]]).all())
    torch.testing.assert_close(factor[2], eye, rtol=0, atol=0)


@pytest.mark.parametrize("outputscale", [1e3, 1e-2])
@pytest.mark.parametrize("width", [4, 5, 40])
@pytest.mark.parametrize("robust", [False, True])
def test_a_masked_matrix_takes_the_jitter_of_its_valid_block_alone(outputscale, width, robust):
    """A singular 4 x 4 kernel matrix (a duplicated input) as the valid block of a masked Gram
    matrix of any width: its factor is that of the block alone, jittered alone. Its masked
    slots (the identity's 1) do not enter the jitter's scale, which is the valid slots'
    mean diagonal: the outputscale here."""
    x = torch.tensor([0.0, 0.0, 1.0, 2.0], dtype=DT)
    k = outputscale * torch.exp(-0.5 * (x[:, None] - x[None]).square())
    alone, bad_alone, jit_alone = jittered_cholesky(k)
    assert not bool(bad_alone) and jit_alone > 0  # it needs a jitter
    a = torch.eye(width, dtype=DT)
    a[:4, :4] = k
    w = (torch.arange(width) < 4).to(DT)
    gram = masked_gram(a, w)
    if robust:
        with pytest.warns(RuntimeWarning, match="jitter"):
            factor = robust_cholesky(gram, mask=w)
    else:
        factor, bad, jit = jittered_cholesky(gram, mask=w)
        assert not bool(bad) and jit == pytest.approx(jit_alone)
    # to round-off (the mean over the valid slots is summed in another order)
    torch.testing.assert_close(factor[:4, :4], alone, rtol=1e-12, atol=1e-12 * outputscale)
    assert bool((factor[:4, 4:] == 0).all()) and bool((factor[4:, :4] == 0).all())


def test_cholesky_jitter_rescues_singular_matrix():
    ones = torch.ones(4, 4, dtype=DT).repeat(2, 1, 1)  # rank one
    ones[0] = torch.eye(4, dtype=DT)
    with pytest.warns(RuntimeWarning, match="jitter"):
        chol = robust_cholesky(ones)
    torch.testing.assert_close(chol[0], torch.eye(4, dtype=DT))  # the good GP is untouched
    assert torch.isfinite(chol).all()
