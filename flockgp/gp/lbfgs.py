"""L-BFGS for a batch of independent problems (the GPs of a fit), each with its own
curvature pairs, line search and stopping test, so that no GP's steps depend on another's
(one torch.optim.LBFGS over their summed objective would couple them: :mod:`flockgp.gp.fit`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from linear_operator.utils.errors import NanError, NotPSDError
from torch import Tensor

from flockgp.runtime import STOP

__all__ = ["batched_lbfgs"]

#: L-BFGS: curvature pairs kept per GP (scipy's L-BFGS-B default; torch's 100 would hold
#: 100 copies of every parameter)
LBFGS_HISTORY = 10
#: L-BFGS: the most objective evaluations of one line search
LBFGS_LINE_SEARCH_EVALS = 20
#: L-BFGS: the weak Wolfe conditions' sufficient decrease and curvature constants
LBFGS_WOLFE = (1e-4, 0.9)
#: L-BFGS: a GP stops when its largest gradient entry, or the largest change of its
#: parameters in one iteration, falls below these (torch's ``tolerance_grad`` and
#: ``tolerance_change``)
LBFGS_TOLERANCE_GRAD, LBFGS_TOLERANCE_CHANGE = 1e-7, 1e-9
#: L-BFGS: ... or when its objective changes by less than this relative to max(|f|, 1) in one
#: iteration: scipy's L-BFGS-B test, at its default factr = 1e7 (times the float64 epsilon)
LBFGS_TOLERANCE_RELATIVE = 1e7 * 2.220446049250313e-16
#: log coordinates: below this u (and raw value), softplus(r) = e^r to round-off, so r = u
LOG_LINEAR = -30.0


@torch.no_grad()
def batched_lbfgs(
    params: list[torch.nn.Parameter],
    loss: Callable[[], Tensor],
    batch_shape: tuple[int, ...],
    lr: float,
    iters: int,
    subsets: bool = False,
    positive: Sequence[bool] | None = None,
    group: int | None = None,
) -> None:
    """L-BFGS for each of the G = prod(batch_shape) independent problems of ``loss()`` at once.

    Nocedal and Wright, Algorithm 7.4, with a weak Wolfe line search: every state (the
    parameters flattened to (G, k), the curvature pairs, the step, the bracket of the line
    search, the stopping test, the count of evaluations) is per problem, so a problem's
    iterates do not depend on the others (:class:`flockgp.gp.fit.FitOptions`): to the last
    bit without log coordinates; with them, to the round-off of the elementwise maps
    (torch's vectorized and scalar kernels may round an entry differently by its place in
    the tensor). The problems run asynchronously: each evaluation (a round) computes every
    running problem at its own next point, whether that is a trial step of its line search
    or the first of its next iteration, so that the rounds are as many as the evaluations of
    the problem that takes the most, not the sum over iterations of the longest line search.
    At most ``iters`` iterations and max(2, 1.25 ``iters``) evaluations per problem (torch's
    default ``max_eval``). The parameters are left at each problem's last accepted iterate,
    also where the objective raises an error that propagates; a problem that never moved
    keeps its start exactly.

    The line search's first trial is the quasi-Newton step 1; with no curvature pairs it is
    ``lr / |g|_2`` along -g, a step of length ``lr`` (L-BFGS-B's first step at ``lr`` = 1:
    Byrd, Lu, Nocedal and Zhu's code, ``lnsrlb``, ``stp = min(1 / dnorm, stpmx)``, where
    ``stpmx`` is 1e10 without bounds); where |g|^2 overflows (entries above 1e154), the same
    step as ``lr`` along -g / max|g|, and a curvature pair whose |y|^2 overflows enters
    s^T y / |y|^2 in units of max|y|, so that a steep objective takes the iterates of the
    same objective scaled down (not covered: a slope |g|^2 / max|g| beyond the float64 range,
    gradient entries near 1e308). It doubles the step while the sufficient
    decrease holds and the slope is still too steep, and once a trial has failed to
    decrease, tries the minimizer of the cubic through the bracket's ends (Nocedal and
    Wright, eq. 3.59), safeguarded (:func:`_next_step`).

    The problems converge after different numbers of iterations, so that the later rounds
    are of a few problems: with ``subsets``, an evaluation computes the problems still
    running alone, and with a ``group`` in groups of at most that many, one call of ``loss``
    and one backward pass each (a group's matrices stay in the CPU's caches where a whole
    round's would not).

    Args:
        params: the parameters, each of shape (*batch_shape, ...).
        loss: ``loss()`` -> the objectives (*batch_shape,); with ``subsets`` also
            ``loss(index)`` -> the objectives (k,) of the problems ``index`` (k,) (flat over
            the batch, in order), their gradient that of those problems alone. A
            linear-algebra error it raises fails the trial step for every problem evaluated.
        batch_shape: the problems' batch shape.
        lr: the length of the first trial step of a problem without curvature pairs,
            ``lr / |g|_2`` times -g.
        iters: the most iterations.
        subsets: ``loss`` evaluates subsets of the problems.
        positive: per parameter, whether it is the raw value r of a positive quantity
            softplus(r) (gpytorch's constraints: above a lower bound), moved in the log
            coordinate u = log softplus(r), as scikit-learn moves its log-hyperparameters. A
            lengthscale that runs to 1e8 (a GP whose targets are noise) is then 18 units
            away, not 1e8; None: none is.
        group: with ``subsets``, the most problems of one call of ``loss`` (a round takes
            as many calls as its groups); None: one call a round.

    Raises:
        ValueError: no parameters, ``iters`` below 1, a parameter without the batch shape
            leading, or ``positive`` not one flag per parameter.
        torch.linalg.LinAlgError: an objective that is not finite at the start (an error
            the objective raises there propagates).
    """
    if not params:
        raise ValueError("no parameters to minimize over")
    if iters < 1:
        raise ValueError(f"iters={iters}: at least one iteration")
    nb = len(batch_shape)
    for p in params:
        if tuple(p.shape[:nb]) != batch_shape:
            raise ValueError(f"parameter of shape {tuple(p.shape)} lacks the batch {batch_shape}")
    positive = [False] * len(params) if positive is None else list(positive)
    if len(positive) != len(params):
        raise ValueError(f"{len(positive)} positive flags for {len(params)} parameters")
    g_count = math.prod(batch_shape)
    sizes = [math.prod(p.shape[nb:]) for p in params]
    c1, c2 = LBFGS_WOLFE

    def flat(tensors) -> Tensor:
        return torch.cat([t.reshape(g_count, -1) for t in tensors], 1)

    # the columns of x in log coordinates: raw r = softplus^-1(e^u) = v + log(1 - e^-v),
    # v = e^u, and dr/du = v / (1 - e^-v) (-> 1 as v -> 0, v as v -> inf); below
    # LOG_LINEAR, where softplus(r) = e^r to round-off, r = u and dr/du = 1 (no underflow)
    logs = torch.tensor(positive, dtype=torch.bool).repeat_interleave(torch.tensor(sizes))
    logs = logs.to(params[0].device)
    any_log = bool(logs.any())

    def raw(x: Tensor) -> Tensor:
        if not any_log:
            return x
        v = x.exp()
        r = torch.where(x < LOG_LINEAR, x, v + torch.log(-torch.expm1(-v)))
        return torch.where(logs, r, x)

    def write(r: Tensor) -> None:
        """The raw values r (G, k) into the parameters."""
        for p, part in zip(params, r.split(sizes, 1), strict=True):
            p.copy_(part.reshape(p.shape))

    def assign(x: Tensor) -> None:
        write(raw(x))

    def finish(x: Tensor, moved: Tensor) -> None:
        """The parameters at each problem's last accepted iterate; a problem that never
        moved keeps its start exactly (no round trip through log coordinates)."""
        write(torch.where(moved.unsqueeze(1), raw(x), start))

    def call(index: Tensor | None, strict: bool) -> tuple[Tensor, Tensor] | None:
        """loss(index) (all: None) and its gradient (G, k) in the raw parameters; None where
        the objective raised (unless ``strict``)."""
        try:
            with torch.enable_grad():
                value = loss() if index is None else loss(index)
                grads = torch.autograd.grad(value.sum(), params, allow_unused=True)
        except (torch.linalg.LinAlgError, NotPSDError, NanError):
            if strict:
                raise
            return None
        pairs = zip(params, grads, strict=True)
        return value.detach(), flat([torch.zeros_like(p) if d is None else d for p, d in pairs])

    def evaluate(x: Tensor, which: Tensor | None = None, strict: bool = False):
        """Objectives (G,) and gradients (G, k) at x of the problems ``which`` (G,) (None:
        all; every one unless ``subsets``, in groups of ``group``); inf and 0 where not
        finite, or not evaluated, or where the objective raised for their group, unless
        ``strict``."""
        assign(x)
        f, g = x.new_full((g_count,), math.inf), torch.zeros_like(x)
        if not subsets or which is None or (group is None and bool(which.all())):
            out = call(None, strict)
            if out is not None:
                f, g = out[0].reshape(g_count).clone(), out[1]
        else:
            index = which.nonzero().squeeze(1)
            for part in index.split(group) if group else (index,):
                out = call(part, strict)
                if out is not None:  # the other groups' rows of its gradient are 0
                    f.index_copy_(0, part, out[0])
                    g += out[1]
        if any_log:
            v = x.exp()
            dr = torch.where(x < LOG_LINEAR, 1.0, v / -torch.expm1(-v))
            g = torch.where(logs, g * dr, g)
        bad = ~torch.isfinite(f) | ~torch.isfinite(g).all(1)
        return f.masked_fill_(bad, math.inf), g.masked_fill_(bad.unsqueeze(1), 0.0)

    start = flat([p.detach() for p in params]).clone()
    x = start
    if any_log:  # u = log softplus(r), = r where softplus(r) = e^r to round-off
        u = torch.where(start < LOG_LINEAR, start, torch.nn.functional.softplus(start).log())
        x = torch.where(logs, u, start)
    everyone = torch.ones(g_count, dtype=torch.bool, device=x.device)
    try:
        f, g = evaluate(x, everyone, strict=True)
    finally:
        finish(x, ~everyone)
    if not bool(torch.isfinite(f).all()):
        raise torch.linalg.LinAlgError("the objective is not finite at the starting point")
    rows = torch.arange(g_count, device=x.device)
    active = g.abs().amax(1) > LBFGS_TOLERANCE_GRAD
    evals = torch.ones_like(f, dtype=torch.long)  # per problem, as torch's max_eval
    max_evals = max(2, (5 * iters) // 4)
    steps = torch.zeros_like(evals)  # accepted iterations per problem
    hist_s = x.new_zeros(LBFGS_HISTORY, *x.shape)  # a ring of curvature pairs per problem
    hist_y = torch.zeros_like(hist_s)
    rho = x.new_zeros(LBFGS_HISTORY, g_count)
    pushed = torch.zeros_like(evals)  # pairs stored (the ring's next slot: pushed % H)
    gamma = x.new_ones(g_count)

    def direction(which: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Every problem's L-BFGS direction at (x, g) (the two-loop recursion over its own
        pairs, newest first), its slope g^T d and first trial step; -g (and the scaled
        gradient step) where it has no pairs or the direction is no descent, the pairs of
        those of ``which`` (G,) then dropped."""
        count = pushed.clamp(max=LBFGS_HISTORY)
        q, pairs = -g, []
        for i in range(int(count.max())):
            slot = (pushed - 1 - i) % LBFGS_HISTORY
            r_i = torch.where(i < count, rho[slot, rows], 0.0)
            s_i, y_i = hist_s[slot, rows], hist_y[slot, rows]
            a = r_i * (s_i * q).sum(1)
            q = q - a.unsqueeze(1) * y_i
            pairs.append((a, r_i, s_i, y_i))
        r = gamma.unsqueeze(1) * q
        for a, r_i, s_i, y_i in reversed(pairs):
            b = r_i * (y_i * r).sum(1)
            r = r + (a - b).unsqueeze(1) * s_i
        slope = (g * r).sum(1)
        fresh = (count == 0) | ~(slope < 0) | ~torch.isfinite(slope)
        pushed.masked_fill_(fresh & which, 0)
        # the gradient step -g, or -g / max|g| where |g|^2 overflows (the trial point,
        # x - lr g / |g|, and the Wolfe tests are the same; -g itself would give t = 0)
        big = ~torch.isfinite((g * g).sum(1))
        steep = torch.where(big.unsqueeze(1), -g / g.abs().amax(1, keepdim=True), -g)
        d = torch.where(fresh.unsqueeze(1), steep, r)
        slope = torch.where(fresh, (g * steep).sum(1), slope)
        t = torch.where(fresh, lr / steep.norm(dim=1), torch.ones_like(f))
        return d, slope, t

    d, slope, t = direction(active)
    # each problem's line search: the bracket [lo, hi] of trial steps, with the objective and
    # the slope along d at both ends (lo: sufficient decrease but too steep; hi: no decrease)
    lo, f_lo, d_lo, g_lo = torch.zeros_like(t), f.clone(), slope.clone(), g.clone()
    hi, f_hi, d_hi = torch.full_like(t, math.inf), torch.full_like(t, math.inf), torch.zeros_like(t)
    tries = torch.zeros_like(evals)  # trial steps of the current line search
    try:
        while bool(active.any()) and not STOP.is_set():  # STOP: the run is stopping
            # one round: every problem still running evaluates its own next trial step
            ft, gt = evaluate(torch.where(active.unsqueeze(1), x + t.unsqueeze(1) * d, x), active)
            evals += active
            tries += active
            dt = (gt * d).sum(1)
            decrease = ft <= f + c1 * t * slope  # False where not finite
            accept = active & decrease & (dt >= c2 * slope)
            longer = active & decrease & ~accept
            shorter = active & ~decrease
            lo, f_lo, d_lo = (
                torch.where(longer, a, b) for a, b in ((t, lo), (ft, f_lo), (dt, d_lo))
            )
            g_lo = torch.where(longer.unsqueeze(1), gt, g_lo)
            hi, f_hi, d_hi = (
                torch.where(shorter, a, b) for a, b in ((t, hi), (ft, f_hi), (dt, d_hi))
            )
            # out of evaluations: the longest step with sufficient decrease (none: stop there)
            spent = active & ~accept & ((tries >= LBFGS_LINE_SEARCH_EVALS) | (evals >= max_evals))
            fallback = spent & (lo > 0)
            active &= ~(spent & ~fallback)
            moved = accept | fallback
            if bool(moved.any()):
                step = torch.where(accept, t, lo)
                f_new = torch.where(accept, ft, f_lo)
                g_new = torch.where(accept.unsqueeze(1), gt, g_lo)
                s = step.unsqueeze(1) * d
                y = g_new - g
                sy, yy = (s * y).sum(1), (y * y).sum(1)
                ratio = sy / yy  # gamma
                # where |y|^2 overflows, s^T y and gamma in units of max|y|: a gamma of 0 would
                # confine every later direction to the span of the stored steps
                wide = ~torch.isfinite(yy) & torch.isfinite(y).all(1)
                if bool(wide.any()):
                    top = torch.where(wide, y.abs().amax(1), 1.0)
                    unit = y / top.unsqueeze(1)
                    s_unit = (s * unit).sum(1)
                    sy = torch.where(wide, s_unit * top, sy)
                    ratio = torch.where(wide, s_unit / (unit * unit).sum(1) / top, ratio)
                ok = moved & (sy > 1e-10)
                slot = pushed % LBFGS_HISTORY
                hist_s[slot, rows] = torch.where(ok.unsqueeze(1), s, hist_s[slot, rows])
                hist_y[slot, rows] = torch.where(ok.unsqueeze(1), y, hist_y[slot, rows])
                rho[slot, rows] = torch.where(ok, 1.0 / torch.where(ok, sy, 1.0), rho[slot, rows])
                gamma = torch.where(ok, ratio, gamma)
                pushed += ok
                scale = torch.maximum(f.abs(), f_new.abs()).clamp(min=1.0)
                converged = (
                    (g_new.abs().amax(1) <= LBFGS_TOLERANCE_GRAD)
                    | (s.abs().amax(1) <= LBFGS_TOLERANCE_CHANGE)
                    | ((f_new - f).abs() <= LBFGS_TOLERANCE_RELATIVE * scale)
                )
                x = torch.where(moved.unsqueeze(1), x + s, x)
                f = torch.where(moved, f_new, f)
                g = torch.where(moved.unsqueeze(1), g_new, g)
                steps += moved
                active &= ~(moved & (converged | (steps >= iters) | (evals >= max_evals)))
                # the problems that moved start their next line search from the new iterate
                d_new, slope_new, t_new = direction(moved)
                fresh = moved.unsqueeze(1)
                d = torch.where(fresh, d_new, d)
                slope, t = torch.where(moved, slope_new, slope), torch.where(moved, t_new, t)
                lo, hi = torch.where(moved, 0.0, lo), torch.where(moved, math.inf, hi)
                f_lo, d_lo = torch.where(moved, f, f_lo), torch.where(moved, slope, d_lo)
                g_lo = torch.where(fresh, g, g_lo)
                tries.masked_fill_(moved, 0)
            # the others' next trial: twice as long until bracketed, then the bracket's cubic
            searching = active & ~moved
            t = torch.where(searching, _next_step(t, lo, f_lo, d_lo, hi, f_hi, d_hi), t)
    finally:
        finish(x, steps > 0)


def _next_step(t, lo, f_lo, d_lo, hi, f_hi, d_hi) -> Tensor:
    """The next trial step of each line search: 2 t while no trial failed to decrease (hi
    infinite), else the minimizer of the cubic through the bracket's ends (values and slopes,
    Nocedal and Wright, eq. 3.59), kept a tenth of the bracket from either end; the bracket's
    midpoint where the cubic has no minimizer or the end hi is not finite. The cubic's
    discriminant is scaled where its products overflow (unchanged to the bit otherwise)."""
    width = hi - lo
    d1 = d_lo + d_hi - 3.0 * (f_lo - f_hi) / (lo - hi)
    d2sq = d1 * d1 - d_lo * d_hi
    d2 = d2sq.clamp(min=0.0).sqrt()
    # slopes beyond 1e154 (a gradient beyond 1e77 along -g): d1^2 - d_lo d_hi in units of the
    # largest of the three (More and Thuente's dcstep), where the products overflow
    wide = ~torch.isfinite(d2sq) & torch.isfinite(d1) & torch.isfinite(d_lo) & torch.isfinite(d_hi)
    if bool(wide.any()):
        top = torch.where(wide, torch.maximum(d1.abs(), torch.maximum(d_lo.abs(), d_hi.abs())), 1.0)
        unit_sq = (d1 / top).square() - (d_lo / top) * (d_hi / top)
        d2sq = torch.where(wide, unit_sq, d2sq)
        d2 = torch.where(wide, unit_sq.clamp(min=0.0).sqrt() * top, d2)
    cubic = hi - width * (d_hi + d2 - d1) / (d_hi - d_lo + 2.0 * d2)
    usable = torch.isfinite(cubic) & (d2sq >= 0) & torch.isfinite(f_hi)
    inside = torch.where(usable, cubic, lo + 0.5 * width)
    inside = torch.minimum(torch.maximum(inside, lo + 0.1 * width), hi - 0.1 * width)
    return torch.where(torch.isinf(hi), 2.0 * t, inside)
