"""Peer benchmark of the GP layer: flockgp's exact GPs against scikit-learn's
GaussianProcessRegressor on the same data and the same hyperparameters.

The data are those of the tetrahedron's 12 GPs (n = 4 agents x d = 3 outputs, B = 1, velocity
inputs p = 3): m velocities per agent drawn uniformly in [-15, 15]^3, targets the tetra
disturbance f_i(v) (``conf/disturbance/tetra.yaml``; agents 2 and 4 and two of the other
outputs are constant, so their GPs see noise only) plus N(0, 1) noise, as the learner's data
set (10). flockgp normalizes inputs per agent and column and targets per agent and output
(the model's ``transform``, :class:`flockgp.gp.DataTransform`); sklearn gets the same
normalized arrays, one GP at a time.

Kernel mapping (normalized units): flockgp's ScaleKernel(RBFKernel(ARD)) with the Gaussian
likelihood's noise s^2 is o * exp(-|x - x'|^2 / (2 l^2)) + s^2 delta, i.e. sklearn's
``ConstantKernel(o) * RBF(l) + WhiteKernel(s^2)`` with ``alpha=0`` (sklearn's default 1e-10
jitter would differ from flockgp's K + s^2 I).

(i) prediction at fixed hyperparameters: flockgp's fitted hyperparameters are copied into
    sklearn (``optimizer=None``, every hyperparameter "fixed"); the posterior means must agree
    to 1e-8 relative. Timed: one state (the control loop's call: the 12 GPs at one point each;
    sklearn needs 12 ``predict`` calls) and a test set of points (flockgp calls its mean once
    per point for all 12 GPs, sklearn predicts all points of one GP per call).
(ii) fitting: flockgp's marginal-likelihood fit (``GPLearner.fit_offline``, the default
    FitOptions of ``conf/gp/exact.yaml``: Adam, 100 iterations, lr 0.05, all 12 GPs in one
    batch) against sklearn's L-BFGS-B (``n_restarts_optimizer=0``) over the 12 GPs one after
    another, both from the same starting hyperparameters (gpytorch's defaults, softplus(0) =
    ln 2 for the lengthscales and outputscale, and flockgp's starting noise). Reported: both
    times, the RMSE of each fitted mean against the true force on held-out points, and the
    log marginal likelihood each reached.

    python benchmarks/sklearn_peer.py [tiny|quick|full]    (or python -m benchmarks.sklearn_peer)
"""

from __future__ import annotations

import functools
import math
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

if __package__ in (None, ""):  # run as a script: python benchmarks/sklearn_peer.py
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import Row, check_size, pick, unavailable  # noqa: E402
from benchmarks.ode_peers import load, report, version  # noqa: E402
from flockgp.disturbances import Disturbance  # noqa: E402
from flockgp.gp import Exact, FitOptions, GPLearner  # noqa: E402
from flockgp.gp.fit import exact_mll  # noqa: E402

N, B, D = 4, 1, 3  # agents, batch, outputs (= space dimension; velocity inputs: p = D)
NOISE_STD = 1.0
V_RANGE = 15.0  # training velocities in [-15, 15]^3
TEST_RANGE = 12.0  # held-out velocities in [-12, 12]^3, inside the data
AGREE = 1e-8  # relative agreement of the fixed-hyperparameter predictions
TARGET = ">= 3x, with equal predictions"
FIT_RATIO = 2.0  # a hyperparameter fit of the 12 GPs against sklearn's 12 sequential fits
FIT_TARGET = f">= {FIT_RATIO:g}x"
DT = torch.float64


def make_data(m: int, n_test: int, seed: int = 0) -> dict:
    """Training inputs X (n, B, m, p) and noisy targets Y (n, B, m, d), held-out states (T, n,
    B, 2, d) and their true forces (T, n, B, d)."""
    gen = torch.Generator().manual_seed(seed)
    dist = Disturbance(**load("disturbance", "tetra"))

    def force(v: torch.Tensor) -> torch.Tensor:  # v (n, K, d) -> f (n, K, d)
        return dist.from_state(torch.stack((torch.zeros_like(v), v), -2))

    v = (2 * torch.rand(N, B * m, D, generator=gen, dtype=DT) - 1) * V_RANGE
    Y = force(v) + NOISE_STD * torch.randn(N, B * m, D, generator=gen, dtype=DT)
    vt = (2 * torch.rand(N, n_test, D, generator=gen, dtype=DT) - 1) * TEST_RANGE
    states = torch.stack((torch.zeros_like(vt), vt), -2)  # (n, T, 2, d)
    return {
        "X": v.view(N, B, m, D),
        "Y": Y.view(N, B, m, D),
        "states": states.unsqueeze(2).movedim(1, 0),  # (T, n, B=1, 2, d)
        "f_test": force(vt).unsqueeze(2).movedim(1, 0),  # (T, n, 1, d)
    }


def flockgp_learner(m: int, iters: int = 100, optimizer: str = "adam") -> GPLearner:
    """The exact GP learner of conf/gp/exact.yaml (default FitOptions: Adam, lr 0.05, 100
    iterations; fewer only for the "tiny" size), or the same with ``optimizer``."""
    model = functools.partial(Exact, noise_std=NOISE_STD)
    fit = FitOptions(iters=iters, optimizer=optimizer)
    return GPLearner(budget=m, model=model, fit=fit).bind(N, B, D)


def normalized(learner: GPLearner, data: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fit's normalized inputs (n, m, p), targets (n, m, d) and test inputs (n, T, p)."""
    tf = learner.model.transform
    xn = tf.x(data["X"])[:, 0]
    yn = tf.y(data["Y"])[:, 0]
    vt = data["states"][:, :, 0, 1]  # (T, n, d)
    tn = tf.x(vt.transpose(0, 1).unsqueeze(1))[:, 0]
    return xn.numpy(), yn.numpy(), tn.numpy()


def flockgp_hypers(learner: GPLearner) -> dict[str, np.ndarray]:
    """outputscale o (n, d), lengthscales l (n, d, p) and noise s^2 (n, d), normalized units."""
    model = learner.model
    kernel = model.covar_module
    return {
        "outputscale": kernel.outputscale.detach()[:, 0].numpy(),
        "lengthscale": kernel.base_kernel.lengthscale.detach()[:, 0, :, 0].numpy(),
        "noise": model.likelihood.noise.detach()[:, 0, :, 0].numpy(),
    }


def sklearn_kernel(o: float, ls, noise: float, fixed: bool):
    """ConstantKernel(o) * RBF(l) + WhiteKernel(s^2): flockgp's kernel in normalized units.
    Free: sklearn's default bounds, except the noise's lower bound 1e-4 (gpytorch's
    GaussianLikelihood constraint)."""
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    if fixed:
        return ConstantKernel(o, "fixed") * RBF(ls, "fixed") + WhiteKernel(noise, "fixed")
    return ConstantKernel(o) * RBF(ls) + WhiteKernel(noise, (1e-4, 1e5))


def sklearn_fit(xn, yn, hypers: dict, fixed: bool) -> list:
    """One GaussianProcessRegressor per (agent, output), fitted one after another."""
    from sklearn.gaussian_process import GaussianProcessRegressor

    gps = []
    for i in range(N):
        for j in range(D):
            kernel = sklearn_kernel(
                float(hypers["outputscale"][i, j]),
                hypers["lengthscale"][i, j].tolist(),
                float(hypers["noise"][i, j]),
                fixed,
            )
            gp = GaussianProcessRegressor(
                kernel,
                alpha=0.0,
                optimizer=None if fixed else "fmin_l_bfgs_b",
                n_restarts_optimizer=0,
                normalize_y=False,
            )
            gps.append(gp.fit(xn[i], yn[i, :, j]))
    return gps


def sklearn_predict(gps: list, tn: np.ndarray, learner: GPLearner) -> np.ndarray:
    """The 12 sklearn means at the normalized test inputs tn (n, T, p), in force units (T, n,
    1, d), unnormalized with flockgp's target map."""
    out = np.empty((N, tn.shape[1], D))
    for k, gp in enumerate(gps):
        i, j = divmod(k, D)
        out[i, :, j] = gp.predict(tn[i])
    yn = learner.model.transform.y
    loc, scale = yn.loc[:, 0].numpy(), yn.scale[:, 0].numpy()  # (n, d)
    return (out * scale[:, None] + loc[:, None]).transpose(1, 0, 2)[:, :, None]


def flockgp_predict(learner: GPLearner, states: torch.Tensor) -> torch.Tensor:
    """flockgp's mean at each test state, one call per state (12 GPs): (T, n, 1, d)."""
    with torch.inference_mode():
        return torch.stack([learner.mean(s) for s in states])


def initial_hypers(learner: GPLearner, data: dict) -> dict[str, np.ndarray]:
    """flockgp's starting point: gpytorch's defaults softplus(0) = ln 2 for the outputscale and
    lengthscales, the noise (noise_std / y_scale)^2 clamped to [1e-3, 0.5] (GPModel.condition)."""
    y_scale = data["Y"][:, 0].std(dim=-2, correction=0).numpy()  # (n, d), as Normalize.fit_
    return {
        "outputscale": np.full((N, D), math.log(2.0)),
        "lengthscale": np.full((N, D, D), math.log(2.0)),
        "noise": np.clip((learner.noise_std / y_scale) ** 2, 1e-3, 0.5),
    }


def log_ml_per_gp(learner: GPLearner, data: dict) -> np.ndarray:
    """flockgp's log marginal likelihood (normalized units) of each GP, in sklearn's order
    (agent-major, then output), at its hyperparameters."""
    model = learner.model
    tf, m = model.transform, data["X"].shape[-2]
    tx = tf.x(data["X"]).unsqueeze(-3).expand(N, B, D, m, D)
    ty = tf.y(data["Y"]).movedim(-1, -2)
    with torch.no_grad():
        mll = exact_mll(model.covar_module, model.likelihood, tx, ty) * m  # (N, B, D)
    return mll.reshape(-1).numpy()


def log_ml(learner: GPLearner, data: dict) -> float:
    """flockgp's total log marginal likelihood (normalized units) at its hyperparameters."""
    return float(log_ml_per_gp(learner, data).sum())


def rmse(pred, truth) -> float:
    return float(np.sqrt(np.mean((np.asarray(pred) - np.asarray(truth)) ** 2)))


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def warm_up() -> None:
    """One small fit of each, untimed: the first torch optimizer step imports torch._dynamo
    (about a second and a half), which is no part of a fit's cost."""
    from threadpoolctl import threadpool_limits

    data = make_data(10, 2, seed=1)
    learner = flockgp_learner(10, 2)
    learner.fit_offline(data["X"], data["Y"])
    xn, yn, _ = normalized(learner, data)
    with threadpool_limits(1), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sklearn_fit(xn, yn, initial_hypers(learner, data), fixed=False)


def bench(size: str, m: int) -> list[Row]:
    from threadpoolctl import threadpool_limits

    n_test = pick(size, 20, 200, 200)
    reps = pick(size, 1, 2, 3)  # full: a median of 3 at every m (one fit of m = 500 moved 1.7x)
    calls = pick(size, 20, 200, 500)
    iters = pick(size, 10, 100, 100)  # the default 100 Adam iterations; tiny: a test's time
    data = make_data(m, n_test)
    peer = f"scikit-learn {version('scikit-learn')} GaussianProcessRegressor"
    rows = []
    with threadpool_limits(1), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # (ii) fitting, interleaved: flockgp's batch of 12, then sklearn's 12 sequential fits
        fit_ours, fit_theirs, fit_lbfgs = [], [], []
        for _ in range(reps):
            lbfgs = flockgp_learner(m, iters, "lbfgs")
            fit_lbfgs.append(timed(lambda lbfgs=lbfgs: lbfgs.fit_offline(data["X"], data["Y"])))
            learner = flockgp_learner(m, iters)
            fit_ours.append(
                timed(lambda learner=learner: learner.fit_offline(data["X"], data["Y"]))
            )
            xn, yn, tn = normalized(learner, data)
            start = initial_hypers(learner, data)
            t0 = time.perf_counter()
            fitted = sklearn_fit(xn, yn, start, fixed=False)
            fit_theirs.append(time.perf_counter() - t0)
        sk_warnings = sum(1 for w in caught if "Convergence" in type(w.message).__name__)
        pred_ours = flockgp_predict(learner, data["states"]).numpy()
        pred_fitted = sklearn_predict(fitted, tn, learner)
        truth = data["f_test"].numpy()
        lml_ours = log_ml(learner, data)
        per_gp_theirs = np.array([gp.log_marginal_likelihood_value_ for gp in fitted])
        lml_theirs = float(per_gp_theirs.sum())
        per_gp_lbfgs = log_ml_per_gp(lbfgs, data)
        rmse_lbfgs = rmse(flockgp_predict(lbfgs, data["states"]).numpy(), data["f_test"].numpy())

        # (i) prediction at flockgp's fitted hyperparameters
        fixed = sklearn_fit(xn, yn, flockgp_hypers(learner), fixed=True)
        pred_fixed = sklearn_predict(fixed, tn, learner)
        agree = float(np.abs(pred_fixed - pred_ours).max() / np.abs(pred_ours).max())
        state = data["states"][0]
        one = [tn[i, :1] for i in range(N)]

        def ours_one():
            with torch.inference_mode():
                learner.mean(state)

        def theirs_one():
            for k, gp in enumerate(fixed):
                gp.predict(one[k // D])

        one_ours, one_theirs, set_ours, set_theirs = [], [], [], []
        for _ in range(pick(size, 3, 5, 7)):  # interleaved repeats
            one_ours.append(timed(lambda: [ours_one() for _ in range(calls)]) / calls)
            one_theirs.append(
                timed(lambda: [theirs_one() for _ in range(calls // 10)]) / (calls // 10)
            )
            set_ours.append(timed(lambda: flockgp_predict(learner, data["states"])))
            set_theirs.append(timed(lambda: sklearn_predict(fixed, tn, learner)))
    med = statistics.median
    hyp = flockgp_hypers(learner)
    common = (
        f"12 GPs (tetra: n = {N} agents x d = {D} outputs, B = 1), m = {m} points each, velocity "
        f"inputs in [-{V_RANGE:g}, {V_RANGE:g}]^3, targets the tetra disturbance + N(0, "
        f"{NOISE_STD:g}); float64, 1 thread (torch and BLAS). "
    )
    extra_pred = {
        "m": m,
        "n_test": n_test,
        "max_rel_diff": agree,
        "agree_tol": AGREE,
        "kernel_map": "ConstantKernel(o, fixed) * RBF(l, fixed) + WhiteKernel(s^2, fixed), "
        "alpha=0, optimizer=None, on flockgp's normalized data",
        "outputscale_range": [float(hyp["outputscale"].min()), float(hyp["outputscale"].max())],
        "noise_range": [float(hyp["noise"].min()), float(hyp["noise"].max())],
    }
    for case, ours, theirs, unit, scale, how in (
        (
            "one state (in-loop call)",
            med(one_ours),
            med(one_theirs),
            "us/call",
            1e6,
            "flockgp: one mean() call for the 12 GPs at one state; sklearn: 12 predict() calls "
            "of one point",
        ),
        (
            f"{n_test} test states",
            med(set_ours),
            med(set_theirs),
            "ms",
            1e3,
            f"flockgp: {n_test} mean() calls (one state, 12 GPs, each); sklearn: 12 predict() "
            f"calls of {n_test} points (its best use)",
        ),
    ):
        ratio = theirs / ours
        rows.append(
            Row(
                benchmark="sklearn_peer",
                case=f"exact GP m={m}, predict at fixed hyperparameters, {case}",
                metric=unit,
                flockgp=ours * scale,
                higher_is_better=False,
                peer=f"{peer} (optimizer=None)",
                peer_value=theirs * scale,
                target=TARGET,
                met=ratio >= 3.0 and agree <= AGREE,
                notes=common
                + f"{how}. sklearn's kernel = ConstantKernel(o) * RBF(l) + WhiteKernel(s^2), "
                f"alpha=0, all fixed at flockgp's fitted values; predictions agree to "
                f"{agree:.1g} relative (tolerance {AGREE:g}). Medians, interleaved.",
                extra=extra_pred,
            )
        )
    ours_fit, theirs_fit = med(fit_ours), med(fit_theirs)
    rmse_ours, rmse_theirs = rmse(pred_ours, truth), rmse(pred_fitted, truth)
    rows.append(
        Row(
            benchmark="sklearn_peer",
            case=f"exact GP m={m}, hyperparameter fit, 12 GPs",
            metric="s",
            flockgp=ours_fit,
            higher_is_better=False,
            peer=f"{peer} (L-BFGS-B, n_restarts_optimizer=0), 12 sequential fits",
            peer_value=theirs_fit,
            target=FIT_TARGET,
            met=theirs_fit / ours_fit >= FIT_RATIO,
            notes=common
            + f"flockgp: GPLearner.fit_offline (normalization, Adam {iters} iterations at lr "
            "0.05 on the 12 GPs' summed marginal likelihood, posterior cache); sklearn: fit() of "
            "each GP (L-BFGS-B on its log marginal likelihood, then its Cholesky), same normalized "
            "data and starting hyperparameters. Force RMSE against the true f on "
            f"{n_test} held-out states: flockgp {rmse_ours:.3g}, sklearn {rmse_theirs:.3g}; "
            f"total log marginal likelihood reached: flockgp {lml_ours:.1f}, sklearn "
            f"{lml_theirs:.1f}; sklearn convergence warnings: {sk_warnings}. Median of {reps}, "
            "interleaved.",
            extra={
                "m": m,
                "repeats": reps,
                "adam_iters": iters,
                "rmse_flockgp": rmse_ours,
                "rmse_sklearn": rmse_theirs,
                "log_ml_flockgp": lml_ours,
                "log_ml_sklearn": lml_theirs,
                "sklearn_convergence_warnings": sk_warnings,
                "fit_s_flockgp": fit_ours,
                "fit_s_sklearn": fit_theirs,
            },
        )
    )
    lbfgs_fit = med(fit_lbfgs)
    # "equal or better" per GP, to the optimizers' own tolerance (1e-6 of the value, at least 1e-3)
    slack = np.maximum(1e-3, 1e-6 * np.abs(per_gp_theirs))
    as_good = int((per_gp_lbfgs >= per_gp_theirs - slack).sum())
    worst = float((per_gp_lbfgs - per_gp_theirs).min())
    rows.append(
        Row(
            benchmark="sklearn_peer",
            case=f"exact GP m={m}, hyperparameter fit, 12 GPs, batched L-BFGS",
            metric="s",
            flockgp=lbfgs_fit,
            higher_is_better=False,
            peer=f"{peer} (L-BFGS-B, n_restarts_optimizer=0), 12 sequential fits",
            peer_value=theirs_fit,
            target=f"{FIT_TARGET}, log marginal likelihood >= sklearn's on every GP",
            met=theirs_fit / lbfgs_fit >= FIT_RATIO and as_good == len(per_gp_theirs),
            notes=common
            + f"flockgp: gp.fit.optimizer=lbfgs (flockgp.gp.lbfgs: per-GP L-BFGS, asynchronous "
            f"rounds, positive hyperparameters in log coordinates, a Wolfe line search, at most "
            f"{iters} iterations, all 12 GPs in one batch); log marginal "
            f"likelihood at least sklearn's (to 1e-6 relative) on {as_good} of "
            f"{len(per_gp_theirs)} GPs (the worst {worst:+.3g}), total {per_gp_lbfgs.sum():.1f} "
            f"against sklearn's {lml_theirs:.1f} and Adam's {lml_ours:.1f}; force RMSE "
            f"{rmse_lbfgs:.3g} (sklearn {rmse_theirs:.3g}). Median of {reps}, interleaved.",
            extra={
                "m": m,
                "repeats": reps,
                "lbfgs_iters": iters,
                "log_ml_per_gp_flockgp": per_gp_lbfgs.tolist(),
                "log_ml_per_gp_sklearn": per_gp_theirs.tolist(),
                "gps_as_good": as_good,
                "rmse_flockgp": rmse_lbfgs,
                "fit_s_flockgp": fit_lbfgs,
            },
        )
    )
    return rows


def run(size: str) -> list[Row]:
    check_size(size)
    try:
        import sklearn  # noqa: F401
        import threadpoolctl  # noqa: F401
    except ImportError as exc:
        case = "exact GP, vs scikit-learn"
        return [unavailable("sklearn_peer", case, "scikit-learn", exc, TARGET, False)]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        warm_up()
        rows = []
        for m in pick(size, (30,), (200,), (200, 500)):
            rows.extend(bench(size, m))
        return rows
    finally:
        torch.set_num_threads(threads)


if __name__ == "__main__":
    report(run(sys.argv[1] if len(sys.argv) > 1 else "quick"))
