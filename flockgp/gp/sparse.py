"""The inducing-point GP kinds, M points per GP:

- :class:`SGPR`: fitted by Titsias' collapsed bound (its noise Lambda = s^2 I). The posterior
  is gpytorch's by default, with the FITC-style diagonal correction
  Lambda = s^2 + diag(K_ff - Q_ff) (``gpytorch.settings.sgpr_diagonal_correction`` on): so its
  mean is not Titsias' predictive mean, and the prediction is not of the model the bound fitted.
  With the setting off it is Titsias' predictive distribution (mean and variance
  ``k(x*, x*) - Q(x*, x*) + k(x*, Z) Sigma k(Z, x*)``), where gpytorch's own variance is then
  DTC's;
- :class:`SVGP`: a whitened variational GP fitted by the ELBO, with q(u) at its closed-form
  optimum (:func:`set_optimal_variational`).

Both place their inducing points on the data at a refit (SGPR then learns them with the
hyperparameters). By default they refit when the data grew by 25% (:data:`REFIT_GROWTH`) from
M = 50 inducing points on, and at every switch below (``refit_growth`` 1; other growths by
``gp.schedule.refit_growth``, :class:`flockgp.gp.learner.Schedule`). A switch between refits
keeps each GP's inducing points or places new ones on the data, whichever bounds it better
(:meth:`_Sparse.switch_data`), and rebuilds the posterior in closed form at the last
hyperparameters (SGPR's collapsed posterior; SVGP's q(u) at its optimum).

Ragged data (a validity mask, :class:`flockgp.gp.data.Variance`): the masked data points carry
no information (zero rows of K_fu, zero targets), and a GP with c valid points below M keeps
only min(M, c) of its inducing points (the others are decoupled by an identity block of K_uu,
:func:`masked_kernels`), so each kind equals itself on the valid points
alone. SGPR's collapsed bound is always computed here (:func:`collapsed_bound`, equal to
gpytorch's and cheaper), over the valid points where masked (the masked trace entries zeroed,
and the log-determinant of the masked noise block, n_masked log s^2, taken out); SVGP's ELBO
is computed here with ragged data, its likelihood sum weighted by the mask. Both are divided
by the number of valid points, as gpytorch divides by m.
"""

from __future__ import annotations

import math
from typing import ClassVar

import gpytorch
import torch
from linear_operator import to_dense
from linear_operator.utils.cholesky import psd_safe_cholesky
from torch import Tensor
from torch.autograd.function import once_differentiable

from flockgp.errors import ParameterError, check_count
from flockgp.gp.features import Inputs
from flockgp.gp.fit import FitOptions
from flockgp.gp.kernels import rbf
from flockgp.gp.linalg import add_product_, masked_gram, robust_cholesky, triangular_inverse
from flockgp.gp.model import GPModel, ModelKind

__all__ = [
    "SGPR",
    "SVGP",
    "collapsed_bound",
    "initial_inducing",
    "masked_elbo",
    "masked_inducing",
    "masked_kernels",
    "set_optimal_variational",
]

#: the data growth that refits a sparse GP's hyperparameters from :data:`REFIT_GROWTH_FROM`
#: inducing points on, where the schedule names none: at 25% more data. experiment=ablation_gp
#: (docs/results.md) keeps every number within its seed spread there at M = 50 and 100, and
#: loses the flock on some seeds at M = 10, which therefore refits at every switch.
REFIT_GROWTH = 1.25
#: the fewest inducing points that refit at :data:`REFIT_GROWTH`, not at every switch: the
#: configured M (``gp.model.inducing``), whatever the budget
REFIT_GROWTH_FROM = 50


def initial_inducing(train_x: Tensor, num: int) -> Tensor:
    """min(num, m) inducing points, evenly spaced over the m samples of train_x.

    Args:
        train_x: training inputs (..., m, p).
        num: M, the most inducing points.

    Returns:
        A copy of the picked points (..., min(num, m), p).
    """
    m = train_x.shape[-2]
    idx = torch.linspace(0, m - 1, min(int(num), m), device=train_x.device).round().long()
    return train_x[..., idx, :].clone()


def masked_inducing(train_x: Tensor, num: int, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Inducing points of ragged data, each GP's as if its valid points were all its data.

    M = min(num, m) points per GP, of which the first min(M, c) are those that
    :func:`initial_inducing` picks from the c valid points alone (the same float32 linspace
    arithmetic) and the rest copies of the first point, masked out.

    Args:
        train_x: training inputs (..., m, p).
        num: M, the most inducing points.
        mask: the valid slots (..., m) as 0/1, the first c of each GP's m.

    Returns:
        tuple: (z, valid), the points (..., M, p) and their validity (..., M) as 0/1.
    """
    m = train_x.shape[-2]
    big_m = min(int(num), m)
    count = mask.sum(-1, keepdim=True).to(torch.float32)  # (..., 1)
    steps = count.clamp_max(float(big_m))  # min(M, c) per GP
    j = torch.arange(big_m, dtype=torch.float32, device=train_x.device)
    # torch.linspace(0, c - 1, steps): step * j below the halfway point, end - step * (steps -
    # 1 - j) above it (ATen's kernel), then rounded
    step = (count - 1) / (steps - 1).clamp_min(1.0)
    up = step * j
    down = (count - 1) - step * (steps - 1 - j)
    pos = torch.where(j < torch.div(steps, 2, rounding_mode="floor"), up, down)
    pos = torch.where(steps == 1, torch.zeros_like(pos), pos)  # linspace's single point: start
    valid = j < steps
    idx = torch.where(valid, pos.round(), torch.zeros_like(pos)).long()
    z = torch.gather(train_x, -2, idx.unsqueeze(-1).expand(*idx.shape, train_x.shape[-1]))
    return z.clone(), valid.to(train_x.dtype)


def masked_kernels(kernel, z: Tensor, x: Tensor, v: Tensor | None, w: Tensor | None):
    """K_uu and K_uf with masked inducing points and data.

    K_uu_eff = (v v^T) * K_uu + diag(1 - v), K_uf rows and columns zero where masked. A
    masked inducing point is then decoupled (an identity block) and a masked data point
    carries no information, so a sparse GP equals itself on the valid points alone.

    Args:
        kernel: the gpytorch kernel.
        z: inducing points (..., M, p), normalized.
        x: data inputs (..., m, p), normalized.
        v: the valid inducing points (..., M) as 0/1; None: all.
        w: the valid data points (..., m) as 0/1; None: all.

    Returns:
        tuple: (K_uu (..., M, M), K_uf (..., M, m)), dense.
    """
    kuu = to_dense(kernel(z, z))
    kuf = to_dense(kernel(z, x))
    if v is not None:
        kuu = masked_gram(kuu, v)
        kuf = kuf * v.unsqueeze(-1)
    if w is not None:
        kuf = kuf * w.unsqueeze(-2)
    return kuu, kuf


@torch.no_grad()
def set_optimal_variational(
    model: SVGP,
    likelihood,
    train_x: Tensor,
    train_y: Tensor,
    mask: Tensor | None = None,
    inducing_mask: Tensor | None = None,
):
    """Set the SVGP's q(v) to the ELBO's optimum for the current hyperparameters (in place).

    Whitened, u = L v with L L^T = K_uu + jitter I (Titsias 2009):
    S = (I + s^-2 A A^T)^-1, m = s^-2 S A y with A = L^-1 K_uf. With a Gaussian likelihood
    this closed-form step replaces many optimizer steps on the variational parameters (the
    natural-gradient step of size 1); the model stays an SVGP.

    Args:
        model: the :class:`SVGP` (its variational strategy and kernel).
        likelihood: its GaussianLikelihood (noise s^2 (n, B, d, 1)).
        train_x: normalized inputs (n, B, d, m, p).
        train_y: normalized targets (n, B, d, m), 0 at masked slots.
        mask: the valid data points (n, B, d, m) as 0/1 (ragged data,
            :func:`masked_kernels`); None: all.
        inducing_mask: the valid inducing points (n, B, d, M) as 0/1; a masked one gets
            q = N(0, 1), its prior. None: all.
    """
    strat = model.variational_strategy
    z = strat.inducing_points
    kuu, kuf = masked_kernels(model.covar_module, z, train_x, inducing_mask, mask)
    eye = torch.eye(kuu.shape[-1], dtype=kuu.dtype, device=kuu.device)
    chol = torch.linalg.cholesky(kuu + strat.jitter_val * eye)
    a = torch.linalg.solve_triangular(chol, kuf, upper=False)
    noise = likelihood.noise.unsqueeze(-1)  # (..., 1, 1)
    s = torch.cholesky_inverse(torch.linalg.cholesky(eye + (a @ a.mT) / noise))
    mean = (s @ (a @ train_y.unsqueeze(-1))).squeeze(-1) / noise.squeeze(-1)
    dist = strat._variational_distribution
    dist.variational_mean.data.copy_(mean)
    dist.chol_variational_covar.data.copy_(torch.linalg.cholesky(0.5 * (s + s.mT)))
    strat.variational_params_initialized.fill_(1)
    strat._clear_cache()


def _collapsed(kernel, likelihood, z, x, y, v, w) -> Tensor:
    return collapsed_bound(kernel, likelihood.noise, z, x, y, v, w)


def collapsed_bound(kernel, noise: Tensor, z: Tensor, x: Tensor, y: Tensor, v, w) -> Tensor:
    """Titsias' collapsed bound per valid point.

    [log N(y | 0, Q + s^2 I) - tr(K - Q) / (2 s^2)] / c over the c valid points, with
    Q = K_fu K_uu^-1 K_uf from the valid inducing points; by the matrix determinant lemma and
    Woodbury's identity, O(m M^2). The value gpytorch's ExactMarginalLogLikelihood gives an
    InducingPointKernel model (tested), in fewer passes over the (M, m) matrices, which bound
    a large flock's fit. Its gradient in K_uu, K_uf, diag K_ff and s^2 is in closed form
    (:class:`_CollapsedBound`); autograd takes it on through the kernel.

    Args:
        kernel: the gpytorch kernel.
        noise: s^2 (*batch, 1).
        z: inducing points (*batch, M, p), normalized.
        x: data inputs (*batch, m, p), normalized.
        y: targets (*batch, m), 0 where masked.
        v: the valid inducing points (*batch, M) as 0/1; None: all.
        w: the valid data points (*batch, m) as 0/1; None: all m valid.

    Returns:
        The bound (*batch,), differentiable in the kernel, noise and inducing points.
    """
    kuu, kuf = masked_kernels(kernel, z, x, v, w)
    kff = to_dense(kernel(x, x, diag=True))
    count = w.sum(-1) if w is not None else y.new_full(y.shape[:-1], float(y.shape[-1]))
    return _CollapsedBound.apply(kuu, kuf, kff, noise, y, w, count)


class _CollapsedBound(torch.autograd.Function):
    """Titsias' collapsed bound per valid point (:func:`collapsed_bound`) from A = K_uu
    (*, M, M), B = K_uf (*, M, m), the diagonal k of K_ff (*, m), s^2 (*, 1), y (*, m), the
    valid points w (*, m) (None: all; B's masked columns are zero) and their count c (*,),
    with its gradient in closed form: no autograd through the two Cholesky factorizations,
    whose backward passes over many small matrices bound a large flock's fit.

    With S = A + B B^T / s^2 (so that Q + s^2 I = s^2 (I + B^T A^-1 B / s^2) and, by the
    determinant lemma, log|Q + s^2 I| = log|S| - log|A| + c log s^2), a = S^-1 B y and
    W = diag(w), the bound is -D / (2c) with

        D = y^T y / s^2 - (By)^T a / s^4 + log|S| - log|A| + c log s^2 + c log 2 pi
            + (w^T k - tr(W B^T A^-1 B)) / s^2,

    and its differentials (d log|X| = tr(X^-1 dX), d X^-1 = -X^-1 dX X^-1):

    - dD/dA = a a^T / s^4 + S^-1 - A^-1 + A^-1 B W B^T A^-1 / s^2;
    - dD/dB = -2 a (y - B^T a / s^2)^T / s^4 + 2 S^-1 B / s^2 - 2 A^-1 B W / s^2;
    - dD/dk = w / s^2, dD/dy = 2 (y - B^T a / s^2) / s^2;
    - dD/ds^2 = -y^T y / s^4 + 2 (By)^T a / s^6 - |B^T a|^2 / s^8 - tr(S^-1 B B^T) / s^4
      + c / s^2 - (w^T k - tr(W B^T A^-1 B)) / s^4.

    They are evaluated in the whitened factors of the forward pass: A = L L^T, U = L^-1 B
    (whose masked columns are zero, so U W = U), P = I + U U^T / s^2 = C C^T, so that
    S = L P L^T, c = C^-1 U y and a = L^-T b with b = C^-T c. Then

    - dD/dA = L^-T (P^-1 + U U^T / s^2 - I + b b^T / s^4) L^-1;
    - dD/dB = L^-T (2 (P^-1 - I) U / s^2 - 2 b (y - U^T b / s^2)^T / s^4);
    - tr(S^-1 B B^T) = tr(P^-1 U U^T), (By)^T a = |c|^2 and B^T a = U^T b;

    and, with F = P^-1 U U^T (so that P^-1 - I = -F / s^2, without the cancellation of
    P^-1 - I where U U^T / s^2 is small), P^-1 + U U^T / s^2 - I = F U U^T / s^4:
    one inverse of C, three triangular solves and three products per GP. It is not
    differentiable twice (``once_differentiable``).

    Where a factorization needs linear_operator's jitter (``psd_safe_cholesky``), value and
    gradient are those of the jittered matrix (the jitter held constant)."""

    @staticmethod
    def forward(ctx, kuu, kuf, kff, noise, y, w, count):
        chol = psd_safe_cholesky(kuu)
        a = torch.linalg.solve_triangular(chol, kuf, upper=False)  # (*, M, m): Q = A^T A
        eye = torch.eye(a.shape[-2], dtype=a.dtype, device=a.device)
        aat = a @ a.mT
        lb = psd_safe_cholesky(eye + aat / noise.unsqueeze(-1))
        c = torch.linalg.solve_triangular(lb, (a @ y.unsqueeze(-1)), upper=False).squeeze(-1)
        nu = noise.squeeze(-1)
        quad = (y.square().sum(-1) - c.square().sum(-1) / nu) / nu
        logdet = 2.0 * lb.diagonal(dim1=-2, dim2=-1).log().sum(-1) + count * nu.log()
        resid = kff - a.square().sum(-2)
        trace = (resid if w is None else resid * w).sum(-1) / nu
        value = -0.5 * (quad + logdet + count * math.log(2 * math.pi)) - 0.5 * trace
        ctx.save_for_backward(y, w, count, noise, chol, lb, a, aat, c, trace)
        return value / count.clamp_min(1.0)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        y, w, count, noise, chol, lb, u, uut, c, trace = ctx.saved_tensors
        nu = noise.squeeze(-1)  # (*,)
        nu_m = nu[..., None, None]
        # P^-1 - I = -F / s^2 with F = P^-1 U U^T: no cancellation where U U^T / s^2 is small
        # (noise over signal), which would cost float32 its digits
        f = torch.cholesky_inverse(lb) @ uut
        b = torch.linalg.solve_triangular(lb.mT, c.unsqueeze(-1), upper=True)  # (*, M, 1)
        ut_b = (u.mT @ b).squeeze(-1)  # B^T a (*, m)
        resid_y = y - ut_b / nu.unsqueeze(-1)  # y - B^T a / s^2
        scale = -0.5 * grad / count.clamp_min(1.0)  # dvalue/dD (*,)
        scale_m = scale[..., None, None]
        need = ctx.needs_input_grad
        g_kuu = g_kuf = g_kff = g_noise = g_y = None
        if need[0]:  # in place where it can: the (M, M) passes bound a large flock's fit
            bs = b / nu_m
            x = add_product_((f @ uut).div_(nu_m.square()), bs, bs.mT)
            x = torch.linalg.solve_triangular(chol.mT, x.mul_(scale_m), upper=True)  # L^-T X
            g_kuu = torch.linalg.solve_triangular(chol, x, upper=False, left=False)  # .. L^-1
        if need[1]:
            x = (f @ u).mul_(-2.0 * scale_m / nu_m.square())
            row = resid_y * (-2.0 * scale / nu.square()).unsqueeze(-1)
            add_product_(x, b, row.unsqueeze(-2))
            g_kuf = torch.linalg.solve_triangular(chol.mT, x, upper=True)
        if need[2]:
            ones = torch.ones_like(y) if w is None else w
            g_kff = ones * (scale / nu).unsqueeze(-1)
        if need[3]:
            trace_f = f.diagonal(dim1=-2, dim2=-1).sum(-1)  # s^2 (M - tr P^-1)
            d_nu = -y.square().sum(-1) / nu.square() + 2.0 * c.square().sum(-1) / nu**3
            d_nu = d_nu - ut_b.square().sum(-1) / nu**4 - trace_f / nu.square()
            d_nu = d_nu + count / nu - trace / nu
            g_noise = (d_nu * scale).unsqueeze(-1)
        if need[4]:
            g_y = 2.0 * resid_y / nu.unsqueeze(-1) * scale.unsqueeze(-1)
        return g_kuu, g_kuf, g_kff, g_noise, g_y, None, None


def masked_elbo(module: SVGP, kernel, noise: Tensor, x: Tensor, y: Tensor, v, w) -> Tensor:
    """gpytorch's VariationalELBO (whitened, Gaussian likelihood) over the valid points only.

    Per valid point: [sum_i w_i E_q log N(y_i | f_i, s^2) - KL(q(v) || N(0, I))] / c.

    Args:
        module: the :class:`SVGP` (its variational strategy and q(v)).
        kernel: its gpytorch kernel.
        noise: s^2 (*batch, 1).
        x: data inputs (*batch, m, p), normalized.
        y: targets (*batch, m).
        v: the valid inducing points (*batch, M) as 0/1, or None.
        w: the valid data points (*batch, m) as 0/1.

    Returns:
        The ELBO per valid point (*batch,).
    """
    strat = module.variational_strategy
    jit = float(strat.jitter_val)
    kuu, kuf = masked_kernels(kernel, strat.inducing_points, x, v, w)
    eye = torch.eye(kuu.shape[-1], dtype=kuu.dtype, device=kuu.device)
    chol = psd_safe_cholesky(kuu + jit * eye)
    a = torch.linalg.solve_triangular(chol, kuf, upper=False)
    dist = strat._variational_distribution
    mu, s_l = dist.variational_mean, dist.chol_variational_covar.tril()
    mean = (a.mT @ mu.unsqueeze(-1)).squeeze(-1)
    kff = to_dense(kernel(x, x, diag=True))
    var = kff + jit - a.square().sum(-2) + (s_l.mT @ a).square().sum(-2)
    s2 = noise  # (*, 1)
    ell = -0.5 * (((y - mean).square() + var) / s2 + s2.log() + math.log(2 * math.pi))
    logdet_s = 2.0 * s_l.diagonal(dim1=-2, dim2=-1).abs().log().sum(-1)
    kl = 0.5 * (s_l.square().sum((-2, -1)) + mu.square().sum(-1) - mu.shape[-1] - logdet_s)
    count = w.sum(-1).clamp_min(1.0)
    return ((ell * w).sum(-1) - kl) / count


class _Sparse(GPModel):
    """What SGPR and SVGP share: M inducing points per GP, placed on the data at each switch
    (:func:`initial_inducing`, :func:`masked_inducing`), with their validity
    ``inducing_valid`` (n, B, d, M) as 0/1 for ragged data (None: all valid).

    Args: as :class:`flockgp.gp.model.GPModel`, and ``inducing``: M, the most inducing points
    per GP (min(M, m) are used).

    Raises:
        ParameterError: as :class:`flockgp.gp.model.GPModel`; a kernel with hyperparameter
            priors (named ``kernel``: the objectives here have no prior term).
    """

    optional_buffers: ClassVar[tuple[str, ...]] = (*GPModel.optional_buffers, "inducing_valid")
    width_state: ClassVar[dict[str, tuple[str, ...]]] = {
        **GPModel.width_state,
        "inducing_valid": ("n", "B", "d", "*"),
    }
    inducing_valid: Tensor | None

    def __init__(
        self,
        kernel=rbf,
        *,
        batch_shape,
        inputs: Inputs = Inputs.velocity,
        noise_std: float = 1.0,
        jitter: float = 1e-8,
        fit: FitOptions | None = None,
        seed: int = 0,
        inducing: int = 50,
    ):  # the parameters spelled out: config nodes are checked against this signature
        super().__init__(
            kernel,
            batch_shape=batch_shape,
            inputs=inputs,
            noise_std=noise_std,
            jitter=jitter,
            fit=fit,
            seed=seed,
        )
        priors = [name for name, *_ in self.named_priors()]
        if priors:  # neither the collapsed bound nor the masked ELBO has a prior term
            raise ParameterError(
                "kernel",
                priors,
                f"{self.kind.value} fits without hyperparameter priors: drop them, or use the "
                "exact GP",
            )
        self.inducing_count = check_count("inducing", inducing)
        self._config["inducing"] = self.inducing_count
        self.register_buffer("inducing_valid", None)
        n, B, d = self.batch_shape
        self._new_points(torch.zeros(n, B, d, 0, self.input_dim))

    @property
    def refit_growth(self) -> float:
        """The data growth that refits where the schedule names none, by the inducing count.

        :data:`REFIT_GROWTH` from :data:`REFIT_GROWTH_FROM` inducing points on, else 1 (every
        switch).
        """
        return REFIT_GROWTH if self.inducing_count >= REFIT_GROWTH_FROM else 1.0

    def _new_points(self, z: Tensor) -> None:  # pragma: no cover - interface
        """Make the kind's inducing points z (n, B, d, M, p) (and what depends on them)."""
        raise NotImplementedError

    def _use_points(self, z: Tensor, tx: Tensor, ty: Tensor) -> None:
        """Make z (n, B, d, M, p) the inducing points for the data tx, ty (SVGP: and q(u))."""
        self._new_points(z)

    def set_data(self, tx, ty):
        """Place new inducing points on the data (:func:`initial_inducing`, or
        :func:`masked_inducing` for ragged data); SVGP's q(u) at its optimum.

        Args:
            tx: normalized inputs (n, B, d, m, p).
            ty: normalized targets (n, B, d, m).
        """
        self._use_points(self._place(tx), tx, ty)

    @torch.no_grad()
    def switch_data(self, tx, ty):
        """At a switch without a refit, keep each GP's inducing points where they bound the new
        data better than points placed on it anew.

        For each GP, the collapsed bound (:func:`collapsed_bound`, the ELBO at q(u)'s optimum
        for SVGP too) at the last hyperparameters, of its current points (learned at the last
        fit) and of the points :meth:`set_data` would place, over the new data; the higher
        wins. Where the count min(M, m) changed, the points are placed anew.

        Args:
            tx: normalized inputs (n, B, d, m, p).
            ty: normalized targets (n, B, d, m).
        """
        z_old, v_old = self.inducing().detach().clone(), self.inducing_valid
        z_new = self._place(tx)
        v_new = self.inducing_valid
        if z_new.shape == z_old.shape:
            w = self.training_data()[2]
            ones = torch.ones(z_new.shape[:-1], dtype=z_new.dtype, device=z_new.device)
            v_old = ones if v_old is None else v_old.to(ones.dtype).expand_as(ones)
            v_new = ones if v_new is None else v_new.to(ones.dtype).expand_as(ones)
            old, new = self._bounds(z_old, v_old, tx, ty, w), self._bounds(z_new, v_new, tx, ty, w)
            keep = old > new  # NaN: placed anew
            z_new = torch.where(keep[..., None, None], z_old, z_new)
            valid = torch.where(keep[..., None], v_old, v_new)
            self.inducing_valid = None if bool((valid == 1).all()) else valid
        self._use_points(z_new, tx, ty)

    def _bounds(self, z, v, tx, ty, w) -> Tensor:
        """The collapsed bound of every GP for the inducing points z, v, in chunks of GPs of
        :data:`flockgp.gp.model.FIT_CHUNK_BYTES` (:meth:`GPModel.on_subset`)."""
        shape = tuple(self.batch_shape)
        count = math.prod(shape)
        per = max(1, count // len(self.chunks(tx.shape[-2])))
        out = tx.new_empty(count)
        for start in range(0, count, per):
            flat = torch.arange(start, min(start + per, count), device=tx.device)
            where = torch.unravel_index(flat, shape)
            args = [self.take(t, where) for t in (z, tx, ty, v, w)]
            out[flat] = self.on_subset(where, _collapsed, *args)
        return out.reshape(shape)

    def _place(self, tx: Tensor) -> Tensor:
        """The inducing points for the normalized training inputs tx, and their validity."""
        w = self.training_data()[2]
        if w is None:
            z, self.inducing_valid = initial_inducing(tx, self.inducing_count), None
        else:
            z, self.inducing_valid = masked_inducing(tx, self.inducing_count, w)
        return z

    def point_capacity(self, budget: int) -> int:
        """min(M, budget): the inducing points of the fullest data sets.

        Args:
            budget: the data sets' capacity.

        Returns:
            The most inducing points per GP.
        """
        return min(self.inducing_count, int(budget))

    def _matrix_entries(self, m):
        big_m = min(self.inducing_count, m)
        return big_m * (big_m + m)

    def points(self) -> Tensor:
        return self.inducing()

    def point_mask(self) -> Tensor | None:
        """The valid inducing points as 0/1 (n, B, d, M) for ragged data; None: all valid."""
        return self.inducing_valid


class SGPR(_Sparse):
    """Titsias' sparse GP for a batch (n, B, d), fitted by the collapsed bound.

    Its inducing points ``inducing_points`` (n, B, d, M, p) are placed on the data at each
    switch and learned with the hyperparameters (:func:`collapsed_bound`).

    Args:
        kernel: a kernel factory ``kernel(batch_shape=..., ard_num_dims=...)``
            (:mod:`flockgp.gp.kernels`).
        batch_shape: (n, B, d): agents, batch members and outputs.
        inputs: which part of the state the GPs see (:class:`flockgp.gp.features.Inputs`).
        noise_std: the measurement noise std, in force units: the likelihood's starting point.
        jitter: the first relative jitter tried when a Cholesky fails.
        fit: the hyperparameter fits (:class:`flockgp.gp.fit.FitOptions`, no ``members``).
        seed: of the fits' random number generator.
        inducing: M, the most inducing points per GP (min(M, m) are used).

    Raises:
        ParameterError: as :class:`flockgp.gp.model.GPModel`, and ``inducing`` not a
            positive integer.
    """

    kind = ModelKind.sgpr
    width_state: ClassVar[dict[str, tuple[str, ...]]] = {
        **_Sparse.width_state,
        "inducing_points": ("n", "B", "d", "*", "p"),
    }

    def _new_points(self, z):
        self.inducing_points = torch.nn.Parameter(z)

    def objective(self, tx, ty, index=None):
        """The negative collapsed bound per valid point.

        Args:
            tx: normalized inputs (n, B, d, m, p).
            ty: normalized targets (n, B, d, m).
            index: the GPs to evaluate, as :meth:`flockgp.gp.model.GPModel.take` takes them;
                None: all.

        Returns:
            (n, B, d); (k,) for an ``index``.
        """
        v, w = self.inducing_valid, self.training_data()[2]
        if index is not None:
            z, x, y = (self.take(t, index) for t in (self.inducing_points, tx, ty))
            v, w = self.take(v, index), self.take(w, index)
            return -self.on_subset(index, _collapsed, z, x, y, v, w)
        noise = self.likelihood.noise
        return -collapsed_bound(self.covar_module, noise, self.inducing_points, tx, ty, v, w)

    def takes_index(self, m: int) -> bool:
        """Whether the objective evaluates a subset of the GPs: the collapsed bound does.

        Args:
            m: the data width.

        Returns:
            True.
        """
        return True

    def trainable(self):
        """The parameters a fit moves: the likelihood's, the kernel's and the inducing points.

        Returns:
            The parameters, each with the batch (n, B, d) in front.
        """
        return [*super().trainable(), self.inducing_points]

    def inducing(self):
        """The inducing points.

        Returns:
            (n, B, d, M, p), normalized (the parameter itself).
        """
        return self.inducing_points

    def _build_posterior(self, tx, ty):
        """K_uu = L L^T, A = L^-1 K_uf, P = I + A Lambda^-1 A^T = C C^T:
        w = L^-T P^-1 A Lambda^-1 y, F = L, posterior root C^-1 L^-1 (in chunks of agents,
        :meth:`GPModel.chunks`)."""
        w, chol, root = self._by_chunks(tx, ty, SGPR._factors)
        self.post_weights, self.post_factor, self.post_root = w, chol, root

    def _factors(self, tx, ty) -> tuple[Tensor, Tensor, Tensor]:
        z = self.inducing_points.detach()
        kuu, kuf = masked_kernels(
            self.covar_module, z, tx, self.inducing_valid, self.training_data()[2]
        )
        v = self.inducing_valid  # the jitter relative to the valid points' scale
        chol = robust_cholesky(kuu, what="K_uu", jitter=self.jitter, mask=v)
        linv = triangular_inverse(chol)
        a = linv @ kuf  # (*, M, m): Q_ff = A^T A
        del kuf
        lam = self.likelihood.noise.expand(*ty.shape).clone()
        if gpytorch.settings.sgpr_diagonal_correction.on():
            kff = to_dense(self.covar_module(tx, tx, diag=True))
            lam = lam + (kff - a.square().sum(-2)).clamp_min(0.0)
        a_l = a / lam.unsqueeze(-2)
        eye = torch.eye(a.shape[-2], dtype=a.dtype, device=a.device)
        what = "I + A Lambda^-1 A^T"
        c = robust_cholesky(eye + a_l @ a.mT, what=what, jitter=self.jitter, mask=v)
        w = linv.mT @ torch.cholesky_solve(a_l @ ty.unsqueeze(-1), c)
        root = torch.linalg.solve_triangular(c, linv, upper=False)
        return w.squeeze(-1), chol, root


class SVGP(_Sparse):
    """A whitened variational GP for a batch (n, B, d), fitted by the ELBO.

    gpytorch's VariationalStrategy with learned inducing locations and a full-rank
    CholeskyVariationalDistribution per GP, with q(u) at its closed-form optimum
    (:func:`set_optimal_variational`).

    Args:
        kernel: a kernel factory ``kernel(batch_shape=..., ard_num_dims=...)``
            (:mod:`flockgp.gp.kernels`).
        batch_shape: (n, B, d): agents, batch members and outputs.
        inputs: which part of the state the GPs see (:class:`flockgp.gp.features.Inputs`).
        noise_std: the measurement noise std, in force units: the likelihood's starting point.
        jitter: the first relative jitter tried when a Cholesky fails.
        fit: the hyperparameter fits (:class:`flockgp.gp.fit.FitOptions`, no ``members``).
        seed: of the fits' random number generator.
        inducing: M, the most inducing points per GP (min(M, m) are used).

    Raises:
        ParameterError: as :class:`flockgp.gp.model.GPModel`, and ``inducing`` not a
            positive integer.
    """

    kind = ModelKind.svgp

    width_state: ClassVar[dict[str, tuple[str, ...]]] = {
        **_Sparse.width_state,
        "variational_strategy.inducing_points": ("n", "B", "d", "*", "p"),
        "variational_strategy._variational_distribution.variational_mean": ("n", "B", "d", "*"),
        "variational_strategy._variational_distribution.chol_variational_covar": (
            "n",
            "B",
            "d",
            "*",
            "*",
        ),
    }

    def _new_points(self, z: Tensor) -> None:
        dist = gpytorch.variational.CholeskyVariationalDistribution(
            z.shape[-2], batch_shape=z.shape[:-2]
        ).to(z)
        # the jitter pinned at its value for the data's dtype: the posterior factor is built
        # with it, and a later .to() must not change the variance's diagonal under it
        jitter = gpytorch.settings.variational_cholesky_jitter.value(dtype=z.dtype)
        self.variational_strategy = gpytorch.variational.VariationalStrategy(
            self, z, dist, learn_inducing_locations=True, jitter_val=jitter
        )

    def get_extra_state(self) -> dict:
        """The fit record and the variational strategy's jitter (part of the state).

        Returns:
            dict: the base model's extra state and {"jitter": float}.
        """
        return {**super().get_extra_state(), "jitter": float(self.variational_strategy.jitter_val)}

    def set_extra_state(self, state: dict) -> None:
        """Restore the fit record and pin the variational strategy's jitter.

        Args:
            state: what :meth:`get_extra_state` returned.
        """
        super().set_extra_state(state)
        self.variational_strategy.jitter_val = float(state["jitter"])

    def resize_to(self, state):
        """Shape the model like ``state`` (:meth:`flockgp.gp.model.GPModel.resize_to`).

        The variational strategy is rebuilt first where ``state`` has another inducing count.

        Args:
            state: a state dict of an SVGP.
        """
        z = state.get("variational_strategy.inducing_points")
        if z is not None and z.shape != self.variational_strategy.inducing_points.shape:
            self._new_points(torch.zeros(z.shape, dtype=self.dtype, device=self.device))
        super().resize_to(state)

    def _use_points(self, z, tx, ty):
        self._new_points(z)
        self._optimal(tx, ty)

    def _optimal(self, tx, ty):
        """q(u) at the ELBO's optimum (:func:`set_optimal_variational`), chunk by chunk."""
        chunks = self.chunks(tx.shape[-2])
        if len(chunks) == 1:  # each mask where it is set: a switch without a refit can keep
            # partly masked inducing points on data of one width (data mask None)
            w = self.training_data()[2]
            set_optimal_variational(self, self.likelihood, tx, ty, w, self.inducing_valid)
            return
        strat = self.variational_strategy
        dist = strat._variational_distribution
        for sl in chunks:
            sub = self.select(agents=sl)
            sub._optimal(tx[sl], ty[sl])
            theirs = sub.variational_strategy._variational_distribution
            dist.variational_mean.data[sl] = theirs.variational_mean.data
            dist.chol_variational_covar.data[sl] = theirs.chol_variational_covar.data
        strat.variational_params_initialized.fill_(1)
        strat._clear_cache()

    def trainable(self):
        """The parameters a fit moves: the inducing points, the kernel's and the likelihood's.

        q(u) is not among them: it is set to its optimum at every evaluation.

        Returns:
            The parameters, each with the batch (n, B, d) in front.
        """
        return [
            self.variational_strategy.inducing_points,
            *self.covar_module.parameters(),
            *self.likelihood.parameters(),
        ]

    def objective(self, tx, ty):
        """The negative ELBO per valid point, q(u) first set to its optimum.

        Args:
            tx: normalized inputs (n, B, d, m, p).
            ty: normalized targets (n, B, d, m).

        Returns:
            (n, B, d).
        """
        self._optimal(tx, ty)
        w, v = self.training_data()[2], self.inducing_valid
        if w is not None or v is not None:
            if w is None:
                w = torch.ones_like(ty)
            return -masked_elbo(self, self.covar_module, self.likelihood.noise, tx, ty, v, w)
        elbo = gpytorch.mlls.VariationalELBO(self.likelihood, self, num_data=ty.shape[-1])
        return -elbo(self.variational_strategy(tx), ty)

    def _fit_here(self, tx, ty, iters, seed):
        super()._fit_here(tx, ty, iters, seed)
        self._optimal(tx, ty)

    def inducing(self):
        """The inducing points.

        Returns:
            (n, B, d, M, p), normalized (the variational strategy's parameter).
        """
        return self.variational_strategy.inducing_points

    @property
    def diag_jitter(self) -> float:
        """The variational strategy's jitter, added to k(x*, x*) in the posterior variance."""
        return float(self.variational_strategy.jitter_val)

    def _build_posterior(self, tx, ty):
        """K_uu + jitter I = L L^T, q(v) = N(m, S_L S_L^T): w = L^-T m, F = L, posterior root
        S_L^T L^-1 (gpytorch's whitened VariationalStrategy in eval mode), in chunks of
        agents (:meth:`GPModel.chunks`)."""
        w, chol, root = self._by_chunks(tx, ty, SVGP._factors)
        self.post_weights, self.post_factor, self.post_root = w, chol, root

    def _factors(self, tx, ty) -> tuple[Tensor, Tensor, Tensor]:
        strat = self.variational_strategy
        z = strat.inducing_points.detach()
        kuu = masked_gram(to_dense(self.covar_module(z, z)), self.inducing_valid)
        eye = torch.eye(kuu.shape[-1], dtype=kuu.dtype, device=kuu.device)
        jit = float(strat.jitter_val)
        what, v = "K_uu + jitter I", self.inducing_valid
        chol = robust_cholesky(kuu + jit * eye, what=what, jitter=self.jitter, mask=v)
        linv = triangular_inverse(chol)
        dist = strat._variational_distribution
        w = (linv.mT @ dist.variational_mean.detach().unsqueeze(-1)).squeeze(-1)
        root = dist.chol_variational_covar.detach().tril().mT @ linv
        return w, chol, root
