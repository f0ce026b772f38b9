"""Hyperparameter fitting by the marginal likelihood: the optimizer loops and the direct exact
objective. Each GP kind (:mod:`flockgp.gp.model`) supplies its own objective, one value per GP
of the (n, B, d) batch of independent GPs, and the parameters it moves (each with the batch
shape leading).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from enum import Enum

import gpytorch
import torch
from linear_operator import to_dense
from torch import Tensor

from flockgp.errors import check_choice, check_count, check_positive
from flockgp.gp.lbfgs import batched_lbfgs
from flockgp.gp.linalg import GPCholeskyError, add_product_, jittered_cholesky, masked_gram
from flockgp.runtime import STOP

__all__ = [
    "ADAM_LR",
    "LBFGS_FIRST_STEP",
    "MAX_ITERS",
    "FitOptions",
    "Optimizer",
    "batched_lbfgs",
    "closed_form_kernel",
    "exact_mll",
    "import_optimizers",
    "minimize",
    "positive_flags",
]

#: the most iterations a fit takes: beyond it even a small flock's fit runs for minutes at
#: every refit, which no setting of the paper's needs (a larger value is refused, not run)
MAX_ITERS = 100_000
ITERS_WHY = "iterations of one fit"
#: Adam's step size where ``gp.fit.lr`` is null
ADAM_LR = 0.05
#: L-BFGS's first trial step's length where ``gp.fit.lr`` is null: L-BFGS-B's unit step
#: (its first step is 1 / |g|_2 times -g), at most a factor of e in any positive
#: hyperparameter (they move in log coordinates)
LBFGS_FIRST_STEP = 1.0


class Optimizer(str, Enum):
    """The optimizer of a hyperparameter fit (:class:`FitOptions`)."""

    adam = "adam"
    lbfgs = "lbfgs"


@dataclass
class FitOptions:
    """How the hyperparameters are fitted (the ``gp.fit`` config node).

    Every fit after the first is warm-started from the last hyperparameters.

    - ``adam``: ``iters`` steps of size ``lr`` on the sum of the GPs' objectives. Adam is
      elementwise, so each GP moves as if it were fitted alone (what lets
      :meth:`flockgp.gp.model.GPModel.chunks` fit in chunks of agents).
    - ``lbfgs``: L-BFGS (:func:`flockgp.gp.lbfgs.batched_lbfgs`) run for every GP of the
      batch separately, in one batch (no loop over GPs): each GP has its own curvature pairs
      (``LBFGS_HISTORY``), its own line search and its own stopping test, so that, as with
      Adam, a GP moves exactly as if fitted alone.
      One L-BFGS over the summed objective (torch's ``LBFGS``) would couple the independent
      GPs through its shared line search and curvature pairs: the GPs whose targets are pure
      noise, whose objective keeps rising as the outputscale goes to 0 and the lengthscale to
      infinity, then set the step of all and drive their raw parameters to extreme values,
      where the kernel matrices are not positive definite in floating point. The GPs run
      asynchronously: each evaluation computes every GP still running at its own next point.
      Positive hyperparameters (softplus-constrained raw values: lengthscales, outputscales,
      the noise) move in log coordinates, as scikit-learn's do. The line search is for the
      weak Wolfe conditions (``LBFGS_WOLFE``; at most ``LBFGS_LINE_SEARCH_EVALS``
      evaluations), doubling the step and then interpolating a cubic in the bracket; it
      rejects any trial step whose objective or gradient is not finite; its first trial step
      is the quasi-Newton step 1, at the first iteration (no curvature yet) a step of length
      ``lr`` along -g, 1 by default, as L-BFGS-B's (scikit-learn's optimizer). A GP stops at
      ``LBFGS_TOLERANCE_GRAD``, ``LBFGS_TOLERANCE_CHANGE`` or ``LBFGS_TOLERANCE_RELATIVE``
      (scipy's test), or when its line search finds no decrease; ``iters`` bounds its
      iterations and 1.25 ``iters`` its evaluations of the objective (torch's default
      ``max_eval``). Where the kind's objective evaluates a subset of its GPs
      (:meth:`flockgp.gp.model.GPModel.takes_index`: the exact GP and SGPR), an evaluation
      computes the GPs still running alone.

    Both optimize objectives that stay defined: the exact GP's Cholesky adds an escalating
    jitter where it fails (:func:`exact_mll`), the sparse kinds' that of gpytorch. A trial
    step at which gpytorch raises (a NaN or not positive definite matrix even with its jitter)
    counts as failed for every GP it evaluated, the one case in which L-BFGS's GPs interact.

    Attributes:
        optimizer: ``adam`` or ``lbfgs`` (:class:`Optimizer`).
        iters: iterations of the first fit.
        lr: Adam's step size, None: ``ADAM_LR``; L-BFGS's first trial step's length in its
            coordinates, None: ``LBFGS_FIRST_STEP`` (:func:`flockgp.gp.lbfgs.batched_lbfgs`).
            :attr:`step_size` is the number used (None stays None, so that
            ``dataclasses.replace`` with another optimizer takes that optimizer's).
        warm_iters: iterations of each later fit; None: ``iters``.
        members: K (exact GP only): fit the hyperparameters of batch members 0..K-1 only,
            each its own, and give member b those of member b mod K (the members of a batch
            are scenarios of one flock, with the same unknown forces, so a fit's cost need
            not grow with the batch); None: every member its own fit.

    Raises:
        ParameterError: naming the field at fault (an unknown optimizer, a count that is not
            a positive integer, an lr that is not positive).
    """

    optimizer: Optimizer = Optimizer.adam
    iters: int = 100
    lr: float | None = None
    warm_iters: int | None = 20
    members: int | None = None

    def __post_init__(self):
        self.optimizer = check_choice("optimizer", self.optimizer, Optimizer)
        self.iters = check_count("iters", self.iters, most=MAX_ITERS, why=ITERS_WHY)
        if self.members is not None:
            self.members = check_count("members", self.members)
        if self.lr is not None:
            self.lr = check_positive("lr", self.lr)
        self.warm_iters = (
            self.iters
            if self.warm_iters is None
            else check_count("warm_iters", self.warm_iters, most=MAX_ITERS, why=ITERS_WHY)
        )

    @property
    def step_size(self) -> float:
        """The step size used: ``lr``, or the optimizer's (``ADAM_LR``, ``LBFGS_FIRST_STEP``)."""
        if self.lr is not None:
            return self.lr
        return ADAM_LR if self.optimizer is Optimizer.adam else LBFGS_FIRST_STEP


def import_optimizers(options: FitOptions) -> None:
    """Import what the optimizer's first construction imports, before a fit's clock starts.

    torch's optimizers import ``torch._dynamo`` on first use (about a second), which a
    sweep's first job would otherwise report as fit time. L-BFGS
    (:func:`flockgp.gp.lbfgs.batched_lbfgs`) uses no torch optimizer and imports nothing.

    Args:
        options: the fit's options.
    """
    if options.optimizer is Optimizer.adam:
        import torch._dynamo  # noqa: F401 - torch.optim.Optimizer.__init__ imports it


def positive_flags(modules: Iterable[torch.nn.Module], params: list[Tensor]) -> list[bool]:
    """Which of ``params`` L-BFGS moves in log coordinates: the raw values of positive ones.

    A raw value r of a positive quantity is one with softplus(r) above a lower bound:
    gpytorch's ``Positive`` and ``GreaterThan`` constraints, enforced, with their default
    softplus transform (:func:`flockgp.gp.lbfgs.batched_lbfgs`).

    Args:
        modules: the modules that own the parameters (gpytorch modules, with constraints).
        params: the parameters.

    Returns:
        One flag per parameter.
    """
    softplus = set()
    for module in modules:
        for _, param, constraint in module.named_parameters_and_constraints():
            if (
                isinstance(constraint, gpytorch.constraints.GreaterThan)
                and constraint.enforced
                and _is_softplus(constraint._transform)
            ):
                softplus.add(id(param))
    return [id(p) in softplus for p in params]


def _is_softplus(transform) -> bool:
    """softplus(r) = log(1 + e^r), as a function or as gpytorch's ``torch.nn.Softplus()``."""
    if transform is torch.nn.functional.softplus:
        return True
    return isinstance(transform, torch.nn.Softplus) and transform.beta == 1


def minimize(
    params: Iterable[torch.nn.Parameter],
    loss: Callable[[], Tensor],
    options: FitOptions,
    iters: int,
    batch_shape: tuple[int, ...] = (),
    subsets: bool = False,
    positive: Sequence[bool] | None = None,
    group: int | None = None,
) -> float:
    """Minimize ``loss()`` over ``params`` for ``iters`` iterations.

    Adam minimizes the sum of the problems' objectives, L-BFGS each one
    (:class:`FitOptions`). Either ends early, at the parameters reached, where the run is
    stopping (:data:`flockgp.runtime.STOP`, set by a SIGINT or SIGTERM).

    Args:
        params: the parameters, each with ``batch_shape`` leading (for L-BFGS).
        loss: ``loss()`` -> the objectives of ``batch_shape`` independent problems (a scalar
            for one).
        options: the optimizer and its step size.
        iters: the iterations.
        batch_shape: the problems' batch shape (the GPs' (n, B, d)); () for one problem.
        subsets: ``loss(index)`` evaluates the problems ``index`` alone (L-BFGS evaluates
            those still searching, :func:`flockgp.gp.lbfgs.batched_lbfgs`).
        positive: per parameter, whether L-BFGS moves it in log coordinates (the raw value
            of a softplus-constrained positive quantity, :func:`positive_flags`); Adam moves
            the raw values.
        group: with ``subsets``, the most GPs of one evaluation (L-BFGS,
            :func:`flockgp.gp.lbfgs.batched_lbfgs`); None: all of a round's.

    Returns:
        The wall time [s].
    """
    start = time.perf_counter()
    params = list(params)
    if STOP.is_set():
        return 0.0
    if options.optimizer is Optimizer.adam:

        def closure() -> Tensor:
            opt.zero_grad(set_to_none=True)
            value = loss().sum()
            value.backward()
            return value

        opt = torch.optim.Adam(params, lr=options.step_size)
        for _ in range(iters):
            if STOP.is_set():  # the run is stopping (a SIGINT or SIGTERM)
                break
            opt.step(closure)
    else:
        batched_lbfgs(
            params, loss, tuple(batch_shape), options.step_size, iters, subsets, positive, group
        )
    return time.perf_counter() - start


def _log_likelihood(a: Tensor, y: Tensor, count: Tensor, jitter: float, w: Tensor | None):
    """log N(y; 0, A) / c, with the factor of A (+ e I where it needs the jitter, relative to
    the valid slots' w (*, m) mean diagonal) and alpha = A^-1 y (*, m, 1), which the gradient
    reuses; :class:`flockgp.gp.linalg.GPCholeskyError` where even the largest jitter fails."""
    chol, bad, used = jittered_cholesky(a, jitter=jitter, mask=w)
    if bool(bad.any()):  # a line search rejects the step; Adam's fit stops, naming the GP
        raise GPCholeskyError("K + s^2 I", tuple(int(i) for i in torch.nonzero(bad)[0]), used)
    alpha = torch.cholesky_solve(y.unsqueeze(-1), chol)
    quad = (y.unsqueeze(-1) * alpha).sum((-2, -1))
    logdet = 2.0 * torch.diagonal(chol, dim1=-2, dim2=-1).log().sum(-1)
    return -0.5 * (quad + logdet + count * math.log(2 * math.pi)) / count, chol, alpha


def _log_likelihood_da(chol: Tensor, alpha: Tensor, g: Tensor) -> Tensor:
    """d(g log N(y; 0, A)) / dA = g (alpha alpha^T - A^-1) / 2 (Rasmussen and Williams, eq.
    5.9), g (*, 1, 1) the upstream gradient over the count; a new tensor."""
    m = chol.shape[-1]
    out = torch.cholesky_inverse(chol)
    if out.mT.is_contiguous():  # LAPACK's column-major result: the same symmetric values,
        out = out.mT  # row-major as the kernel matrices it meets
    if out.shape[:-2] != alpha.shape[:-2]:  # one matrix for several target vectors
        out = out.expand(*_batch(out.shape[:-2], alpha.shape[:-2]), m, m).contiguous()
    out.neg_()
    add_product_(out, alpha, alpha.mT)  # in place: no m x m temporaries
    return out.mul_(0.5 * g)


class _GaussianLogLik(torch.autograd.Function):
    """log N(y; 0, A) / c for a batch of SPD matrices A (*, m, m), targets y (*, m) and counts
    c (*,) (the valid points; None: m), with the analytic gradient
    dA = (alpha alpha^T - A^-1) / (2c), alpha = A^-1 y (the gradient of Rasmussen and
    Williams, eq. 5.9): one Cholesky inverse instead of autograd through the factorization,
    a backward pass of fewer operations.

    Where A does not factor (not positive definite in floating point), the matrix factored is
    A + e I with the escalating relative jitter e of :func:`flockgp.gp.linalg.
    jittered_cholesky` (from ``jitter``), and value and gradient are both those of
    log N(y; 0, A + e I) (e held constant): an optimizer sees one consistent function. Where
    even the largest jitter fails, :class:`flockgp.gp.linalg.GPCholeskyError` (a line search
    rejects the step; an Adam fit stops, naming the GP). For a
    masked Gram matrix, w (*, m) gives its valid slots (the jitter's scale is theirs)."""

    @staticmethod
    def forward(ctx, a, y, count=None, jitter: float = 1e-8, w: Tensor | None = None):
        if count is None:
            count = y.new_full((), float(y.shape[-1])).expand(y.shape[:-1])
        value, chol, alpha = _log_likelihood(a, y, count, jitter, w)
        ctx.save_for_backward(chol, alpha, count)
        return value

    @staticmethod
    def backward(ctx, grad: Tensor):
        chol, alpha, count = ctx.saved_tensors
        g = (grad / count)[..., None, None]
        da = _log_likelihood_da(chol, alpha, g) if ctx.needs_input_grad[0] else None
        dy = -(alpha * g).squeeze(-1) if ctx.needs_input_grad[1] else None
        return da, dy, None, None, None


def _batch(*shapes) -> torch.Size:
    """The broadcast of shapes (at once where all are equal, the common case)."""
    first = shapes[0]
    if all(shape == first for shape in shapes[1:]):
        return torch.Size(first)
    return torch.broadcast_shapes(*shapes)


def _inner(a: Tensor, b: Tensor) -> Tensor:
    """sum_ij a_ij b_ij of matrices (*, m, m), (*,), without an m x m temporary."""
    shape = _batch(a.shape, b.shape)
    a, b = a.expand(shape).flatten(-2), b.expand(shape).flatten(-2)
    return (a.unsqueeze(-2) @ b.unsqueeze(-1)).squeeze(-1).squeeze(-1)


def _sq_dist(xs: Tensor) -> Tensor:
    """|xs_i - xs_j|^2 (*, m, m) of inputs (*, m, p) that require a gradient, in gpytorch's
    ``sq_dist``'s operations (centred, by one matrix product, clamped at 0), so that the
    values are gpytorch's to the bit."""
    xs = xs - xs.mean(-2, keepdim=True)
    norm = xs.pow(2).sum(dim=-1, keepdim=True)
    pad = torch.ones_like(norm)
    left = torch.cat([-2.0 * xs, norm, pad], dim=-1)
    right = torch.cat([xs, pad, norm], dim=-1)
    return left.matmul(right.transpose(-2, -1)).clamp_min_(0)


def closed_form_kernel(covar_module) -> bool:
    """Whether :func:`exact_mll` differentiates ``covar_module`` in closed form.

    Args:
        covar_module: a gpytorch kernel.

    Returns:
        True for ScaleKernel(RBFKernel) and ScaleKernel(MaternKernel) with nu = 3/2 or 5/2,
        neither with active_dims.
    """
    return _stationary_leaf(covar_module) is not None


def _stationary_leaf(covar_module) -> tuple[object, float | None] | None:
    """(base kernel, nu) of ScaleKernel(RBFKernel) (nu None) or ScaleKernel(MaternKernel) with
    nu = 3/2 or 5/2, neither with active_dims; None for any other kernel."""
    k = gpytorch.kernels
    if not isinstance(covar_module, k.ScaleKernel) or covar_module.active_dims is not None:
        return None
    base = covar_module.base_kernel
    if base.active_dims is not None:
        return None
    if type(base) is k.RBFKernel:
        return base, None
    if type(base) is k.MaternKernel and float(base.nu) in (1.5, 2.5):
        return base, float(base.nu)
    return None


class _ScaledStationaryLogLik(torch.autograd.Function):
    """log N(y; 0, A) / c with A = o k(X, X) + s^2 I (masked as :func:`exact_mll`), for k the
    ARD squared-exponential or Matern 3/2, 5/2 kernel, with the gradients in the lengthscales
    l (*, 1, p) (or (*, 1, 1) shared), the outputscale o (*,) and the noise s^2 (*, 1, 1)
    in closed form: no autograd through the kernel.

    With G = dvalue/dA (:func:`_log_likelihood_da`; times w w^T for a mask), F = k(X, X) and
    r_ij = |(x_i - x_j) / l| (Rasmussen and Williams, eqs. 4.9, 4.17 and 5.9):

    - ds^2 = tr G; do = sum_ij G_ij F_ij;
    - dl_k = (o / l_k) sum_ij G_ij Q_ij (x_ik - x_jk)^2 / l_k^2, with Q = dF/d(r^2 / 2) times
      -1: Q = F (squared exponential), Q = 3 e^-t (Matern 3/2) and Q = 5/3 (1 + t) e^-t
      (Matern 5/2), t = sqrt(2 nu) r. The double sum is sum_i u_ik^2 (R_i + C_i) - 2 u_k^T
      (G * Q) u_k, u = X / l centred, R and C the row and column sums of G * Q: O(m^2 p).

    The forward pass is gpytorch's ``ScaleKernel`` over ``RBFKernel`` or ``MaternKernel``
    (on inputs that require a gradient) in its own operations, so that with ARD lengthscales
    over p > 1 inputs (flockgp's kernels) the value is gpytorch's to the bit; with one
    lengthscale gpytorch takes another branch (``RBFCovariance``, ``MaternCovariance``), equal
    to round-off. The gradient equals autograd's to round-off; pairs of points at zero
    distance (F = 1 in floating point) add nothing to the lengthscales' gradient, where the
    expansion would add its round-off. The inputs X take no gradient; the targets y do."""

    @staticmethod
    def forward(ctx, x, lengthscale, outputscale, noise, y, count, w, nu, jitter):
        if nu is None:  # gpytorch's RBFKernel.forward and postprocess_rbf
            u = x.div(lengthscale)
            base = _sq_dist(u).div_(-2).exp_()
            q = base
        else:  # gpytorch's MaternKernel.forward
            u = (x - x.mean(dim=-2, keepdim=True)).div(lengthscale)
            distance = _sq_dist(u).clamp_min_(1e-30).sqrt_()
            e = torch.exp(-math.sqrt(nu * 2) * distance)
            if nu == 1.5:
                base = (math.sqrt(3) * distance).add(1) * e
                q = 3.0 * e
            else:  # (1 + sqrt(5) r + 5/3 r^2) e, in place where the values stay gpytorch's
                linear = (math.sqrt(5) * distance).add_(1)
                q = (linear * e).mul_(5.0 / 3.0)
                base = linear.add_(distance.square_().mul_(5.0 / 3.0)).mul_(e)
            del distance, e
        a = base.mul(outputscale.view(*outputscale.shape, 1, 1))
        if a.shape[:-2] != count.shape:  # hyperparameters or inputs shared over the batch
            a = a.expand(*count.shape, *a.shape[-2:]).clone()
        # + s^2 I on the diagonal alone: the values of K + s^2 I, without two m x m passes
        a.diagonal(dim1=-2, dim2=-1).add_(noise.squeeze(-1))
        a = masked_gram(a, w, inplace=True)
        value, chol, alpha = _log_likelihood(a, y, count, jitter, w)
        ctx.y_shape = y.shape
        ctx.save_for_backward(u, base, q, chol, alpha, count, w, lengthscale, outputscale, noise)
        return value

    @staticmethod
    def backward(ctx, grad):
        u, base, q, chol, alpha, count, w, lengthscale, outputscale, noise = ctx.saved_tensors
        scale = (grad / count)[..., None, None]
        need = ctx.needs_input_grad
        d_y = -(alpha * scale).squeeze(-1).sum_to_size(ctx.y_shape) if need[4] else None
        if not any(need[1:4]):
            return None, None, None, None, d_y, None, None, None, None
        g = _log_likelihood_da(chol, alpha, scale)
        if w is not None:
            g.mul_(w.unsqueeze(-1) * w.unsqueeze(-2))
        d_ls = d_os = d_noise = None  # the noise's and the outputscale's first: G is
        # overwritten by G * Q below
        if need[3]:
            d_noise = g.diagonal(dim1=-2, dim2=-1).sum(-1)[..., None, None]
            d_noise = d_noise.sum_to_size(noise.shape)
        if need[2]:
            d_os = _inner(g, base).sum_to_size(outputscale.shape)
        if need[1]:
            # pairs at zero distance (the diagonal, duplicates: F = 1 to round-off) add
            # nothing; left in, the expansion below would add their round-off
            gq = g.mul_(q).masked_fill_(base == 1.0, 0.0)
            u = u - u.mean(-2, keepdim=True)
            rows = gq.sum(-1) + gq.sum(-2)  # (*, m)
            quad = (u * (gq @ u)).sum(-2)  # (*, p)
            total = (u.square() * rows.unsqueeze(-1)).sum(-2) - 2.0 * quad
            d_ls = (total * outputscale.unsqueeze(-1)).unsqueeze(-2) / lengthscale
            d_ls = d_ls.sum_to_size(lengthscale.shape)
        return None, d_ls, d_os, d_noise, d_y, None, None, None, None


def exact_mll(
    covar_module,
    likelihood,
    train_x: Tensor,
    train_y: Tensor,
    mask: Tensor | None = None,
    jitter: float = 1e-8,
    subset: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """log p(y | X, theta) / m of a batch of zero-mean exact GPs, by one batched Cholesky.

    The value of gpytorch's ``ExactMarginalLogLikelihood`` (without priors):
    log p(y) = -1/2 y^T (K + s^2 I)^-1 y - sum log diag(chol(K + s^2 I)) - m/2 log(2 pi).
    The kernel is evaluated through ``forward`` on plain tensors (sums and products
    densified). Where K + s^2 I does not factor, a relative jitter from ``jitter`` up is added
    (:class:`_GaussianLogLik`).

    With a mask, the marginal likelihood of the valid points alone, divided by their number,
    from K_eff = (w w^T) * (K + s^2 I) + diag(1 - w) and targets 0 at the masked slots:
    K_eff is the valid block and an identity block, which adds nothing to the quadratic form
    or the log-determinant, and the gradient of the masked entries is 0.

    For ScaleKernel(RBFKernel) and ScaleKernel(MaternKernel) with nu = 3/2 or 5/2 (without
    active_dims), the gradient in the hyperparameters is in closed form
    (:class:`_ScaledStationaryLogLik`), the value gpytorch's to the bit.

    Args:
        covar_module: the gpytorch kernel, batch shape (*batch,).
        likelihood: the GaussianLikelihood (its noise s^2 (*batch, 1)).
        train_x: normalized inputs (*batch, m, p).
        train_y: normalized targets (*batch, m) (0 at masked slots).
        mask: w (*batch, m), 1 valid and 0 not (ragged data sets, :mod:`flockgp.gp.data`);
            None: every slot valid.
        jitter: the first relative jitter where K + s^2 I does not factor.
        subset: a map of the kernel's and likelihood's batch (*batch, ...) to the k GPs of
            ``train_x`` (k, m, p) (:meth:`flockgp.gp.model.GPModel.take`): the objective of
            those GPs alone, differentiable in the whole batch's hyperparameters; None: the
            batches agree. The closed-form kernels only (:func:`closed_form_kernel`).

    Returns:
        (*batch,) or (k,), differentiable in the hyperparameters.

    Raises:
        ValueError: a ``subset`` for another kernel.
        flockgp.gp.linalg.GPCholeskyError: a K + s^2 I that does not factor even with the
            largest jitter (a ``torch.linalg.LinAlgError``).
    """
    m = train_y.shape[-1]
    leaf = None if train_x.requires_grad else _stationary_leaf(covar_module)
    if subset is not None and leaf is None:
        raise ValueError("a subset of the GPs needs a closed-form kernel (closed_form_kernel)")
    if leaf is not None:
        base, nu = leaf
        lengthscale, outputscale = base.lengthscale, covar_module.outputscale
        noise = likelihood.noise
        if subset is not None:
            lengthscale, outputscale, noise = map(subset, (lengthscale, outputscale, noise))
        noise = noise.unsqueeze(-1)
        batch = _batch(
            train_x.shape[:-2], train_y.shape[:-1], lengthscale.shape[:-2], outputscale.shape,
            noise.shape[:-2], () if mask is None else mask.shape[:-1],
        )  # fmt: skip
        w = None if mask is None else mask.to(train_x.dtype).expand(*batch, m)
        count = train_y.new_full(batch, float(m)) if w is None else w.sum(-1).clamp_min(1.0)
        return _ScaledStationaryLogLik.apply(
            train_x, lengthscale, outputscale, noise, train_y, count, w, nu, jitter
        )
    K = to_dense(covar_module.forward(train_x, train_x))
    noise = likelihood.noise.unsqueeze(-1)  # (..., 1, 1)
    eye = torch.eye(m, dtype=K.dtype, device=K.device)
    a = K + noise * eye
    if mask is None:
        count = train_y.new_full((), float(m)).expand(a.shape[:-2])
        return _GaussianLogLik.apply(a, train_y, count, jitter)
    w = mask.to(K.dtype).expand(a.shape[:-1])
    a = masked_gram(a, w)
    return _GaussianLogLik.apply(a, train_y, w.sum(-1).clamp_min(1.0), jitter, w)
