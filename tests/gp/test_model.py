"""The GP kinds as gpytorch modules (flockgp/gp/model.py): module identity, state_dict round
trips, ``.to``, ``select``, the differentiable posterior against the frozen one, ragged data
against the compacted data, and fits and posteriors in chunks of agents (FIT_CHUNK_BYTES)."""

from __future__ import annotations

import gpytorch
import pytest
import torch

import flockgp.gp.model as gp_model
from flockgp.errors import ParameterError
from flockgp.gp import SGPR, SVGP, Exact, FitOptions, GPModel, make_model

from .gp_cases import (
    KERNELS,
    KINDS,
    RAGGED_SHAPE,
    gp_kind,
    perturb_hyperparameters,
    ragged_mask,
    sparse,
    with_junk,
)

DT = torch.float64
CLASSES = {"exact": Exact, "sgpr": SGPR, "svgp": SVGP}


#: valid points of the ``data`` fixture's (B, n) = (2, 3) data sets of 25: full, ragged, and
#: below the inducing count 8 of the sparse kinds here (3, 2 and 7)
DATA_COUNTS = [[25, 12, 3], [2, 7, 19]]


def _data_case(data, gen, masked):
    X, Y = data["X"], data["Y"]
    if not masked:
        return X, Y, None
    mask = ragged_mask(data["shape"][:2], X.shape[-2], DATA_COUNTS)
    return (*with_junk(X, Y, mask, gen), mask)


def _fitted(kind, data, gen, masked, kernel="rbf"):
    """A kind conditioned on the ``data`` fixture with a (short) fit; its data and mask."""
    gpm = gp_kind(kind, KERNELS[kernel], data["shape"], inducing=8, noise_std=0.5,
                  fit=FitOptions(iters=6, warm_iters=3))  # fmt: skip
    X, Y, mask = _data_case(data, gen, masked)
    gpm.condition(X, Y, mask=mask)
    assert len(gpm.fit_times) == 1
    return gpm, X, Y, mask


def _points(data, gen, S=5):
    """S raw test inputs per (agent, member): (a, b, S, p)."""
    a, b, _ = data["shape"]
    return 3.0 * torch.rand(a, b, S, data["p"], generator=gen, dtype=DT) - 1.0


def _frozen_at(frozen, p):
    """The frozen posterior's mean and std at each of the S points p (a, b, S, p): (a, b, d, S)."""
    out = [frozen.mean_std(p[..., s, :]) for s in range(p.shape[-2])]
    return torch.stack([m for m, _ in out], -1), torch.stack([s for _, s in out], -1)


# ------------------------------------------------------------------ module identity
@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_is_a_torch_module_and_a_gpytorch_gp(kind):
    gpm = make_model(kind, batch_shape=(3, 2, 2), **sparse(kind, 5))
    assert isinstance(gpm, torch.nn.Module)
    assert isinstance(gpm, gpytorch.models.GP)
    assert isinstance(gpm, GPModel) and type(gpm) is CLASSES[kind] and gpm.kind.value == kind
    assert isinstance(CLASSES[kind](batch_shape=(3, 2, 2)), gpytorch.models.GP)
    children = {name for name, _ in gpm.named_children()}
    assert {"covar_module", "likelihood", "mean_module", "transform"} <= children
    assert gpm.batch_shape == (3, 2, 2) and gpm.input_dim == 2 and gpm.m == 0
    assert not gpm.has_posterior and (gpm.inducing() is None) == (kind == "exact")
    assert gpm.dtype == torch.float32  # as every torch module
    assert gpm.double() is gpm and gpm.dtype == torch.float64
    tensors = [*gpm.parameters(), *gpm.buffers()]
    assert all(t.dtype == DT for t in tensors if t.is_floating_point())


# ------------------------------------------------------------------ state_dict
def _assert_same_model(got: GPModel, want: GPModel, xt, p):
    """The state, the frozen and the differentiable posterior, the hyperparameters, counts and
    LOO variances of two models agree exactly."""
    exact = {"rtol": 0, "atol": 0}
    a, b = got.state_dict(), want.state_dict()
    assert a.keys() == b.keys()
    for key, value in b.items():
        torch.testing.assert_close(a[key], value, **exact, msg=key)
    assert got.m == want.m and (got.train_mask is None) == (want.train_mask is None)
    for x, y in zip(got.frozen.mean_std(xt), want.frozen.mean_std(xt), strict=True):
        torch.testing.assert_close(x, y, **exact)
    torch.testing.assert_close(got.frozen.mean(xt), want.frozen.mean(xt), **exact)
    post, ref = got.posterior(p), want.posterior(p)
    torch.testing.assert_close(post.mean, ref.mean, **exact)
    torch.testing.assert_close(post.variance, ref.variance, **exact)
    h_got, h_want = got.hyperparameters(), want.hyperparameters()
    assert h_got.keys() == h_want.keys()
    for key, value in h_want.items():
        torch.testing.assert_close(h_got[key], value, **exact, msg=key)
    torch.testing.assert_close(got.count, want.count, **exact)
    torch.testing.assert_close(got.noise, want.noise, **exact)
    torch.testing.assert_close(got.loo_variance(), want.loo_variance(), **exact)


@pytest.mark.parametrize("masked", [False, True], ids=["full", "masked"])
@pytest.mark.parametrize("kind", KINDS)
def test_state_dict_round_trip_restores_the_model(kind, masked, data, gen, tmp_path):
    """Conditioned with a fit, saved, and loaded into a fresh model of data width 0 (directly
    and through torch.save / torch.load(weights_only=True)), and into a model that holds other
    data (another width and inducing count, the mask the other way): the same model."""
    gpm, X, Y, mask = _fitted(kind, data, gen, masked)
    assert (gpm.train_mask is None) == (not masked)
    xt, p = data["Xt"], _points(data, gen)
    state = gpm.state_dict()
    path = tmp_path / "gp.pt"
    torch.save(state, path)
    loaded = torch.load(path, weights_only=True)

    def blank():
        return gp_kind(kind, KERNELS["rbf"], data["shape"], inducing=8, noise_std=0.5,
                       fit=FitOptions(iters=6, warm_iters=3))  # fmt: skip

    for source in (state, loaded):
        fresh = blank()
        assert fresh.m == 0 and not fresh.has_posterior
        fresh.load_state_dict(source)
        assert fresh.m == X.shape[-2] and fresh.has_posterior
        _assert_same_model(fresh, gpm, xt, p)
    other = blank()  # 6 points (sparse kinds: 6 inducing points, not 8), masked the other way
    mask6 = None if masked else ragged_mask(data["shape"][:2], 6, [[6, 4, 2], [3, 6, 5]])
    other.condition(X[..., :6, :], Y[..., :6, :], mask=mask6)
    assert (other.train_mask is None) == masked and other.m == 6
    other.load_state_dict(loaded)
    _assert_same_model(other, gpm, xt, p)


# ------------------------------------------------------------------ posterior vs frozen
@pytest.mark.parametrize("masked", [False, True], ids=["full", "masked"])
@pytest.mark.parametrize("name", list(KERNELS))
@pytest.mark.parametrize("kind", KINDS)
def test_posterior_equals_the_frozen_posterior(kind, name, masked, data, gen):
    """``posterior(p)`` (gpytorch kernel, differentiable) and the frozen cache of the loop agree
    to 1e-10 at random points, for the prior and for fixed random hyperparameters on the data;
    masked: ragged data, with fewer valid points than inducing points in some GPs."""
    shape = data["shape"]
    gpm = gp_kind(kind, KERNELS[name], shape, inducing=8)
    perturb_hyperparameters(gpm.covar_module, gen)
    gpm.likelihood.noise = 0.02 + 0.05 * torch.rand(*shape, 1, generator=gen, dtype=DT)
    p = _points(data, gen)
    for stage in ("prior", "data"):
        if stage == "data":
            X, Y, mask = _data_case(data, gen, masked)
            gpm.set_train_data(X, Y, mask)
            assert gpm.has_posterior and (gpm.train_mask is None) == (not masked)
            if masked and kind != "exact":
                valid = gpm.inducing_valid.sum(-1)  # min(8, count) valid inducing points
                torch.testing.assert_close(valid, gpm.count.clamp_max(8).to(DT), rtol=0, atol=0)
                assert bool((gpm.count < 8).any())
        post = gpm.posterior(p)
        assert isinstance(post, gpytorch.distributions.MultivariateNormal)
        assert post.mean.shape == post.variance.shape == (*shape, p.shape[-2])
        mean, std = _frozen_at(gpm.frozen, p)
        scale = float(mean.abs().max()) + 1.0
        torch.testing.assert_close(post.mean, mean, rtol=1e-10, atol=1e-10 * scale, msg=stage)
        var_scale = float(std.square().max())
        torch.testing.assert_close(
            post.variance, std.square(), rtol=1e-10, atol=1e-10 * var_scale, msg=stage
        )
        torch.testing.assert_close(post.stddev, std, rtol=1e-8, atol=1e-10 * scale, msg=stage)


@pytest.mark.parametrize("kind", KINDS)
def test_posterior_is_differentiable_in_its_inputs(kind, data, gen):
    """The slow path's mean and variance have the finite-difference gradients in p."""
    gpm, *_ = _fitted(kind, data, gen, masked=True)
    p = _points(data, gen, S=2).requires_grad_(True)

    def f(p):
        post = gpm.posterior(p)
        return post.mean, post.variance

    assert torch.autograd.gradcheck(f, (p,), eps=1e-6, atol=1e-5, rtol=1e-4)


# ------------------------------------------------------------------ .to
@pytest.mark.parametrize("kind", KINDS)
def test_to_moves_the_model_and_rebuilds_the_frozen_posterior(kind, data, gen):
    gpm, *_ = _fitted(kind, data, gen, masked=kind == "sgpr")
    xt, p = data["Xt"], _points(data, gen)
    frozen64 = gpm.frozen
    m64, s64 = frozen64.mean_std(xt)
    post64 = gpm.posterior(p)
    scale, s_scale = float(m64.abs().max()), float(s64.max())

    def frozen_dtype(frozen):
        tensors = [frozen.mean_weights, frozen.factor, frozen.y_loc, frozen.y_var]
        tensors += [t for t in (frozen.posterior_root, frozen.mask) if t is not None]
        return {t.dtype for t in tensors}

    assert frozen_dtype(frozen64) == {DT}
    for dtype, tol in ((torch.float32, 2e-4), (DT, 2e-4)):
        assert gpm.to(dtype) is gpm and gpm.dtype == dtype
        tensors = [*gpm.parameters(), *gpm.buffers()]
        assert {t.dtype for t in tensors if t.is_floating_point()} == {dtype}
        frozen = gpm.frozen
        assert frozen is not frozen64 and frozen_dtype(frozen) == {dtype}
        mean, std = frozen.mean_std(xt.to(dtype))
        assert mean.dtype == std.dtype == dtype
        torch.testing.assert_close(mean.double(), m64, rtol=tol, atol=tol * scale)
        torch.testing.assert_close(std.double(), s64, rtol=10 * tol, atol=10 * tol * s_scale)
        torch.testing.assert_close(frozen.mean(xt.to(dtype)), mean, rtol=1e-5, atol=1e-5 * scale)
        post = gpm.posterior(p.to(dtype))
        assert post.mean.dtype == dtype
        torch.testing.assert_close(post.mean.double(), post64.mean, rtol=tol, atol=tol * scale)
        frozen64 = frozen


@pytest.mark.parametrize("kind", KINDS)
def test_to_float32_keeps_the_variance_at_the_training_inputs(kind, data, gen):
    """At the training inputs, where the variance is small, the float32 model's std is the
    float64 one's to float32 precision: the posterior's factors and the variance's diagonal
    (SVGP's jitter, pinned when the strategy is made) stay one posterior."""
    gpm, X, *_ = _fitted(kind, data, gen, masked=False)
    x = X[..., 0, :]
    _, s64 = gpm.frozen.mean_std(x)
    gpm.to(torch.float32)
    _, s32 = gpm.frozen.mean_std(x.float())
    torch.testing.assert_close(s32.double(), s64, rtol=2e-3, atol=1e-6 * float(s64.max()))
    slow = gpm.posterior(x.float().unsqueeze(-2)).variance.squeeze(-1).sqrt()
    torch.testing.assert_close(slow, s32, rtol=1e-3, atol=1e-6 * float(s64.max()))


@pytest.mark.parametrize(
    "change,name",
    [({"batch_shape": (3, 2, 2)}, "train_x"), ({"inputs": "state"}, "train_x")],
    ids=["other-batch", "other-inputs"],
)
@pytest.mark.parametrize("kind", KINDS)
def test_a_state_of_another_batch_or_input_width_is_refused(kind, change, name, data, gen):
    """Only the width-dependent entries take the state's shape: a state of another (n, B, d)
    or input width p is refused, by name, not loaded into a model it does not fit."""
    gpm, *_ = _fitted(kind, data, gen, masked=False)
    other = {"batch_shape": data["shape"], **change}
    shape = other.pop("batch_shape")
    fresh = gp_kind(kind, KERNELS["rbf"], shape, inducing=8, **other)
    with pytest.raises((ParameterError, RuntimeError)) as info:
        fresh.load_state_dict(gpm.state_dict())
    if isinstance(info.value, ParameterError):
        assert info.value.param == "state" and info.value.value == name
    else:  # the load's own size check, on an entry of fixed shape
        assert "size mismatch" in str(info.value)


def test_a_state_loads_in_the_models_dtype(data, gen):
    gpm, *_ = _fitted("exact", data, gen, masked=False)
    state = {k: v.float() if isinstance(v, torch.Tensor) and v.is_floating_point() else v
             for k, v in gpm.state_dict().items()}  # fmt: skip
    fresh = gp_kind("exact", KERNELS["rbf"], data["shape"])
    fresh.load_state_dict(state)
    floats = [t for t in (*fresh.parameters(), *fresh.buffers()) if t.is_floating_point()]
    assert fresh.dtype == DT and {t.dtype for t in floats} == {DT}


@pytest.mark.parametrize("kind", KINDS)
def test_fewer_than_two_points_after_a_fit_leave_the_prior(kind, data, gen):
    """condition() on fewer than 2 points is the prior: no data, the identity normalization,
    and the slow and frozen posteriors agree on it."""
    gpm, X, Y, _ = _fitted(kind, data, gen, masked=False)
    with pytest.warns(RuntimeWarning, match="using the prior"):
        gpm.condition(X[..., :1, :], Y[..., :1, :])
    assert gpm.m == 0 and not gpm.has_posterior
    p = _points(data, gen)
    post = gpm.posterior(p)
    mean, std = _frozen_at(gpm.frozen, p)
    torch.testing.assert_close(post.mean, mean, rtol=0, atol=0)
    torch.testing.assert_close(post.variance.sqrt(), std, rtol=1e-12, atol=0)
    assert float(mean.abs().max()) == 0.0


# ------------------------------------------------------------------ select
@pytest.mark.parametrize("masked", [False, True], ids=["full", "masked"])
@pytest.mark.parametrize("kind", KINDS)
def test_select_equals_the_whole_model_on_its_gps(kind, masked, data, gen):
    """select(agents, members), by slices and index tensors: a model of the same kind whose
    predictions, posterior, hyperparameters and LOO variances are the whole model's on those
    GPs; every GP is the model itself."""
    gpm, X, _, _ = _fitted(kind, data, gen, masked)
    assert gpm.select() is gpm
    xt, p = data["Xt"], _points(data, gen)
    mean, std = gpm.frozen.mean_std(xt)
    post = gpm.posterior(p)
    hyper, loo = gpm.hyperparameters(), gpm.loo_variance()
    state, lead = gpm.state_dict(), tuple(gpm.batch_shape[:2])
    cases = [
        (slice(1, 2), slice(None)),
        (slice(None), slice(1, 3)),
        (slice(0, 2), torch.tensor([2, 0])),
        (torch.tensor([1, 0]), torch.tensor([2, 0])),
        (torch.tensor([1]), slice(0, 3, 2)),
    ]
    for agents, members in cases:

        def pick(t, agents=agents, members=members):
            return t[agents][:, members]

        sub = gpm.select(agents=agents, members=members)
        assert type(sub) is type(gpm) and sub is not gpm
        assert sub.batch_shape == (*pick(X).shape[:2], gpm.batch_shape[2])
        assert (sub.train_mask is None) == (gpm.train_mask is None)
        tol = {"rtol": 1e-12, "atol": 1e-12 * float(mean.abs().max())}
        got_mean, got_std = sub.frozen.mean_std(pick(xt))
        torch.testing.assert_close(got_mean, pick(mean), **tol)
        torch.testing.assert_close(got_std, pick(std), **tol)
        sub_post = sub.posterior(pick(p))
        torch.testing.assert_close(sub_post.mean, pick(post.mean), **tol)
        torch.testing.assert_close(sub_post.variance, pick(post.variance), **tol)
        sub_state = sub.state_dict()
        assert sub_state.keys() == state.keys()
        for key, value in state.items():  # the batched state, sliced; the rest as it is
            if not isinstance(value, torch.Tensor):  # the fit record (extra state)
                assert sub_state[key] == value, key
                continue
            want = pick(value) if value.dim() >= 2 and value.shape[:2] == lead else value
            torch.testing.assert_close(sub_state[key], want, rtol=0, atol=0, msg=key)
        sub_hyper = sub.hyperparameters()  # the same, up to the last bit of vectorized math
        assert sub_hyper.keys() == hyper.keys()
        for key, value in hyper.items():
            torch.testing.assert_close(sub_hyper[key], pick(value), rtol=1e-14, atol=0, msg=key)
        torch.testing.assert_close(sub.count, pick(gpm.count), rtol=0, atol=0)
        torch.testing.assert_close(sub.loo_variance(), pick(loo), rtol=1e-10, atol=1e-12)


# ------------------------------------------------------------------ ragged data
N, B, D = RAGGED_SHAPE


def _masked_model(kind, kernel, shape, inducing=5):
    return gp_kind(kind, KERNELS[kernel], shape, inducing=inducing, noise_std=0.5,
                   fit=FitOptions(iters=3))  # fmt: skip


def _no_fit(gpm):
    """Condition without moving the hyperparameters (the fit is what is compared otherwise)."""
    gpm._fit = lambda tx, ty, iters: None
    return gpm


def _slice_params(src, dst, i, b):
    """Give the (1, 1, d) model dst the kernel and noise of GP batch entry (i, b) of src."""
    with torch.no_grad():
        for mine, theirs in ((dst.covar_module, src.covar_module),
                             (dst.likelihood, src.likelihood)):  # fmt: skip
            for a, c in zip(mine.parameters(), theirs.parameters(), strict=True):
                a.copy_(c[i : i + 1, b : b + 1])


@pytest.mark.parametrize("kernel", ["rbf", "matern32", "sum"])
@pytest.mark.parametrize("kind", KINDS)
def test_masked_gp_equals_the_gp_on_the_valid_points(kind, kernel, ragged, gen):
    """Every kind with a validity mask equals the same kind on the compacted data (the valid
    points alone) of each (agent, member) data set: normalization, posterior mean and std, the
    objective's value and its gradient."""
    X, Y, mask, count, Xt = ragged
    assert gpytorch.settings.sgpr_diagonal_correction.on()  # SGPR's default, used here
    gpm = _no_fit(_masked_model(kind, kernel, (N, B, D)))
    perturb_hyperparameters(gpm.covar_module, gen, scale=0.3)
    gpm.condition(X, Y, refit=True, mask=mask)
    assert gpm.train_mask is not None and gpm.training_data()[2] is not None
    mean, std = gpm.frozen.mean_std(Xt)
    gpm.train()
    params = gpm.trainable()
    with torch.enable_grad():
        # every GP's own objective: the loss is their sum, so its gradient is each GP's own
        tx, ty, _ = gpm.training_data()
        loss = gpm.objective(tx, ty).sum()
        grads = torch.autograd.grad(loss, params)
    total = 0.0
    for i in range(N):
        for b in range(B):
            c = int(count[i, b])
            ref = _no_fit(_masked_model(kind, kernel, (1, 1, D)))
            _slice_params(gpm, ref, i, b)
            Xc, Yc = X[i : i + 1, b : b + 1, :c], Y[i : i + 1, b : b + 1, :c]
            ref.condition(Xc, Yc, refit=True)
            assert ref.train_mask is None and ref.training_data()[2] is None
            torch.testing.assert_close(gpm.transform.x.loc[i, b], ref.transform.x.loc[0, 0])
            torch.testing.assert_close(gpm.transform.y.scale[i, b], ref.transform.y.scale[0, 0])
            torch.testing.assert_close(gpm.count[i, b], ref.count[0, 0], rtol=0, atol=0)
            m_ref, s_ref = ref.frozen.mean_std(Xt[i : i + 1, b : b + 1])
            torch.testing.assert_close(mean[i, b], m_ref[0, 0], rtol=1e-9, atol=1e-9)
            torch.testing.assert_close(std[i, b], s_ref[0, 0], rtol=1e-9, atol=1e-9)
            ref.train()
            ref_params = ref.trainable()
            with torch.enable_grad():
                rtx, rty, _ = ref.training_data()
                ref_loss = ref.objective(rtx, rty).sum()
                ref_grads = torch.autograd.grad(ref_loss, ref_params)
            total += float(ref_loss.detach())
            for g, r, p in zip(grads, ref_grads, params, strict=True):
                g = g[i, b]
                if g.shape != r[0, 0].shape:  # inducing points: the valid ones, then zeros
                    k = r.shape[-2]
                    torch.testing.assert_close(g[..., k:, :], torch.zeros_like(g[..., k:, :]))
                    g = g[..., :k, :]
                    assert p.shape[-2] >= k
                torch.testing.assert_close(g, r[0, 0], rtol=1e-9, atol=1e-11)
    torch.testing.assert_close(float(loss.detach()), total, rtol=1e-11, atol=1e-11)


# ------------------------------------------------------------------ chunks of agents
# The GPs are independent and both optimizers move each GP as if it were fitted alone, so
# chunk-by-chunk fits, warm starts included, give the hyperparameters, inducing points, q(u)
# and posterior of one joint fit.
CN, CB, CD, CP = 5, 2, 2, 2
CM = 6  # inducing points


def _chunk_model(kind, optimizer="adam"):
    return gp_kind(kind, KERNELS["rbf"], (CN, CB, CD), inducing=CM, noise_std=0.5,
                   fit=FitOptions(optimizer, iters=12, warm_iters=6))  # fmt: skip


def _chunk_data(gen, m, masked, least=CM + 1):
    """Raw data (CN, CB, m, .) and, ``masked``, a validity mask of at least ``least`` valid
    points per data set (the first full)."""
    X = 3.0 * torch.rand(CN, CB, m, CP, generator=gen, dtype=DT) - 1.0
    Y = 20.0 * torch.sin(2.0 * X.sum(-1, keepdim=True) + torch.arange(CD, dtype=DT)) + 3.0
    Y = Y + 0.3 * torch.randn(CN, CB, m, CD, generator=gen, dtype=DT)
    if not masked:
        return X, Y, None
    count = torch.randint(least, m + 1, (CN, CB), generator=gen)
    count[0, 0], count[1, 1] = m, least
    return X, Y, torch.arange(m) < count.unsqueeze(-1)


def _chunked(gpm, monkeypatch, m, chunked):
    """Chunks of 2, 2 and 1 agents at m points, or one chunk."""
    per_agent = gpm.fit_bytes(m)
    monkeypatch.setattr(gp_model, "FIT_CHUNK_BYTES", (2 if chunked else CN) * per_agent)
    want = [(0, 2), (2, 4), (4, 5)] if chunked else [(0, 5)]
    assert [(c.start, c.stop) for c in gpm.chunks(m)] == want


def _state(gpm):
    """Every tensor the model holds: data, hyperparameters, normalization and posterior (the
    fit record, whose times differ between runs, left out)."""
    return {k: v.detach().clone() for k, v in gpm.state_dict().items() if k != "_extra_state"}


@pytest.mark.parametrize("masked", [False, True], ids=["full", "masked"])
@pytest.mark.parametrize(
    ("kind", "optimizer"),
    [("exact", "adam"), ("sgpr", "adam"), ("svgp", "adam"), ("exact", "lbfgs"),
     ("sgpr", "lbfgs"), ("svgp", "lbfgs")],
)  # fmt: skip
def test_chunked_fits_equal_the_joint_fit(kind, optimizer, masked, gen, monkeypatch):
    """Two switches (a first fit and a warm-started refit on more data) of a 5-agent batch in
    chunks of 2, 2 and 1 agents against the same switches in one chunk: every parameter and
    buffer of the state and the posterior mean and std agree to 1e-10.

    Masked: every data set has more valid points than inducing points. With fewer, the valid
    inducing points sit on the data, a stationary point of the bound, where Adam's normalized
    step turns the last-bit differences of the batched kernels between batch layouts into
    1e-7 (the next test checks that case without a fit). L-BFGS's line search interpolates a
    cubic through the objective at two trial steps, whose difference turns those last-bit
    differences into up to 1e-9 in the sparse kinds' inducing points: 1e-8 there."""
    first, more = _chunk_data(gen, 9, masked), _chunk_data(gen, 14, masked)
    xt = 3.0 * torch.rand(CN, CB, CP, generator=gen, dtype=DT) - 1.0
    runs = {}
    for chunked in (False, True):
        gpm = _chunk_model(kind, optimizer)
        _chunked(gpm, monkeypatch, 14, chunked)
        states = []
        for X, Y, mask in (first, more):
            gpm.condition(X, Y, refit=True, mask=mask)
            states.append((_state(gpm), *gpm.frozen.mean_std(xt)))
        runs[chunked] = states
    assert len(runs[True]) == 2
    tol = 1e-8 if optimizer == "lbfgs" and kind != "exact" else 1e-10
    for (joint, m_j, s_j), (chunks, m_c, s_c) in zip(runs[False], runs[True], strict=True):
        assert joint.keys() == chunks.keys()
        for key, value in joint.items():
            torch.testing.assert_close(chunks[key], value, rtol=tol, atol=tol, msg=key)
        torch.testing.assert_close(m_c, m_j, rtol=tol, atol=tol)
        torch.testing.assert_close(s_c, s_j, rtol=tol, atol=tol)
    key = "likelihood.noise_covar.raw_noise"
    moved = runs[True][1][0][key] != runs[True][0][0][key]
    assert bool(moved.all())  # the refit moved every GP (from its warm start)


@pytest.mark.parametrize("kind", KINDS)
def test_chunked_posterior_equals_the_joint_one_with_few_valid_points(kind, gen, monkeypatch):
    """Ragged data with 2 to 14 valid points, fewer than the M = 6 inducing points in some
    data sets, at fixed hyperparameters: the posterior (and SVGP's q(u)) of the chunked
    switch equals that of the joint one to 1e-12."""
    X, Y, mask = _chunk_data(gen, 14, True, least=2)
    xt = 3.0 * torch.rand(CN, CB, CP, generator=gen, dtype=DT) - 1.0
    out = {}
    for chunked in (False, True):
        gpm = _chunk_model(kind)
        _chunked(gpm, monkeypatch, 14, chunked)
        gpm.set_train_data(X, Y, mask)  # the hyperparameters stay at their start
        out[chunked] = (_state(gpm), *gpm.frozen.mean_std(xt))
    for a, b in zip(out[False][1:], out[True][1:], strict=True):
        torch.testing.assert_close(b, a, rtol=1e-12, atol=1e-12)
    assert out[False][0].keys() == out[True][0].keys()
    for key, value in out[False][0].items():
        torch.testing.assert_close(out[True][0][key], value, rtol=1e-12, atol=1e-12, msg=key)


@pytest.mark.parametrize(("kind", "m"), [("exact", 200), ("sgpr", 40), ("svgp", 40)])
def test_chunks_cover_the_agents_within_the_budget(kind, m):
    """10,000 agents (30,000 GPs): contiguous chunks that cover every agent once, as many
    agents each as FIT_CHUNK_BYTES allow by the kind's estimate, and more than one."""
    gpm = gp_kind(kind, KERNELS["rbf"], (10_000, 1, 3), inducing=50)
    chunks = gpm.chunks(m)
    assert chunks[0].start == 0 and chunks[-1].stop == 10_000 and len(chunks) > 1
    assert all(a.stop == b.start for a, b in zip(chunks, chunks[1:], strict=False))
    per_agent = gpm.fit_bytes(m)
    assert all((c.stop - c.start) * per_agent <= gp_model.FIT_CHUNK_BYTES for c in chunks)
    assert (chunks[0].stop - chunks[0].start + 1) * per_agent > gp_model.FIT_CHUNK_BYTES


@pytest.mark.parametrize("masked", [False, True], ids=["full", "masked"])
@pytest.mark.parametrize("kind", KINDS)
def test_fit_bytes_bounds_the_tensors_autograd_keeps(kind, masked, gen):
    """The chunk size's estimate against the bytes of the tensors that one evaluation of the
    objective saves for the backward pass (counted by torch's saved-tensor hooks, each
    storage once): above them, by at most a factor of 4 (the peak adds the backward pass's
    own temporaries)."""
    m = 40
    gpm = gp_kind(kind, KERNELS["rbf"], (CN, CB, CD), inducing=30, noise_std=0.5)
    X, Y, mask = _chunk_data(gen, m, masked, least=31)
    gpm.set_train_data(X, Y, mask)
    gpm.train()
    tx, ty, w = gpm.training_data()
    assert (w is None) == (not masked)
    storages: dict[int, int] = {}

    def pack(t):
        storages[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    with torch.enable_grad(), torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        gpm.objective(tx, ty)
    saved = sum(storages.values()) / CN  # per agent
    assert saved <= gpm.fit_bytes(m) <= 4 * saved
