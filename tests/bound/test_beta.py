"""beta of Lemma 1 (flockgp.bound.beta): the three rules against direct numpy evaluations of
their formulas, their monotonicity, Lemma 1's split of epsilon, and the RKHS-norm estimate."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch

from flockgp.bound import BetaRule, BoundConfig, information_gain
from flockgp.bound.beta import (
    beta_of,
    chowdhury,
    fiedler,
    fiedler_logdet,
    per_gp_delta,
    rkhs_estimate,
    srinivas,
)
from flockgp.bound.guarantee import check_posterior
from flockgp.errors import ParameterError

from .toys import raw_hyper, rbf

DT = torch.float64
GAMMAS = torch.tensor([0.5, 2.0, 10.0, 80.0], dtype=DT)


@pytest.mark.parametrize("eps", [0.5, 0.9, 0.99])
@pytest.mark.parametrize("gps", [1, 6, 12])
def test_union_bound(eps, gps):
    """d n GPs each failing with delta hold jointly with P >= 1 - d n delta = eps, whatever
    their dependence: tight for disjoint failure events, where the paper's independent split
    1 - eps^(1/(d n)) leaves a joint probability below eps."""
    delta = per_gp_delta(eps, gps)
    assert gps * delta == pytest.approx(1 - eps, rel=1e-12)
    paper = 1 - eps ** (1 / gps)
    assert delta <= paper * (1 + 1e-12)  # Bernoulli: (1 - delta)^gps >= 1 - gps delta
    if gps > 1:
        assert 1 - gps * paper < eps  # disjoint failures: the paper's split falls short


def test_union_bound_by_hand():
    """The tetrahedron's 12 GPs at eps = 0.95: 0.05 / 12 (the paper's split gives 0.004265)."""
    assert per_gp_delta(0.95, 12) == pytest.approx(0.004166666666666667, rel=1e-12)
    assert 1 - 0.95 ** (1 / 12) == pytest.approx(0.0042653, rel=1e-4)


def _rule(rule: str, B, gamma, delta=0.01, m=100):
    """beta of each rule as a function of (B, gamma); fiedler's 'gamma' is its log-determinant
    over 2 (the data's own information gain at lambda <= 1)."""
    B, gamma = torch.as_tensor(B, dtype=DT), torch.as_tensor(gamma, dtype=DT)
    r, lam = torch.tensor(0.5, dtype=DT), torch.tensor(0.04, dtype=DT)
    if rule == "srinivas":
        return srinivas(B, gamma, torch.tensor(float(m), dtype=DT), delta)
    if rule == "chowdhury":
        return chowdhury(B, r, lam, gamma, delta)
    return fiedler(B, r, lam, 2.0 * gamma, delta)


@pytest.mark.parametrize("rule", [r.value for r in BetaRule])
def test_beta_grows_with_gamma_and_rkhs(rule):
    by_gamma = _rule(rule, 3.0, GAMMAS)
    assert bool((by_gamma.diff() > 0).all())
    by_rkhs = _rule(rule, torch.tensor([0.1, 1.0, 5.0, 50.0], dtype=DT), 4.0)
    assert bool((by_rkhs.diff() > 0).all())


@pytest.mark.parametrize("B,gamma,m,delta", [(2.0, 5.0, 200, 0.004), (10.0, 40.0, 25, 0.05)])
def test_srinivas_is_eq_11(B, gamma, m, delta):
    want = math.sqrt(2 * B**2 + 300 * gamma * math.log((m + 1) / delta) ** 3)
    t = {k: torch.tensor(float(v), dtype=DT) for k, v in dict(B=B, g=gamma, m=m).items()}
    got = srinivas(t["B"], t["g"], t["m"], delta)
    assert float(got) == pytest.approx(want, rel=1e-12)


def test_chowdhury_at_unit_noise_is_the_papers_formula():
    """At s = 1 the rule is Chowdhury and Gopalan's B + R sqrt(2 (gamma + 1 + ln(1/delta)))."""
    B, R, g, delta = 3.0, 0.7, 12.0, 0.01
    want = B + R * math.sqrt(2 * (g + 1 + math.log(1 / delta)))
    B_, R_, s2, g_ = (torch.tensor(v, dtype=DT) for v in (B, R, 1.0, g))
    got = chowdhury(B_, R_, s2, g_, delta)
    assert float(got) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("fixture", ["toy1", "toy2"])
@pytest.mark.parametrize("noise_bound", [0.1, 2.0])
def test_fiedler_matches_numpy(fixture, noise_bound, request):
    """beta = B + R_n / sqrt(lam) sqrt(ln det(lam_bar / lam K + lam_bar I) - 2 ln delta) with
    the data's Gram matrix in normalized units (K_raw / y_scale^2, lam = noise / y_scale^2,
    R_n = R / y_scale), by numpy's slogdet."""
    learner = request.getfixturevalue(fixture)
    model = learner.model
    h = raw_hyper(learner)
    delta, B = 0.02, 1.5
    gamma = information_gain(model, model.transform.x.loc.unsqueeze(-2), 1)  # unused by fiedler
    got = beta_of(BetaRule.fiedler, model, gamma, torch.full(model.batch_shape, B, dtype=DT),
                  noise_bound, delta)[0, 0].numpy()  # fmt: skip
    for j in range(learner.dim):
        ys2 = h["y_scale"][j] ** 2
        K = rbf(h["X"], h["X"], h["ls"][j], h["os"][j]) / ys2
        lam = h["noise"][j] / ys2
        lam_bar = max(1.0, lam)
        logdet = np.linalg.slogdet(lam_bar / lam * K + lam_bar * np.eye(len(K)))[1]
        r_n = noise_bound / h["y_scale"][j]
        want = B + r_n / math.sqrt(lam) * math.sqrt(logdet - 2 * math.log(delta))
        assert got[j] == pytest.approx(want, rel=1e-8)


def test_fiedler_with_large_noise_uses_lambda_bar():
    """lam > 1: lam_bar = lam, and ln det(K + lam I) enters (numpy on a small Gram matrix)."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(5, 2))
    K, lam, B, R, delta = rbf(X, X, np.array([1.0, 2.0]), 2.0), 3.0, 1.0, 0.5, 0.1
    L = torch.linalg.cholesky(torch.as_tensor(K + lam * np.eye(5)))
    logdet = fiedler_logdet(L, torch.tensor(lam, dtype=DT), torch.tensor(5.0, dtype=DT))
    assert float(logdet) == pytest.approx(np.linalg.slogdet(K + lam * np.eye(5))[1], rel=1e-12)
    want = B + R / math.sqrt(lam) * math.sqrt(float(logdet) - 2 * math.log(delta))
    B_, R_, lam_ = (torch.tensor(v, dtype=DT) for v in (B, R, lam))
    got = fiedler(B_, R_, lam_, logdet, delta)
    assert float(got) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("fixture", ["toy1", "toy2"])
def test_rkhs_estimate_is_the_posterior_means_norm(fixture, request):
    """scale |mu|_k with mu = K w, w = (K + s^2 I)^-1 y: sqrt(w^T K w) by numpy, normalized."""
    learner = request.getfixturevalue(fixture)
    h = raw_hyper(learner)
    got = rkhs_estimate(learner.model, 2.0)[0, 0].numpy()
    for j in range(learner.dim):
        ys2 = h["y_scale"][j] ** 2
        K = rbf(h["X"], h["X"], h["ls"][j], h["os"][j]) / ys2
        y = (h["Y"][:, j] - h["y_loc"][j]) / h["y_scale"][j]
        w = np.linalg.solve(K + h["noise"][j] / ys2 * np.eye(len(K)), y)
        assert got[j] == pytest.approx(2.0 * math.sqrt(w @ K @ w), rel=1e-8)


@pytest.mark.parametrize(
    "key,value",
    [("epsilon", 1.0), ("epsilon", 0.0), ("beta", ["bogus"]), ("beta", []),
     ("beta", ["fiedler", "srinivas", "fiedler"]), ("rkhs_norm", -1.0),
     ("pad", -0.1), ("candidates", 0), ("omega", [[0, 0], [0, 1]]), ("omega", [[0, 0]]),
     ("hull", "sometimes"), ("noise_bound", 0.0)],
)  # fmt: skip
def test_bad_settings(key, value):
    with pytest.raises(ParameterError) as err:
        BoundConfig(**{key: value})
    assert err.value.param == key


@pytest.mark.parametrize("kind", ["sgpr", "svgp"])
def test_sparse_kinds_use_their_data_factor_of_the_training_data(kind):
    """For the sparse kinds the bound's data factor is chol(K + s^2 I) of their training data
    (their own kernel and noise), as numpy computes it; Fiedler's beta and the RKHS estimate
    follow it."""
    from flockgp.gp import SGPR, SVGP

    from .toys import toy_learner

    learner = toy_learner(1, m=12, seed=2, kind={"sgpr": SGPR, "svgp": SVGP}[kind], inducing=4)
    model = learner.model
    h = raw_hyper(learner)
    ys2 = h["y_scale"][0] ** 2
    K = rbf(h["X"], h["X"], h["ls"][0], h["os"][0]) / ys2
    lam = h["noise"][0] / ys2
    want = np.linalg.cholesky(K + lam * np.eye(12))
    np.testing.assert_allclose(model.data_factor()[0, 0, 0].numpy(), want, rtol=1e-8, atol=1e-10)
    y = (h["Y"][:, 0] - h["y_loc"][0]) / h["y_scale"][0]
    w = np.linalg.solve(K + lam * np.eye(12), y)
    assert float(rkhs_estimate(model, 1.0)) == pytest.approx(math.sqrt(w @ K @ w), rel=1e-8)
    delta, B = 0.05, 1.0
    lam_bar = max(1.0, lam)
    logdet = np.linalg.slogdet(lam_bar / lam * K + lam_bar * np.eye(12))[1]
    want_b = B + 0.1 / h["y_scale"][0] / math.sqrt(lam) * math.sqrt(logdet - 2 * math.log(delta))
    gamma = information_gain(model, model.transform.x.loc.unsqueeze(-2), 1)
    got = beta_of(BetaRule.fiedler, model, gamma, torch.full((1, 1, 1), B, dtype=DT), 0.1, delta)
    assert float(got) == pytest.approx(want_b, rel=1e-8)


def test_ragged_data_use_the_valid_points_only():
    """Masked slots of ragged data (the ``variance`` data policy) count for nothing: the std
    matches the learner's, Fiedler's beta and the RKHS estimate are those of the valid points."""
    from .toys import toy_learner

    learner = toy_learner(1, m=12, seed=3)
    keep = torch.tensor([1, 1, 0, 1, 1, 1, 0, 1, 0, 1, 1, 0], dtype=torch.bool)
    X, Y = learner.data.X, learner.data.Y
    learner.model.condition(X, Y, refit=False, mask=keep.view(1, 1, -1))
    model = learner.model
    assert model.count.tolist() == [[[8]]]
    assert check_posterior(model, torch.tensor([[[0.3]]], dtype=DT)) <= 1e-10
    h = raw_hyper(learner)
    h["X"], h["Y"] = h["X"][keep.numpy()], h["Y"][keep.numpy()]
    ys2 = h["y_scale"][0] ** 2
    K = rbf(h["X"], h["X"], h["ls"][0], h["os"][0]) / ys2
    lam = h["noise"][0] / ys2
    lam_bar, delta, B = max(1.0, lam), 0.05, 1.0
    logdet = np.linalg.slogdet(lam_bar / lam * K + lam_bar * np.eye(8))[1]
    want = B + 0.1 / h["y_scale"][0] / math.sqrt(lam) * math.sqrt(logdet - 2 * math.log(delta))
    gamma = information_gain(model, model.transform.x.loc.unsqueeze(-2), 1)
    got = beta_of(BetaRule.fiedler, model, gamma, torch.full((1, 1, 1), B, dtype=DT), 0.1, delta)
    assert float(got) == pytest.approx(want, rel=1e-8)
    y = (h["Y"][:, 0] - h["y_loc"][0]) / h["y_scale"][0]
    w = np.linalg.solve(K + lam * np.eye(8), y)
    assert float(rkhs_estimate(model, 1.0)) == pytest.approx(math.sqrt(w @ K @ w), rel=1e-8)


def test_omega_columns_checked_before_a_run():
    cfg = BoundConfig(omega=[[0, 0], [1, 1]])
    assert cfg.check_input_dim(2) is cfg
    with pytest.raises(ParameterError) as err:
        cfg.check_input_dim(3)
    assert err.value.param == "omega"


@pytest.mark.parametrize(
    "lam,noise,inputs",
    [(1e-2, 0.1, "uniform"), (1e-4, 0.01, "uniform"), (4.0, 0.5, "uniform"), (56.0, 7.5, "same")],
)
def test_fiedler_covers_an_rkhs_function(lam, noise, inputs):
    """Fiedler et al.'s a-posteriori bound, as flockgp computes it (R / sqrt(lambda)), covers a
    function of known RKHS norm B under Gaussian noise of std R with probability >= 1 - delta,
    uniformly over a grid, for lambda below, at and above 1 (also lambda != R^2)."""
    rng = np.random.default_rng(0)
    B, delta, n, draws, ell = 2.0, 0.05, 40, 400, 0.2
    xs = np.linspace(-1.0, 1.0, 301)

    def k(a, b):
        return np.exp(-0.5 * ((a[:, None] - b[None, :]) / ell) ** 2)

    fails, tight = 0, []
    for _ in range(2):  # designs
        z, a = rng.uniform(-1, 1, 15), rng.standard_normal(15)
        a *= B / math.sqrt(a @ k(z, z) @ a)  # |f|_k = B exactly
        X = rng.uniform(-1, 1, n) if inputs == "uniform" else np.zeros(n)
        pts = np.concatenate([xs, X])
        L = np.linalg.cholesky(k(X, X) + lam * np.eye(n))
        V = np.linalg.solve(L, k(pts, X).T)
        sigma = np.sqrt(np.clip(1.0 - (V * V).sum(0), 1e-300, None))
        Y = (k(X, z) @ a)[:, None] + noise * rng.standard_normal((n, draws))
        mu = k(pts, X) @ np.linalg.solve(L.T, np.linalg.solve(L, Y))
        lt = torch.as_tensor(L)
        logdet = fiedler_logdet(lt, torch.tensor(lam, dtype=DT), torch.tensor(float(n), dtype=DT))
        t = functools.partial(torch.tensor, dtype=DT)
        beta = fiedler(t(B), t(noise), t(lam), logdet, delta)
        ratio = (np.abs(mu - (k(pts, z) @ a)[:, None]) / sigma[:, None]).max(0)
        fails += int((ratio > float(beta)).sum())
        tight.append(float(beta) / np.quantile(ratio, 1 - delta))
    rate = fails / (2 * draws)
    assert rate <= delta + 3 * math.sqrt(delta * (1 - delta) / (2 * draws))
    # and not vacuous: within 12x of the smallest beta that covers 1 - delta of the draws (the
    # R / lambda of the authors' code is 1/sqrt(lambda) = 100x wider at lambda = 1e-4)
    assert max(tight) < 12.0


def _greedy_gain(K: np.ndarray, noise: float, steps: int) -> list[float]:
    """The greedy information gain 1/2 ln det(I + K_A / s^2) after each of ``steps`` picks (the
    largest posterior variance first), numpy."""
    picked, out = [], []
    var = K.diagonal().copy()
    for _ in range(steps):
        picked.append(int(np.argmax(var)))
        A = K[np.ix_(picked, picked)]
        out.append(0.5 * np.linalg.slogdet(np.eye(len(picked)) + A / noise)[1])
        kA = K[:, picked]
        var = K.diagonal() - np.einsum(
            "ij,ji->i", kA, np.linalg.solve(A + noise * np.eye(len(A)), kA.T)
        )
    return out


@pytest.mark.parametrize("rule", ["chowdhury", "srinivas"])
@pytest.mark.parametrize("fixture", ["toy1", "toy2"])
def test_the_gamma_rules_on_a_fitted_gp_against_numpy(fixture, rule, request):
    """beta of a fitted GP whose noise variance is far from 1 (s^2 ~ 1e-3 normalized), so that
    R / s and R / s^2 differ, with gamma the greedy gain over the candidates by numpy, divided
    by 1 - 1/e (the greedy's guarantee):
    Chowdhury and Gopalan (Theorem 2, in the kernel k / s^2 at lambda = 1):
    B + (R_n / s) sqrt(2 (gamma_m + 1 + ln(1/delta))); Srinivas et al., eq. (11):
    sqrt(2 B^2 + 300 gamma_(m+1) ln^3((m + 1) / delta)), with m the data count."""
    from flockgp.bound.gamma import candidates
    from flockgp.bound.omega import Box

    learner = request.getfixturevalue(fixture)
    model, h = learner.model, raw_hyper(learner)
    p = learner.input_dim
    box = Box(torch.full((1, 1, p), -1.0, dtype=DT), torch.full((1, 1, p), 1.0, dtype=DT))
    cand = candidates(model, box, 16, torch.Generator().manual_seed(0))
    m = int(model.count.max())
    gamma = information_gain(model, cand, m + 1)
    B, R, delta = 1.5, 0.1, 0.01
    got = beta_of(BetaRule(rule), model, gamma, torch.full(model.batch_shape, B, dtype=DT),
                  R, delta)[0, 0].numpy()  # fmt: skip
    C = cand[0, 0].numpy()
    for j in range(learner.dim):
        s2 = h["noise"][j] / h["y_scale"][j] ** 2
        assert s2 < 0.05  # far from 1: the test tells R / s from R / s^2
        gains = _greedy_gain(rbf(C, C, h["ls"][j], h["os"][j]), h["noise"][j], m + 1)
        upper = [g / (1 - 1 / math.e) for g in gains]  # gains[k]: after k + 1 picks
        if rule == "chowdhury":
            r_n = R / h["y_scale"][j]
            want = B + r_n / math.sqrt(s2) * math.sqrt(2 * (upper[m - 1] + 1 + math.log(1 / delta)))
        else:
            want = math.sqrt(2 * B**2 + 300 * upper[m] * math.log((m + 1) / delta) ** 3)
        assert got[j] == pytest.approx(want, rel=1e-8)
