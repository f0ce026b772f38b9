"""GPLearner (flockgp/gp/learner.py): bad settings raise ParameterError naming them (the model's
and data policy's scoped), its Hydra config, binding, the schedule of samples and switches
(Assumption 2), seeded measurement noise, the prior before data, and the online learning of a
known force by every kind."""

from __future__ import annotations

import functools
import signal
import warnings

import numpy as np
import pytest
import torch

from flockgp.artifacts import gp_report
from flockgp.errors import ParameterError
from flockgp.gp import (
    SGPR,
    SVGP,
    Exact,
    FitOptions,
    GPLearner,
    Inputs,
    Schedule,
    Variance,
    Window,
    make_model,
)
from flockgp.gp.sparse import collapsed_bound, initial_inducing
from flockgp.layout import to_agent_major

DT = torch.float64
SIZES = {"n": 2, "batch": 1, "dim": 2}
CLASSES = {"exact": Exact, "sgpr": SGPR, "svgp": SVGP}


def _bound(model=Exact, **learner):
    """A learner bound to SIZES, as a call."""
    return lambda: GPLearner(model=model, **learner).bind(**SIZES)


def _exact(**kwargs):
    return _bound(functools.partial(Exact, **kwargs))


def _sparse(kind, **kwargs):
    return _bound(functools.partial(kind, **kwargs))


def _not_a_kernel(**kwargs):
    return "not a kernel"


def _bind(**sizes):
    return lambda: GPLearner().bind(**{**SIZES, **sizes})


@pytest.mark.parametrize(
    ("make", "param"),
    [
        pytest.param(lambda: GPLearner(budget=0), "budget", id="budget-0"),
        pytest.param(lambda: GPLearner(budget=2.5), "budget", id="budget-2.5"),
        pytest.param(_sparse(SGPR, inducing=-3), "model.inducing", id="inducing"),
        pytest.param(_sparse(SVGP, inducing=0), "model.inducing", id="svgp-inducing"),
        pytest.param(_exact(noise_std=0.0), "model.noise_std", id="noise_std-0"),
        pytest.param(_exact(noise_std=float("nan")), "model.noise_std", id="noise_std-nan"),
        pytest.param(lambda: Schedule(sample_every=-0.05), "sample_every", id="sample_every"),
        pytest.param(lambda: Schedule(update_every=0), "update_every", id="update_every"),
        pytest.param(lambda: Schedule(first_update=-1.0), "first_update", id="first_update"),
        pytest.param(lambda: Schedule(refit_growth=0.5), "refit_growth", id="refit_growth"),
        pytest.param(lambda: GPLearner(model="vfe"), "model", id="model-name"),
        pytest.param(lambda: make_model("vfe"), "model", id="make_model"),
        pytest.param(_exact(inputs="acceleration"), "model.inputs", id="inputs"),
        pytest.param(lambda: FitOptions(optimizer="sgd"), "optimizer", id="optimizer"),
        pytest.param(lambda: FitOptions(iters=0), "iters", id="iters"),
        pytest.param(lambda: FitOptions(warm_iters=0), "warm_iters", id="warm_iters"),
        pytest.param(lambda: FitOptions(lr=-1.0), "lr", id="lr"),
        pytest.param(lambda: FitOptions(members=0), "members", id="members"),
        pytest.param(_exact(jitter=0.0), "model.jitter", id="jitter-0"),
        pytest.param(_exact(jitter=0.5), "model.jitter", id="jitter-0.5"),
        pytest.param(_exact(kernel=3), "model.kernel", id="kernel-3"),
        pytest.param(_exact(kernel=_not_a_kernel), "model.kernel", id="kernel-not-a-kernel"),
        pytest.param(_bind(dtype="int32"), "dtype", id="dtype"),
        pytest.param(_bind(n=0), "n", id="n"),
        pytest.param(_bind(batch=1.5), "batch", id="batch"),
        pytest.param(_bind(dim=0), "dim", id="dim"),
        pytest.param(lambda: GPLearner(schedule="often"), "schedule", id="schedule"),
        pytest.param(lambda: GPLearner(fit={"iters": 3}), "fit", id="fit"),
        pytest.param(lambda: GPLearner(seed=1.5), "seed", id="seed"),
        pytest.param(lambda: GPLearner(offline="yes"), "offline", id="offline"),
    ],
)
def test_bad_parameter_raises_naming_it(make, param):
    with pytest.raises(ParameterError) as info:
        make()
    assert isinstance(info.value, ValueError)
    assert info.value.param == param
    assert str(info.value).startswith(f"{param}=")


def test_bind_once_and_only_to_its_shapes():
    learner = GPLearner(budget=5)
    assert not learner.bound
    with pytest.raises(RuntimeError, match="not bound"):
        _ = learner.n
    assert learner.bind(**SIZES) is learner and learner.bound
    model, data = learner.model, learner.data
    assert learner.bind(**SIZES) is learner  # the same shapes: nothing happens
    assert learner.model is model and learner.data is data
    assert model.batch_shape == (2, 1, 2) and model.dtype == DT and data.budget == 5
    with pytest.raises(ParameterError, match="make a new GPLearner") as info:
        learner.bind(n=3, batch=1, dim=2)
    assert info.value.param == "learner"


def test_hydra_nested_partial_kernel_config():
    """The gp node as conf/gp/exact.yaml builds it: the model a partial with its kernel (a
    Hydra ``_partial_`` composed with sum_ / product), the schedule and the fit typed nodes."""
    instantiate = pytest.importorskip("hydra.utils").instantiate
    omegaconf = pytest.importorskip("omegaconf")
    cfg = omegaconf.OmegaConf.create(
        {
            "_target_": "flockgp.gp.GPLearner",
            "budget": 30,
            "model": {
                "_target_": "flockgp.gp.Exact",
                "_partial_": True,
                "inputs": "velocity",
                "noise_std": 0.5,
                "kernel": {
                    "_target_": "flockgp.gp.kernels.product",
                    "_partial_": True,
                    "kernels": [
                        {"_target_": "flockgp.gp.kernels.rbf", "_partial_": True},
                        {"_target_": "flockgp.gp.kernels.matern", "_partial_": True, "nu": 1.5},
                    ],
                },
            },
            "data": {"_target_": "flockgp.gp.Window", "_partial_": True, "acquire_until": 2.0},
            "schedule": {"_target_": "flockgp.gp.Schedule", "sample_every": 0.05},
            "fit": {"_target_": "flockgp.gp.FitOptions", "iters": 7, "members": 1},
        }
    )
    learner = instantiate(cfg)
    assert isinstance(learner, GPLearner) and not learner.bound
    assert learner.schedule.sample_every == 0.05 and learner.fit.iters == 7
    learner.bind(n=3, batch=2, dim=3)
    model = learner.model
    assert type(model) is Exact and model.dtype == DT
    assert model.covar_module.batch_shape == torch.Size([3, 2, 3])  # (n, B, d)
    assert model.batch_shape == torch.Size([3, 2, 3])
    assert learner.inputs is Inputs.velocity and learner.input_dim == 3
    assert learner.noise_std == 0.5 and learner.sample_every == 0.05
    assert model.fit_options is learner.fit and model.fit_members == 1
    assert learner.data.acquire_until == 2.0 and learner.data.budget == 30
    assert learner.frozen.kernel.fast


@pytest.mark.parametrize(
    ("budget", "update_every", "sample_every"), [(6, 0.2, 0.05), (10, 0.1, 0.05)]
)
def test_finitely_many_switches(budget, update_every, sample_every, gen):
    """A switch needs new data; once the budget is full and fitted, switching stops."""
    n, B, d = 2, 1, 2
    learner = GPLearner(
        budget=budget,
        schedule=Schedule(update_every=update_every, sample_every=sample_every),
        fit=FitOptions(iters=2),
        seed=0,
    ).bind(n, B, d)
    steps = 400  # 20 s at dt = 0.05
    for k in range(steps):
        t = k * sample_every
        v = torch.randn(n, B, d, generator=gen, dtype=DT)
        learner.measure(t, torch.stack((torch.zeros_like(v), v), -2), torch.sin(v))
        learner.maybe_switch(t)
    s, arrays = gp_report(learner)
    assert learner.data.m == budget
    assert 1 <= s["switches"] <= budget - 1
    # the last switch happened right after the budget filled, never later
    t_full = learner.sample_times[-1]
    assert t_full <= s["last_switch_time"] <= t_full + update_every + 1e-9
    assert np.all(np.diff(arrays["switch_times"]) >= update_every - 1e-9)
    assert s["first_switch_time"] == arrays["switch_times"][0]
    assert s["last_switch_time"] == arrays["switch_times"][-1]
    assert not learner.maybe_switch(1e6)
    assert learner.switches == s["switches"]
    # gp.npz arrays are batch-major: X (B, n, m, p), t (m,), lengthscale (B, n, d, p)
    assert arrays["X"].shape == (B, n, budget, d) and arrays["t"].shape == (budget,)
    assert arrays["lengthscale"].shape == (B, n, d, d)
    np.testing.assert_array_equal(arrays["X"], learner.data.X.transpose(0, 1).numpy())
    np.testing.assert_array_equal(arrays["t"], np.asarray(learner.sample_times))


@pytest.mark.parametrize("update_every", [3.5e-249, 1e-17, 1e-9])
def test_an_update_every_far_below_the_step_switches_at_each_new_sample(update_every, gen):
    """update_every below the sampling period (down to below the clock's resolution, where
    adding it to the next due time changes nothing): the schedule ends, one switch at each
    sample with new data, and switching stops with the budget as for any schedule."""
    n, B, d = 2, 1, 2
    learner = GPLearner(
        budget=6, schedule=Schedule(update_every=update_every, sample_every=0.05),
        fit=FitOptions(iters=2), seed=0,
    ).bind(n, B, d)  # fmt: skip
    switched = []

    def hung(signum, frame):
        raise TimeoutError("the switch schedule did not advance")

    before = signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)  # the loop that hung (or took minutes) with these values fails here
    try:
        for t in _stream(learner, gen, seconds=1.0):
            switched.append(learner.maybe_switch(t))
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, before)
    # a switch from the second sample (2 points) until the budget is full (6 samples)
    assert switched[:7] == [False, True, True, True, True, True, False]
    assert not any(switched[6:])
    assert learner.switches == 5


def _stream(learner, gen, seconds=10.0, every=0.05):
    """Feed ``learner`` a measurement every ``every`` s for ``seconds``; yields each time, for
    the caller to offer a switch."""
    n, B, d = learner.n, learner.batch, learner.dim
    for k in range(round(seconds / every)):
        t = k * every
        v = torch.randn(n, B, d, generator=gen, dtype=DT)
        learner.measure(t, torch.stack((torch.zeros_like(v), v), -2), torch.sin(v))
        yield t


def _fits_at_switches(learner, gen, seconds=3.0) -> tuple[list[bool], list[bool]]:
    """Stream samples into ``learner`` and offer a switch at each; per switch made, whether it
    fitted the hyperparameters and whether the budget was full."""
    fitted, full = [], []
    for t in _stream(learner, gen, seconds=seconds):
        fits = len(learner.model.fit_times)
        if learner.maybe_switch(t):
            fitted.append(len(learner.model.fit_times) > fits)
            full.append(learner.data.full)
    return fitted, full


@pytest.mark.parametrize("every", [1, 3, 4])
def test_refit_every_kth_switch(every, gen):
    """Schedule(refit_every=K): the hyperparameters are fitted at the first switch and then at
    every K-th one, and on the budget's first filling."""
    schedule = Schedule(update_every=0.1, sample_every=0.05, refit_every=every)
    learner = GPLearner(budget=40, fit=FitOptions(iters=2, warm_iters=1), seed=0,
                        schedule=schedule).bind(2, 1, 2)  # fmt: skip
    fitted, full = _fits_at_switches(learner, gen)
    filled = full.index(True)  # the switch at which the budget first is full
    want = [k % every == 0 or k == filled for k in range(len(fitted))]
    assert len(fitted) >= 10 and fitted == want, (fitted, want)


def test_refit_every_counts_from_the_last_fit_a_full_budget_forced(gen):
    """Window keeps switching once full: the budget's filling forces a fit, and the next one
    comes K switches after it, not at the next multiple of K."""
    every = 4
    schedule = Schedule(update_every=0.1, sample_every=0.05, refit_every=every)
    learner = GPLearner(budget=11, data=Window, fit=FitOptions(iters=2, warm_iters=1), seed=0,
                        schedule=schedule).bind(2, 1, 2)  # fmt: skip
    fitted, full = _fits_at_switches(learner, gen)
    filled = full.index(True)
    assert filled % every != 0  # the forced fit is off the K-grid
    want = [k in (0, 4) or k == filled or (k > filled and (k - filled) % every == 0)
            for k in range(len(fitted))]  # fmt: skip
    assert len(fitted) > filled + every and fitted == want, (fitted, want)


@pytest.mark.parametrize(
    ("kw", "key"),
    [({"refit_every": 0}, "refit_every"), ({"refit_every": 2.5}, "refit_every"),
     ({"refit_every": True}, "refit_every"),
     ({"refit_every": 2, "refit_growth": 2.0}, "refit_every")],
)  # fmt: skip
def test_bad_refit_every_names_its_key(kw, key):
    with pytest.raises(ParameterError) as info:
        Schedule(**kw)
    assert info.value.param == key


@pytest.mark.parametrize(
    ("kind", "inducing", "growth"),
    [("exact", None, 2.0), ("sgpr", 8, 1.0), ("svgp", 8, 1.0), ("sgpr", 49, 1.0),
     ("sgpr", 50, 1.25), ("svgp", 50, 1.25), ("sgpr", 100, 1.25)],
)  # fmt: skip
def test_a_kind_refits_on_its_own_schedule_where_none_is_named(kind, inducing, growth, gen):
    """Schedule(refit_growth=None): the exact GP refits at data doublings, the sparse kinds at
    every switch below 50 inducing points and at 25% more data from 50 on
    (GPModel.refit_growth); the fits' data counts are those of that growth rule."""
    model = CLASSES[kind] if inducing is None else functools.partial(CLASSES[kind],
                                                                     inducing=inducing)  # fmt: skip
    schedule = Schedule(update_every=0.1, sample_every=0.05)
    fit = FitOptions(iters=2, warm_iters=1)
    budget = 40
    learner = GPLearner(model=model, budget=budget, fit=fit, seed=0, schedule=schedule)
    learner = learner.bind(2, 1, 2)
    assert learner.schedule.refit_growth is None
    assert learner.refit_growth == growth
    for t in _stream(learner, gen, seconds=5.0):
        learner.maybe_switch(t)
    at = learner.model.fit_at
    assert learner.switches >= 5
    assert (len(at) == learner.switches) is (growth == 1.0)
    want, fitted = [], 0  # the growth rule by hand: 2 new points a switch, up to the budget
    for m in range(2, budget + 1, 2):
        if fitted == 0 or m >= growth * fitted or m == budget:
            want.append(m)
            fitted = m
    assert at == want, (at, want)


@pytest.mark.parametrize("kind", list(CLASSES))
def test_every_kind_refits_at_data_doublings_not_at_every_switch(kind, gen):
    """Under refit_growth = 2, whatever the kind: the hyperparameters are fitted when the data
    doubled since the last fit (or the budget filled), and a switch between refits keeps them.
    There a sparse GP keeps its inducing points or takes those placed on the new data,
    whichever has the higher collapsed bound on it (re-placed where their count grew)."""
    n, B, d, budget = 2, 1, 2, 40
    model = CLASSES[kind] if kind == "exact" else functools.partial(CLASSES[kind], inducing=8)
    learner = GPLearner(
        model=model,
        budget=budget,
        schedule=Schedule(update_every=0.1, sample_every=0.05, refit_growth=2.0),
        fit=FitOptions(iters=3, warm_iters=2),
        seed=0,
    ).bind(n, B, d)
    kept = chose_old = chose_new = 0
    for t in _stream(learner, gen):  # 10 s
        model = learner.model
        hypers = {name: p.detach().clone() for name, p in model.named_parameters()
                  if "inducing" not in name and "variational" not in name}  # fmt: skip
        fits = len(model.fit_times)
        before = None if kind == "exact" or not model.fit_times else model.inducing().detach()
        if learner.maybe_switch(t) and len(model.fit_times) == fits:
            kept += 1
            for name, p in model.named_parameters():
                if name in hypers:
                    assert torch.equal(p.detach(), hypers[name]), name
            if before is not None:
                tx, ty, _ = model.training_data()
                placed, got = initial_inducing(tx, 8), model.inducing().detach()
                if placed.shape != before.shape:
                    torch.testing.assert_close(got, placed, rtol=0, atol=0)
                    continue
                noise = model.likelihood.noise
                with torch.no_grad():
                    bounds = [collapsed_bound(model.covar_module, noise, z, tx, ty, None, None)
                              for z in (before, placed)]  # fmt: skip
                kept_old = bounds[0] > bounds[1]
                want = torch.where(kept_old[..., None, None], before, placed)
                torch.testing.assert_close(got, want, rtol=0, atol=0)
                chose_old += int(kept_old.sum())
                chose_new += int((~kept_old).sum())
    at = learner.model.fit_at
    assert kept >= 3 and learner.switches == kept + len(at)
    assert len(at) >= 3 and at[-1] == budget
    for a, b in zip(at[:-1], at[1:], strict=True):
        assert b >= 2 * a or b == budget, at
    if kind != "exact":  # both choices were made
        assert chose_old > 0 and chose_new > 0, (chose_old, chose_new)


def test_measurement_noise_is_seeded():
    """Same seed, same noisy targets; noise_std scales the added noise."""
    ys = []
    for seed in (7, 7, 8):
        learner = GPLearner(budget=50, model=functools.partial(Exact, noise_std=0.5),
                            seed=seed).bind(2, 1, 2)  # fmt: skip
        q, v = torch.zeros(1, 2, 2, dtype=DT), torch.ones(1, 2, 2, dtype=DT)  # (B, n, d)
        for k in range(50):
            learner.measure(0.05 * k, to_agent_major(q, v), torch.zeros(2, 1, 2, dtype=DT))
        ys.append(learner.data.Y.clone())
    torch.testing.assert_close(ys[0], ys[1], rtol=0, atol=0)
    assert not torch.equal(ys[0], ys[2])
    assert abs(float(ys[0].std()) - 0.5) < 0.1
    assert bool((learner.data.X == 1.0).all())  # the velocity inputs, stored as given


def test_too_few_points_gives_prior_with_warning():
    learner = GPLearner().bind(3, 1, 2)
    x = torch.zeros(3, 1, 2, 2, dtype=DT)  # (n, B, 2, d)
    # before any fit: the prior, silently
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert torch.equal(learner.mean(x), torch.zeros(3, 1, 2, dtype=DT))
    with pytest.warns(RuntimeWarning, match="prior"):
        learner.fit_offline(torch.ones(3, 1, 1, 2, dtype=DT), torch.ones(3, 1, 1, 2, dtype=DT))
    assert not learner.model.has_posterior
    mean, std = learner.mean_std(x)
    assert mean.shape == std.shape == (3, 1, 2)
    assert torch.equal(mean, torch.zeros_like(mean)) and bool((std > 0).all())
    # the online loop does not switch with fewer than 2 points
    online = GPLearner(schedule=Schedule(update_every=0.1)).bind(3, 1, 2)
    online.measure(0.0, x, x[:, :, 0])
    assert not online.maybe_switch(5.0)


def test_fit_offline_stores_data_in_learner_dtype():
    """fit_offline keeps the learner's dtype (as the online data set does): float32 data on a
    float64 learner fit as their float64 values."""
    gen = torch.Generator().manual_seed(2)
    X = torch.randn(2, 1, 10, 2, generator=gen, dtype=torch.float32)
    Y = torch.sin(X)
    x = torch.zeros(2, 1, 2, 2, dtype=DT)
    ref = GPLearner(fit=FitOptions(iters=3)).bind(2, 1, 2)
    ref.fit_offline(X.double(), Y.double())
    learner = GPLearner(fit=FitOptions(iters=3)).bind(2, 1, 2)
    learner.fit_offline(X, Y)
    assert learner.data.X.dtype == learner.data.Y.dtype == DT
    assert learner.model.train_x.dtype == DT
    torch.testing.assert_close(learner.mean(x), ref.mean(x), rtol=0, atol=0)


@pytest.mark.parametrize("policy", ["first", "window", "variance"])
def test_fit_offline_data_are_final(policy):
    """After fit_offline the data are the given ones, whatever the policy: the summary names
    them ``given``, switching has stopped (a NaN row dropped included), and later samples are
    not stored."""
    data = {"first": None, "window": Window, "variance": functools.partial(Variance, warmup=0)}
    learner = GPLearner(budget=50, data=data[policy], fit=FitOptions(iters=2)).bind(2, 1, 2)
    gen = torch.Generator().manual_seed(4)
    X = torch.randn(2, 1, 8, 2, generator=gen, dtype=DT)
    Y = torch.sin(X)
    Y[0, 0, 3, 1] = float("nan")  # a sample dropped: the data set is not full
    with pytest.warns(RuntimeWarning, match="NaN"):
        learner.fit_offline(X, Y)
    info = learner.summary()
    assert (info["policy"], info["switching_stopped"], info["dropped"]) == ("given", True, 1)
    assert (info["model"], info["optimizer"]) == ("exact", "adam")
    assert (info["m"], info["switches"]) == (7, 1)
    v = torch.zeros(2, 1, 2, 2, dtype=DT)
    for k in range(4):  # an online step after the fit stores and switches nothing
        learner.measure(0.05 * k, v, torch.ones(2, 1, 2, dtype=DT))
        learner.maybe_switch(0.05 * k)
    info = learner.summary()
    assert (info["m"], info["switches"], info["switching_stopped"]) == (7, 1, True)


@pytest.mark.parametrize("kind", ["exact", "sgpr", "svgp"])
def test_learned_force_is_accurate(kind):
    """Online learning of f(v) = 300 sin(0.2 v): held-out RMSE below 5% of the amplitude."""
    gen = torch.Generator().manual_seed(5)
    n, B, d = 2, 1, 2
    model = CLASSES[kind] if kind == "exact" else functools.partial(CLASSES[kind], inducing=30)
    learner = GPLearner(budget=120, model=model, schedule=Schedule(update_every=2.0),
                        fit=FitOptions(iters=60), seed=1).bind(n, B, d)  # fmt: skip
    assert learner.noise_std == 1.0
    q = torch.zeros(n, B, d, dtype=DT)
    for k in range(130):
        v = 20.0 * torch.rand(n, B, d, generator=gen, dtype=DT) - 10.0
        learner.measure(0.05 * k, torch.stack((q, v), -2), 300.0 * torch.sin(0.2 * v))
        learner.maybe_switch(0.05 * k)
    learner.maybe_switch(100.0)
    assert learner.data.full
    vt = 16.0 * torch.rand(n, B, d, generator=gen, dtype=DT) - 8.0
    pred = learner.mean(torch.stack((q, vt), -2))
    assert pred.shape == (n, B, d)
    rmse = float((pred - 300.0 * torch.sin(0.2 * vt)).square().mean().sqrt())
    assert rmse < 15.0, rmse


@pytest.mark.parametrize(
    "model,data,param",
    [(functools.partial(Exact, inducing=5), None, "model.inducing"),
     (functools.partial(Exact, seed=3), None, "model.seed"),
     (functools.partial(SGPR, noise=1.0), None, "model.noise"),
     (Exact, functools.partial(Window, acquire_untill=2.0), "data.acquire_untill")],
)  # fmt: skip
def test_a_part_with_a_keyword_its_target_lacks_is_refused_naming_it(model, data, param):
    """A typo in a part's keywords must not pass silently: it is refused at bind, named."""
    learner = GPLearner(budget=4, model=model, data=data)
    with pytest.raises(ParameterError) as info:
        learner.bind(2, 1, 2)
    assert info.value.param == param


def test_fit_members_of_a_sparse_kind_name_the_fit_option():
    learner = GPLearner(model=SGPR, fit=FitOptions(members=1))
    with pytest.raises(ParameterError, match="exact GP only") as info:
        learner.bind(2, 3, 2)
    assert info.value.param == "fit.members"


def test_a_loaded_state_keeps_the_fit_record():
    """After load_state_dict, the next switch is not taken for a first fit."""
    gen = torch.Generator().manual_seed(0)
    learner = GPLearner(budget=10, fit=FitOptions(iters=3), offline=True).bind(2, 1, 2)
    X = torch.rand(2, 1, 10, 2, generator=gen, dtype=torch.float64)
    learner.fit_offline(X, torch.sin(X))
    fresh = Exact(batch_shape=(2, 1, 2)).double()
    fresh.load_state_dict(learner.model.state_dict())
    assert fresh.fit_times == learner.model.fit_times and fresh.fit_at == [10]


@pytest.mark.parametrize(
    "every,dt,steps",
    [(0.025, 1e-3, 25), (0.03, 0.01, 3), (0.025, 0.025, 1), (0.001, 0.05, 1), (0.025, 0.002, None)],
)
def test_the_sampling_period_is_whole_steps_or_refused(every, dt, steps):
    """0.03 / 0.01 is 2.9999999999999996 in floating point: 3 steps; 0.025 s at dt = 0.002
    is 12.5 steps, which the loop rounded to 12 (0.024 s): refused, naming both neighbours."""
    from flockgp.gp.learner import sample_steps

    if steps is None:
        with pytest.raises(ParameterError) as exc:
            sample_steps(every, dt)
        assert exc.value.param == "sample_every" and "0.024, 0.026" in exc.value.why
    else:
        assert sample_steps(every, dt) == steps


def test_the_last_switch_refits_where_growth_would_not():
    """window, budget 4, sampling and switches every 25 ms until acquire_until = 0.2 s: fits
    at the first switch (m = 2), on the full budget (0.075 s), at the doubling of new data
    (0.175 s), and at 0.2 s, the last switch, with one new sample only: there the data change
    no more (Assumption 2), so the posterior they keep is of fitted hyperparameters."""
    learner = GPLearner(
        budget=4,
        model=functools.partial(Exact, noise_std=0.3),
        data=functools.partial(Window, acquire_until=0.2),
        schedule=Schedule(sample_every=0.025, update_every=0.025, first_update=0.025),
        fit=FitOptions(iters=3, warm_iters=2),
        seed=0,
    ).bind(1, 1, 1)
    gen = torch.Generator().manual_seed(0)
    fitted_at = []
    for k in range(12):
        t = round(0.025 * k, 9)
        v = torch.rand(1, 1, 1, generator=gen, dtype=DT)
        learner.measure(t, torch.stack((torch.zeros_like(v), v), -2), torch.sin(3 * v))
        fits = len(learner.model.fit_times) if learner.model is not None else 0
        if learner.maybe_switch(t) and len(learner.model.fit_times) > fits:
            fitted_at.append(t)
    assert fitted_at == [0.025, 0.075, 0.175, 0.2]
    assert learner.switch_times[-1] == 0.2 and learner.switching_stopped


def test_the_normalization_is_that_of_the_last_fit_between_refits():
    """A switch that does not refit keeps the normalization of the last fit (its
    hyperparameters are in those units): x_loc, y_loc and y_scale stay as they were, and are
    numpy's mean and std of the data that fit saw, not of the grown data set."""
    X = torch.linspace(-1.0, 1.0, 6, dtype=DT).view(1, 1, 6, 1)
    Y = 3.0 + torch.sin(4.0 * X)
    model = Exact(batch_shape=(1, 1, 1), noise_std=0.1, fit=FitOptions(iters=2)).double()
    model.condition(X[..., :4, :], Y[..., :4, :], refit=True)
    tf = model.transform
    first = [t.detach().clone() for t in (tf.x.loc, tf.y.loc, tf.y.scale)]
    model.condition(X, Y, refit=False)  # a switch with 2 more points, no refit
    after = [t.detach().clone() for t in (tf.x.loc, tf.y.loc, tf.y.scale)]
    for a, b in zip(first, after, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    y4 = Y[0, 0, :4, 0].numpy()
    assert float(tf.y.loc.reshape(-1)[0]) == pytest.approx(y4.mean(), rel=1e-12)
    assert abs(float(tf.y.loc.reshape(-1)[0]) - Y[0, 0, :, 0].numpy().mean()) > 1e-3


@pytest.mark.parametrize("policy", ["first", "window"])
def test_switching_stops_once_the_last_data_are_switched_in(policy):
    """The budget full (first) or acquire_until passed (window), the last samples not yet in
    the posterior: a switch is still due (Assumption 2's last one), so switching has not
    stopped; after it, it has."""
    data = None if policy == "first" else functools.partial(Window, acquire_until=0.05)
    learner = GPLearner(
        budget=3,
        model=functools.partial(Exact, noise_std=0.3),
        **({} if data is None else {"data": data}),
        schedule=Schedule(sample_every=0.025, update_every=0.05, first_update=0.025),
        fit=FitOptions(iters=2, warm_iters=1),
    ).bind(1, 1, 1)
    gen = torch.Generator().manual_seed(1)
    for k in range(3):  # samples at 0, 0.025, 0.05: full, and acquire_until reached
        t = round(0.025 * k, 9)
        v = torch.rand(1, 1, 1, generator=gen, dtype=DT)
        learner.measure(t, torch.stack((torch.zeros_like(v), v), -2), torch.sin(3 * v))
        if k == 1:
            assert learner.maybe_switch(t)  # the first switch, at 0.025 s: 2 points
    learner.measure(0.075, torch.zeros(1, 1, 2, 1, dtype=DT), torch.zeros(1, 1, 1, dtype=DT))
    assert not learner.switching_stopped  # the third sample is not switched in yet
    assert learner.maybe_switch(0.075)
    assert learner.switching_stopped and learner.switch_times == [0.025, 0.075]


def _on_grid(times, first, every):
    """Whether each time is first + k every for a whole k."""
    k = (np.asarray(times) - first) / every
    return np.abs(k - np.round(k)) < 1e-6


def test_a_due_switch_without_new_data_waits_for_the_grid():
    """Samples every 25 ms, switches every 50 ms: the samples at 75 and 100 ms are dropped
    (NaN), so the switch due at 100 ms finds nothing new. The sample at 125 ms does not switch
    off the grid: the next switch is at 150 ms."""
    learner = GPLearner(
        budget=40,
        schedule=Schedule(sample_every=0.025, update_every=0.05, first_update=0.05),
        fit=FitOptions(iters=2, warm_iters=1),
    ).bind(1, 1, 1)
    gen = torch.Generator().manual_seed(3)
    switched = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the dropped samples' warning
        for k in range(9):
            t = round(0.025 * k, 9)
            v = torch.rand(1, 1, 1, generator=gen, dtype=DT)
            y = torch.full_like(v, float("nan")) if k in (3, 4) else torch.sin(3 * v)
            learner.measure(t, torch.stack((torch.zeros_like(v), v), -2), y)
            switched[t] = learner.maybe_switch(t)
    assert learner.data.dropped == 2
    assert [t for t, s in switched.items() if s] == [0.05, 0.15, 0.2]
    assert learner.switch_times == [0.05, 0.15, 0.2]


@pytest.mark.parametrize("threshold", [0.5, 2.0])
def test_variance_switches_only_on_the_update_grid(threshold, gen):
    """Event-triggered data store at some samples only; every switch is on the update_every
    grid and at least update_every after the one before."""
    learner = GPLearner(
        budget=15,
        model=functools.partial(Exact, noise_std=0.1),
        data=functools.partial(Variance, threshold=threshold, warmup=2),
        schedule=Schedule(sample_every=0.025, update_every=0.05, first_update=0.05),
        fit=FitOptions(iters=2, warm_iters=1),
    ).bind(2, 1, 1)
    for t in _stream(learner, gen, seconds=3.0, every=0.025):
        learner.maybe_switch(round(t, 9))
    times = np.asarray(learner.switch_times)
    assert len(times) >= 3 and len(learner.sample_times) > len(times)
    assert np.all(_on_grid(times, 0.05, 0.05)), times
    assert np.all(np.diff(times) >= 0.05 - 1e-9)


def test_ragged_data_refit_when_the_widest_data_set_doubled():
    """variance: agent 1's data set doubles (2 -> 4 points) while agent 2's stores nothing
    (its std below the threshold): the exact GP's growth rule reads the widest data set, so
    the switch refits (the narrowest, unchanged, would not)."""
    learner = GPLearner(
        budget=8,
        model=functools.partial(Exact, noise_std=0.3),
        data=functools.partial(Variance, threshold=1.0, warmup=0),
        schedule=Schedule(sample_every=0.025, update_every=0.025, first_update=0.025),
        fit=FitOptions(iters=2, warm_iters=1),
    ).bind(2, 1, 1)
    gen = torch.Generator().manual_seed(2)

    def state():
        v = torch.rand(2, 1, 1, generator=gen, dtype=DT)
        return torch.stack((torch.zeros_like(v), v), -2), torch.sin(3 * v)

    for k in range(2):  # no posterior yet: stored everywhere; the first fit at 2 points
        learner.measure(0.025 * k, *state())
    assert learner.maybe_switch(0.025) and len(learner.model.fit_times) == 1
    std = torch.tensor([[5.0], [0.1]], dtype=DT)  # agent 1 above the threshold, agent 2 not
    for k in (2, 3):
        x, y = state()
        assert learner.data.add(learner.model.features(x), y, t=0.025 * k, std=std)
    assert learner.data.count.tolist() == [[4], [2]]
    assert learner.maybe_switch(0.075)
    assert len(learner.model.fit_times) == 2  # refitted: 2 + 2 new >= 2 x 2
