"""L-BFGS for a batch of independent problems (the GPs of a fit), each with its own
curvature pairs, line search and stopping test, so that no GP's steps depend on another's
(one torch.optim.LBFGS over their summed objective would couple them: :mod:`flockgp.gp.fit`)."""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from linear_operator.utils.errors import NanError, NotPSDError
from torch import Tensor

__all__ = ["batched_lbfgs"]

#: L-BFGS: curvature pairs kept per GP (scipy's L-BFGS-B default; torch's 100 would hold
#: 100 copies of every parameter)
LBFGS_HISTORY = 10
#: L-BFGS: the most objective evaluations of one line search
LBFGS_LINE_SEARCH_EVALS = 20
#: L-BFGS: the weak Wolfe conditions' sufficient decrease and curvature constants
LBFGS_WOLFE = (1e-4, 0.9)
#: L-BFGS: a GP stops when its largest gradient entry, or the change of its objective or its
#: parameters in one iteration, falls below these (torch's ``tolerance_grad`` and
#: ``tolerance_change``)
LBFGS_TOLERANCE_GRAD, LBFGS_TOLERANCE_CHANGE = 1e-7, 1e-9


@torch.no_grad()
def batched_lbfgs(
    params: list[torch.nn.Parameter],
    loss: Callable[[], Tensor],
    batch_shape: tuple[int, ...],
    lr: float,
    iters: int,
    subsets: bool = False,
) -> None:
    """L-BFGS for each of the G = prod(batch_shape) independent problems of ``loss()`` at once.

    Nocedal and Wright, Algorithm 7.4, with a weak Wolfe line search: every state (the
    parameters flattened to (G, k), the curvature pairs, the step, the stopping test, the
    count of evaluations) is per problem, so a problem's iterates do not depend on the others
    (:class:`flockgp.gp.fit.FitOptions`). At most ``iters`` iterations and 1.25 ``iters``
    evaluations per problem (torch's default ``max_eval``). The parameters are left at the
    last accepted iterate.

    The problems converge after different numbers of iterations, and their line searches
    take different numbers of trial steps, so that most evaluations are of a few problems:
    with ``subsets``, an evaluation computes the problems still searching alone.

    Args:
        params: the parameters, each of shape (*batch_shape, ...).
        loss: ``loss()`` -> the objectives (*batch_shape,); with ``subsets`` also
            ``loss(index)`` -> the objectives (k,) of the problems ``index`` (k,) (flat over
            the batch, in order), their gradient that of those problems alone. A
            linear-algebra error it raises fails the trial step for every problem evaluated.
        batch_shape: the problems' batch shape.
        lr: scales the first trial step of a problem without curvature pairs,
            ``lr * min(1, 1 / |g|_1)``.
        iters: the most iterations.
        subsets: ``loss`` evaluates subsets of the problems.

    Raises:
        ValueError: a parameter without the batch shape leading.
        torch.linalg.LinAlgError: an objective that is not finite at the start (an error
            the objective raises there propagates).
    """
    nb = len(batch_shape)
    for p in params:
        if tuple(p.shape[:nb]) != batch_shape:
            raise ValueError(f"parameter of shape {tuple(p.shape)} lacks the batch {batch_shape}")
    g_count = math.prod(batch_shape)
    sizes = [math.prod(p.shape[nb:]) for p in params]
    c1, c2 = LBFGS_WOLFE

    def flat(tensors) -> Tensor:
        return torch.cat([t.reshape(g_count, -1) for t in tensors], 1)

    def assign(x: Tensor) -> None:
        for p, part in zip(params, x.split(sizes, 1), strict=True):
            p.copy_(part.reshape(p.shape))

    def evaluate(x: Tensor, which: Tensor | None = None, strict: bool = False):
        """Objectives (G,) and gradients (G, k) at x of the problems ``which`` (G,) (None:
        all; every one unless ``subsets``); inf and 0 where not finite, or not evaluated, or
        everywhere when the objective raised, unless ``strict``."""
        assign(x)
        index = None
        if subsets and which is not None and not bool(which.all()):
            index = which.nonzero().squeeze(1)
        try:
            with torch.enable_grad():
                value = loss() if index is None else loss(index)
                grads = torch.autograd.grad(value.sum(), params, allow_unused=True)
        except (torch.linalg.LinAlgError, NotPSDError, NanError):
            if strict:
                raise
            return x.new_full((g_count,), math.inf), torch.zeros_like(x)
        pairs = zip(params, grads, strict=True)
        g = flat([torch.zeros_like(p) if d is None else d for p, d in pairs])
        if index is None:
            f = value.detach().reshape(g_count).clone()
        else:
            f = x.new_full((g_count,), math.inf).index_copy_(0, index, value.detach())
        bad = ~torch.isfinite(f) | ~torch.isfinite(g).all(1)
        return f.masked_fill_(bad, math.inf), g.masked_fill_(bad.unsqueeze(1), 0.0)

    x = flat([p.detach() for p in params]).clone()
    f, g = evaluate(x, strict=True)
    if not bool(torch.isfinite(f).all()):
        assign(x)
        raise torch.linalg.LinAlgError("the objective is not finite at the starting point")
    active = g.abs().amax(1) > LBFGS_TOLERANCE_GRAD
    evals = torch.ones_like(f, dtype=torch.long)  # per problem, as torch's max_eval
    max_evals = max(2, (5 * iters) // 4)
    hist_s = x.new_zeros(LBFGS_HISTORY, *x.shape)
    hist_y = torch.zeros_like(hist_s)
    rho = x.new_zeros(LBFGS_HISTORY, g_count)  # 0: no pair (never pushed, skipped or reset)
    gamma = x.new_ones(g_count)
    pushed = 0
    for _ in range(iters):
        if not bool(active.any()):
            break
        # the two-loop recursion, newest pair first; rho = 0 leaves a slot without effect
        order = [(pushed - 1 - i) % LBFGS_HISTORY for i in range(min(pushed, LBFGS_HISTORY))]
        q, alphas = -g, []
        for j in order:
            a = rho[j] * (hist_s[j] * q).sum(1)
            q = q - a.unsqueeze(1) * hist_y[j]
            alphas.append(a)
        r = gamma.unsqueeze(1) * q
        for j, a in zip(reversed(order), reversed(alphas), strict=True):
            b = rho[j] * (hist_y[j] * r).sum(1)
            r = r + (a - b).unsqueeze(1) * hist_s[j]
        slope = (g * r).sum(1)
        fresh = ~(rho != 0).any(0) | ~(slope < 0) | ~torch.isfinite(slope)
        rho.masked_fill_(fresh.unsqueeze(0), 0.0)  # no curvature, or not a descent: restart
        d = torch.where(fresh.unsqueeze(1), -g, r)
        slope = torch.where(fresh, -(g * g).sum(1), slope)
        t = torch.where(fresh, lr * (1.0 / g.abs().sum(1)).clamp(max=1.0), torch.ones_like(f))

        # bisection search for the weak Wolfe conditions, every problem its own step
        searching, stuck = active.clone(), torch.zeros_like(active)
        lo, hi = torch.zeros_like(t), torch.full_like(t, math.inf)
        f_new, g_new, step = f.clone(), g.clone(), torch.zeros_like(t)
        f_lo, g_lo = f.clone(), g.clone()
        for _ in range(LBFGS_LINE_SEARCH_EVALS):
            ft, gt = evaluate(x + torch.where(searching, t, step).unsqueeze(1) * d, searching)
            evals += searching
            decrease = ft <= f + c1 * t * slope  # False where not finite
            curvature = (gt * d).sum(1) >= c2 * slope
            done = searching & decrease & curvature
            f_new, step = torch.where(done, ft, f_new), torch.where(done, t, step)
            g_new = torch.where(done.unsqueeze(1), gt, g_new)
            searching &= ~done
            longer = searching & decrease
            lo = torch.where(longer, t, lo)
            f_lo, g_lo = torch.where(longer, ft, f_lo), torch.where(longer.unsqueeze(1), gt, g_lo)
            hi = torch.where(searching & ~decrease, t, hi)
            t = torch.where(torch.isinf(hi), 2.0 * t, 0.5 * (lo + hi))
            spent = searching & (evals >= max_evals)
            stuck |= spent
            searching &= ~spent
            if not bool(searching.any()):
                break
        # out of evaluations: the longest step with sufficient decrease (none: stay, stop)
        stuck |= searching
        f_new, step = torch.where(stuck, f_lo, f_new), torch.where(stuck, lo, step)
        g_new = torch.where(stuck.unsqueeze(1), g_lo, g_new)
        moved = active & (step > 0)

        s = step.unsqueeze(1) * d
        y = g_new - g
        sy = (s * y).sum(1)
        ok = moved & (sy > 1e-10)
        slot = pushed % LBFGS_HISTORY
        hist_s[slot], hist_y[slot] = s, y
        rho[slot] = torch.where(ok, 1.0 / torch.where(ok, sy, 1.0), 0.0)
        gamma = torch.where(ok, sy / torch.where(ok, (y * y).sum(1), 1.0), gamma)
        pushed += 1
        converged = (
            (g_new.abs().amax(1) <= LBFGS_TOLERANCE_GRAD)
            | (s.abs().amax(1) <= LBFGS_TOLERANCE_CHANGE)
            | ((f_new - f).abs() < LBFGS_TOLERANCE_CHANGE)
        )
        x = torch.where(moved.unsqueeze(1), x + s, x)
        f = torch.where(moved, f_new, f)
        g = torch.where(moved.unsqueeze(1), g_new, g)
        active &= moved & ~converged & (evals < max_evals)
    assign(x)
