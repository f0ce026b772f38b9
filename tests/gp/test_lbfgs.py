"""The batched per-problem L-BFGS (flockgp/gp/lbfgs.py) on problems with known minima: each
problem moves as if alone, the rounds are as many as one problem's evaluations, positive
parameters move in log coordinates, and the line search's cubic step; and which of a GP's
parameters are positive (flockgp/gp/fit.py's positive_flags)."""

from __future__ import annotations

import math

import gpytorch
import numpy as np
import pytest
import torch

from flockgp.gp import make_model
from flockgp.gp.fit import positive_flags
from flockgp.gp.lbfgs import _next_step, batched_lbfgs

DT = torch.float64


def _problems(x):
    """Three independent 2D problems (rows of x (3, 2)): a scaled Rosenbrock, an ill-conditioned
    quadratic with minimum (2, -1), and the quadratic (x - 2)^2 + y^2 that is undefined (NaN)
    for x > 1."""
    a, b = x[..., 0], x[..., 1]
    rosen = (1.0 - a[0]) ** 2 + 100.0 * (b[0] - a[0] ** 2) ** 2
    quad = 50.0 * (a[1] - 2.0) ** 2 + 0.5 * (b[1] + 1.0) ** 2
    fence = (a[2] - 2.0) ** 2 + b[2] ** 2 + torch.log(1.0 - a[2]) * 0.0
    return torch.stack((rosen, quad, fence))


@pytest.mark.parametrize("subsets", [False, True], ids=["all", "searching"])
def test_batched_lbfgs_is_per_problem_and_rejects_undefined_steps(subsets):
    """Each problem of the batch moves as if minimized alone (the others do not enter its
    steps), reaches its own minimum (Rosenbrock: (1, 1); quadratic: (2, -1)), and a problem
    whose objective is NaN past a boundary stays where it is defined, and stops near the
    boundary (the line search rejects every step past it). With ``subsets``, the evaluations
    after the first that some problem's search ends are of the problems still searching."""
    start = torch.tensor([[-1.2, 1.0], [0.0, 0.0], [0.0, 0.5]], dtype=DT)
    joint = torch.nn.Parameter(start.clone())
    sizes = []

    def loss(index=None):
        sizes.append(3 if index is None else len(index))
        return _problems(joint) if index is None else _problems(joint)[index]

    batched_lbfgs([joint], loss, (3,), 1.0, 200, subsets=subsets)
    assert (min(sizes) < 3) is subsets and min(sizes) >= 1
    np.testing.assert_allclose(joint[0].detach().numpy(), [1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(joint[1].detach().numpy(), [2.0, -1.0], atol=1e-6)
    fence = joint[2].detach()  # from f = 4.25 to about 1 + y^2 at the boundary x = 1
    assert 0.99 < float(fence[0]) < 1.0 and float(_problems(joint.detach())[2]) < 1.25
    for k in range(3):  # alone: the others' rows held at their starts
        alone = torch.nn.Parameter(start[k : k + 1].clone())

        def one(alone=alone, k=k):
            rows = torch.cat((start[:k], alone, start[k + 1 :]))
            return _problems(rows)[k : k + 1]

        batched_lbfgs([alone], one, (1,), 1.0, 200)
        torch.testing.assert_close(alone[0].detach(), joint[k].detach(), rtol=0, atol=0)


@pytest.mark.parametrize("iters", [12, 200], ids=["capped", "converged"])
def test_rounds_are_the_evaluations_of_the_longest_problem(iters):
    """Asynchronous rounds: each evaluation computes every running problem at its own next
    point, so the number of calls of the objective is the largest number of evaluations any
    one problem takes (counted from the subsets each call evaluates), not the sum over
    iterations of the longest line search."""
    start = torch.tensor([[-1.2, 1.0], [0.0, 0.0], [0.0, 0.5]], dtype=DT)
    joint = torch.nn.Parameter(start.clone())
    seen = []

    def loss(index=None):
        rows = torch.arange(3) if index is None else index
        seen.append(rows.tolist())
        return _problems(joint)[rows]

    batched_lbfgs([joint], loss, (3,), 1.0, iters, subsets=True)
    per_problem = np.bincount([k for rows in seen for k in rows], minlength=3)
    assert len(seen) == per_problem.max() <= (5 * iters) // 4
    assert per_problem.min() < per_problem.max()  # the problems took different counts


def test_positive_parameters_move_in_log_coordinates():
    """f(v) = v / c - log v with v = softplus(r) has its minimum at v = c. From v = ln 2, at
    c = 1e6: in log coordinates (u = log v, f = e^u / c - u, a convex function of u) L-BFGS
    reaches v = c to 1e-8 within 30 evaluations; in raw coordinates, where the objective is
    nearly linear in r far from the start, it has not arrived after as many."""
    c = 1e6
    results = {}
    for positive in (True, False):
        raw = torch.nn.Parameter(torch.zeros(2, 1, dtype=DT))
        calls = []

        def loss(raw=raw, calls=calls):
            calls.append(1)
            v = torch.nn.functional.softplus(raw)[:, 0]
            return v / c - torch.log(v)

        batched_lbfgs([raw], loss, (2,), 1.0, 24, positive=[positive])
        results[positive] = (torch.nn.functional.softplus(raw.detach())[:, 0], len(calls))
    value, calls = results[True]
    torch.testing.assert_close(value, torch.full((2,), c, dtype=DT), rtol=1e-8, atol=0)
    assert calls <= 30
    assert float((results[False][0] - c).abs().min()) > 1e-2 * c


def test_log_coordinates_keep_a_gradient_at_tiny_and_huge_values():
    """The map r = softplus^-1(e^u) and its derivative stay finite from v = 1e-300 to 1e300:
    a problem started at each converges to its minimum v = 1 (f = v - log v)."""
    starts = torch.tensor([[-690.0], [-30.0], [0.0], [40.0], [1e3]], dtype=DT)  # raw values
    raw = torch.nn.Parameter(starts.clone())

    def loss():
        v = torch.nn.functional.softplus(raw)[:, 0]
        return v - torch.log(v)

    batched_lbfgs([raw], loss, (5,), 1.0, 100, positive=[True])
    v = torch.nn.functional.softplus(raw.detach())[:, 0]
    torch.testing.assert_close(v, torch.ones(5, dtype=DT), rtol=1e-6, atol=0)


@pytest.mark.parametrize(("lo", "hi", "minimum"), [(0.0, 2.0, 1.0), (0.5, 3.0, 1.0)])
def test_the_line_search_step_is_exact_for_a_cubic(lo, hi, minimum):
    """phi(t) = t^3 - 3 t has its local minimum at t = 1: the cubic through the bracket's
    values and slopes is phi, and its minimizer (Nocedal and Wright, eq. 3.59) is 1."""
    phi = [t**3 - 3.0 * t for t in (lo, hi)]
    slope = [3.0 * t**2 - 3.0 for t in (lo, hi)]
    args = [torch.tensor([v], dtype=DT) for v in (hi, lo, phi[0], slope[0], hi, phi[1], slope[1])]
    assert float(_next_step(*args)) == pytest.approx(minimum, rel=1e-12)


@pytest.mark.parametrize(
    ("lo", "hi", "minimum"), [(0.0, 1.0, 0.3), (0.2, 2.0, 0.9), (0.0, 1.0, 0.05)]
)
def test_the_line_search_step_is_the_bracket_cubic_minimizer(lo, hi, minimum):
    """For a quadratic phi(t) = (t - t*)^2 (a cubic with no t^3 term), the cubic through the
    bracket's values and slopes is phi itself: the step is t*, kept a tenth of the bracket
    from either end (the last case: t* = 0.05 is pulled to 0.1). While no trial has failed
    (hi infinite) the step doubles; a non-finite value at hi gives the bracket's midpoint."""

    def phi(t):
        return (t - minimum) ** 2, 2.0 * (t - minimum)

    (f_lo, d_lo), (f_hi, d_hi) = phi(lo), phi(hi)
    args = [torch.tensor([v], dtype=DT) for v in (hi, lo, f_lo, d_lo, hi, f_hi, d_hi)]
    width = hi - lo
    want = min(max(minimum, lo + 0.1 * width), hi - 0.1 * width)
    assert float(_next_step(*args)) == pytest.approx(want, rel=1e-12)
    args[4], args[5] = torch.tensor([math.inf], dtype=DT), torch.tensor([math.inf], dtype=DT)
    assert float(_next_step(*args)) == 2.0 * hi
    args[4] = torch.tensor([hi], dtype=DT)  # a trial that failed with a non-finite value
    assert float(_next_step(*args)) == pytest.approx(lo + 0.5 * width, rel=1e-12)


def test_positive_flags_are_the_softplus_constrained_parameters():
    """The exact GP's lengthscales, outputscale and noise are positive (softplus above a lower
    bound); SGPR's inducing points are not; a parameter under an Interval (sigmoid) or an exp
    transform is not either (log coordinates assume softplus)."""
    shape = (2, 1, 3)
    exact = make_model("exact", batch_shape=shape)
    params = exact.trainable()
    assert len(params) == 3
    assert all(positive_flags((exact.likelihood, exact.covar_module), params))
    sgpr = make_model("sgpr", batch_shape=shape, inducing=4)
    gen = torch.Generator().manual_seed(0)
    sgpr.set_train_data(
        torch.rand(2, 1, 6, 3, generator=gen), torch.rand(2, 1, 6, 3, generator=gen)
    )
    params = sgpr.trainable()
    assert len(params) == 4
    flags = dict(zip(map(id, params), positive_flags([sgpr], params), strict=True))
    names = {id(p): n for n, p in sgpr.named_parameters()}
    for key, flag in flags.items():
        assert flag is ("inducing" not in names[key]), names[key]
    other = gpytorch.kernels.RBFKernel(
        lengthscale_constraint=gpytorch.constraints.Interval(0.1, 10.0)
    )
    other.register_parameter("raw_exp", torch.nn.Parameter(torch.zeros(1)))
    other.register_constraint(
        "raw_exp", gpytorch.constraints.Positive(transform=torch.exp, inv_transform=torch.log)
    )
    assert positive_flags([other], list(other.parameters())) == [False, False]


@pytest.mark.parametrize("group", [1, 2])
def test_groups_evaluate_a_round_in_parts_and_change_no_iterate(group):
    """With a group size, a round's running problems are evaluated in calls of at most that
    many (each with its own backward pass), and every problem's iterates are those of the
    ungrouped run, to the last bit (a problem's value and gradient are its own)."""
    start = torch.tensor([[-1.2, 1.0], [0.0, 0.0], [0.0, 0.5]], dtype=DT)
    runs, sizes = {}, {}
    for g in (None, group):
        joint = torch.nn.Parameter(start.clone())
        seen = []

        def loss(index=None, joint=joint, seen=seen):
            rows = torch.arange(3) if index is None else index
            seen.append(len(rows))
            return _problems(joint)[rows]

        batched_lbfgs([joint], loss, (3,), 1.0, 200, subsets=True, group=g)
        runs[g], sizes[g] = joint.detach().clone(), seen
    torch.testing.assert_close(runs[group], runs[None], rtol=0, atol=0)
    assert max(sizes[group]) <= group < max(sizes[None][1:])  # the start's call too


@pytest.mark.parametrize(("m", "want"), [(25, 209), (200, 3), (500, 1)])
def test_an_evaluation_group_holds_a_cache_sized_matrix(m, want):
    """The exact GP's group at m points in float64: 2^20 bytes of m x m matrices, at least
    one GP."""
    model = make_model("exact", batch_shape=(4, 1, 3)).double()
    assert model.eval_group(m) == want


@pytest.mark.parametrize("positive", [False, True])
def test_a_problem_that_never_moves_keeps_its_start_exactly(positive):
    """Rows at their minimum (zero gradient) and a row at r = -800, where softplus(r) = 0 in
    float64 (gradient 0), are left bit for bit where they started, beside a row that moves;
    no round trip through log coordinates changes them, and r = -800 is no error."""
    start = torch.tensor([[30.0], [-800.0], [0.3]], dtype=DT)
    raw = torch.nn.Parameter(start.clone())
    target = torch.nn.functional.softplus(torch.tensor([30.0, 1.0, 2.0], dtype=DT))

    def loss():
        v = torch.nn.functional.softplus(raw)[:, 0]
        return (v - target) ** 2

    batched_lbfgs([raw], loss, (3,), 1.0, 50, positive=[positive])
    assert torch.equal(raw.detach()[:2], start[:2])
    v = float(torch.nn.functional.softplus(raw.detach()[2, 0]))
    assert v == pytest.approx(float(target[2]), rel=1e-6)


def test_an_error_from_the_objective_leaves_the_last_accepted_iterate():
    """An error the objective raises (here at the first trial step) propagates, and the
    parameters are those of the last accepted iterate (here the start), not the trial
    point being evaluated."""
    start = torch.tensor([[0.0, 0.0]], dtype=DT)
    x = torch.nn.Parameter(start.clone())
    calls = []

    def loss():
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("the objective failed")
        return ((x - 1.0) ** 2).sum(1)

    with pytest.raises(RuntimeError, match="the objective failed"):
        batched_lbfgs([x], loss, (1,), 1.0, 10)
    assert torch.equal(x.detach(), start)


@pytest.mark.parametrize(
    ("args", "match"), [(([], 10), "no parameters"), ((None, 0), "iters=0")], ids=["none", "iters"]
)
def test_bad_arguments_are_refused(args, match):
    params, iters = args
    params = [torch.nn.Parameter(torch.zeros(2, 1, dtype=DT))] if params is None else params
    with pytest.raises(ValueError, match=match):
        batched_lbfgs(params, lambda: torch.zeros(2, dtype=DT), (2,), 1.0, iters)


@pytest.mark.parametrize("lr", [1.0, 0.3], ids=["lbfgsb", "shorter"])
@pytest.mark.parametrize("start", [[-1.2, 1.0], [3.0, -2.0]], ids=["rosenbrock", "far"])
def test_first_trial_step_is_lbfgsb_unit_step(start, lr):
    """The first trial point of a problem without curvature pairs is x0 - lr g / |g|_2: at
    lr = 1 the point scipy's L-BFGS-B evaluates second (its first step, 1 / |g|_2 along -g),
    recorded from scipy's own calls of the objective on the same Rosenbrock function."""
    from scipy.optimize import minimize

    def rosen(x):
        return (1.0 - x[..., 0]) ** 2 + 100.0 * (x[..., 1] - x[..., 0] ** 2) ** 2

    scipy_points = []

    def fun(x):
        scipy_points.append(np.array(x, dtype=float))
        xt = torch.tensor(x, dtype=DT, requires_grad=True)
        value = rosen(xt)
        value.backward()
        return float(value), xt.grad.numpy().copy()

    minimize(fun, np.array(start), jac=True, method="L-BFGS-B", options={"maxiter": 1})
    x0 = torch.tensor([start], dtype=DT)
    x = torch.nn.Parameter(x0.clone())
    ours = []

    def loss():
        ours.append(x.detach()[0].clone().numpy())
        return rosen(x)

    batched_lbfgs([x], loss, (1,), lr, 1)
    x0.requires_grad_(True)
    rosen(x0).sum().backward()
    g = x0.grad[0].numpy()
    expected = np.array(start) - lr * g / np.linalg.norm(g)
    np.testing.assert_allclose(ours[1], expected, rtol=1e-14, atol=0)
    if lr == 1.0:
        np.testing.assert_allclose(ours[1], scipy_points[1], rtol=1e-14, atol=0)


@pytest.mark.parametrize("scale", [1e160, 1e300], ids=["square-overflows", "near-max"])
def test_a_gradient_whose_square_overflows_still_takes_the_unit_step(scale):
    """A gradient with finite entries but |g|^2 above the float64 range (the quadratic
    scale (x - 2)^2 at x = 0, gradient -4 scale): the first trial is still x0 - lr g / |g|, a
    step of length lr, and the problem reaches its minimum 2 (closed form); a step of
    lr / |g|_2 = lr / inf = 0 would leave it at its start. The other problem, of ordinary
    scale, takes the same iterates as alone."""

    def loss_of(x):
        return torch.stack((scale * (x[0, 0] - 2.0) ** 2, (x[1, 0] - 2.0) ** 2))

    x = torch.nn.Parameter(torch.zeros(2, 1, dtype=DT))
    batched_lbfgs([x], lambda: loss_of(x), (2,), 1.0, 50)
    alone = torch.nn.Parameter(torch.zeros(1, 1, dtype=DT))
    batched_lbfgs([alone], lambda: (alone[:, 0] - 2.0) ** 2, (1,), 1.0, 50)
    assert math.isinf(float((torch.tensor(4.0 * scale, dtype=DT)) ** 2))
    assert float(x[0, 0]) == pytest.approx(2.0, abs=1e-6)
    assert float(x[1, 0]) == float(alone[0, 0])


#: (objective of p (1, 2), start, minimum): problems whose line searches need the cubic
#: (the weighted quadratic, Rosenbrock) or whose curvature pairs carry the scale (the quartic)
STEEP = {
    "quartic": (lambda p: ((p - 5.0) ** 4).sum(1), [0.0, 1.0], [5.0, 5.0]),
    "quadratic": (
        lambda p: (
            torch.tensor([1.0, 10.0], dtype=DT) * (p - torch.tensor([0.3, -0.2], dtype=DT)) ** 2
        ).sum(1),
        [-1.2, 1.0],
        [0.3, -0.2],
    ),
    "rosenbrock": (
        lambda p: (1 - p[:, 0]) ** 2 + 100 * (p[:, 1] - p[:, 0] ** 2) ** 2,
        [-1.2, 1.0],
        [1.0, 1.0],
    ),
}


@pytest.mark.parametrize("scale", [1e160, 1e200, 1e300])
@pytest.mark.parametrize(
    "problem,positive",
    [*((name, False) for name in STEEP), ("quartic", True)],  # log coordinates: p > 0
    ids=[*STEEP, "quartic-log-coordinates"],
)
def test_a_steep_objective_takes_the_iterates_of_the_same_objective_scaled_down(
    problem, positive, scale
):
    """L-BFGS is invariant to scaling the objective: at a scale where |g|^2, the curvature
    pairs' |y|^2 or the line search's cubic (products of slopes) overflow, a problem takes
    the iterates of the same problem at 1e20 (where nothing overflows), as many evaluations,
    and reaches its minimum (closed form; the quartic, whose flat minimum amplifies round-off,
    only the minimum). A gamma = s^T y / |y|^2 of inf / inf or x / inf = 0
    stalled it far from there; an overflowing cubic fell back to the bracket's midpoint."""
    objective, start, minimum = STEEP[problem]

    def solve(c):
        p = torch.nn.Parameter(torch.tensor([start], dtype=DT))
        calls = []

        def loss():
            calls.append(1)
            return c * objective(p)

        batched_lbfgs([p], loss, (1,), 1.0, 100, positive=[positive])
        return p.detach()[0], len(calls)

    (reference, n_ref), (got, n_got) = solve(1e20), solve(scale)
    first = torch.tensor([500.0 * scale, 500.0 * 1e20], dtype=DT)  # about |g| at the start
    assert first.square().isinf().tolist() == [True, False]
    if problem != "quartic":  # the quartic's flat minimum amplifies the scalings' round-off
        assert n_got == n_ref
        torch.testing.assert_close(got, reference, rtol=1e-12, atol=0)
    torch.testing.assert_close(got, torch.tensor(minimum, dtype=DT), rtol=0, atol=1e-6)
