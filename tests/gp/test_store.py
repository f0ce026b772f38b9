"""A learned GP model saved and loaded back (flockgp/gp/store.py), and used as the prior f_hat
of another run (flockgp.priors.LearnedPrior)."""

from __future__ import annotations

import functools

import pytest
import torch

from flockgp.errors import ParameterError
from flockgp.gp import SGPR, SVGP, Exact, FitOptions, GPLearner, kernels
from flockgp.gp.store import FORMAT, kernel_factory, kernel_spec, load_model, save_model
from flockgp.priors import LearnedPrior, make_prior

DT = torch.float64
KINDS = {"exact": Exact, "sgpr": functools.partial(SGPR, inducing=5),
         "svgp": functools.partial(SVGP, inducing=5)}  # fmt: skip


def _learned(kind, kernel=kernels.rbf, n=3, batch=2, dim=2, masked=False):
    """A learner of ``kind`` fitted offline to seeded data of n agents, ``batch`` members."""
    gen = torch.Generator().manual_seed(7)
    model = functools.partial(KINDS[kind], kernel=kernel, noise_std=0.3)
    learner = GPLearner(budget=12, model=model, fit=FitOptions(iters=15), offline=True)
    learner.bind(n, batch, dim)
    X = 4.0 * torch.rand(n, batch, 12, dim, generator=gen, dtype=DT) - 2.0
    noise = 0.3 * torch.randn(X.shape, generator=gen, dtype=DT)
    Y = 5.0 * torch.sin(X + torch.arange(dim, dtype=DT)) + noise
    learner.fit_offline(X, Y)
    if masked:
        mask = torch.rand(n, batch, 12, generator=gen) > 0.3
        mask[..., :3] = True
        learner.model.condition(learner.data.X, learner.data.Y, refit=False, mask=mask)
    return learner


@pytest.mark.parametrize("masked", [False, True], ids=["full", "masked"])
@pytest.mark.parametrize("kind", list(KINDS))
def test_a_saved_model_loads_with_its_predictions(kind, masked, tmp_path):
    learner = _learned(kind, masked=masked)
    path = save_model(learner.model, tmp_path / "model.pt")
    loaded = load_model(path)
    assert type(loaded) is type(learner.model) and loaded.batch_shape == learner.model.batch_shape
    p = 3.0 * torch.rand(3, 2, 7, 2, generator=torch.Generator().manual_seed(1), dtype=DT)
    for a, b in ((learner.model, loaded),):
        torch.testing.assert_close(b.posterior(p).mean, a.posterior(p).mean, rtol=0, atol=0)
        torch.testing.assert_close(b.posterior(p).variance, a.posterior(p).variance, rtol=0, atol=0)
        for got, want in zip(b.frozen.mean_std(p[..., 0, :]), a.frozen.mean_std(p[..., 0, :]),
                             strict=True):  # fmt: skip
            torch.testing.assert_close(got, want, rtol=0, atol=0)
    assert loaded.fit_times == learner.model.fit_times
    for key, value in learner.model.hyperparameters().items():
        torch.testing.assert_close(loaded.hyperparameters()[key], value, rtol=0, atol=0, msg=key)


@pytest.mark.parametrize(
    "name,factory",
    [("rbf", kernels.rbf), ("matern32", functools.partial(kernels.matern, nu=1.5)),
     ("sum", functools.partial(kernels.sum_, kernels=[kernels.rbf, kernels.rq])),
     ("product", functools.partial(kernels.product, kernels=[kernels.rbf, kernels.matern]))],
)  # fmt: skip
def test_kernel_structure_round_trips(name, factory):
    built = factory(batch_shape=torch.Size([2]), ard_num_dims=3)
    spec = kernel_spec(built)
    again = kernel_factory(spec)(batch_shape=torch.Size([2]), ard_num_dims=3)
    assert kernel_spec(again) == spec
    assert [n for n, _ in again.named_parameters()] == [n for n, _ in built.named_parameters()]
    assert [p.shape for p in again.parameters()] == [p.shape for p in built.parameters()]


def test_kernels_the_format_cannot_hold_are_refused_at_saving(tmp_path):
    import gpytorch

    def periodic(batch_shape, ard_num_dims):
        return gpytorch.kernels.PeriodicKernel(batch_shape=batch_shape, ard_num_dims=ard_num_dims)

    learner = _learned("exact", kernel=periodic, n=1, batch=1)
    with pytest.raises(ParameterError, match="cannot be saved") as info:
        save_model(learner.model, tmp_path / "m.pt")
    assert info.value.param == "kernel" and not (tmp_path / "m.pt").exists()


def test_bad_files_are_refused_naming_the_path(tmp_path):
    with pytest.raises(ParameterError, match="no such file"):
        load_model(tmp_path / "none.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(ParameterError, match="unreadable"):
        load_model(tmp_path / "junk.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(ParameterError, match="not a saved GP model"):
        load_model(tmp_path / "other.pt")
    learner = _learned("exact", n=1, batch=1)
    path = save_model(learner.model, tmp_path / "m.pt")
    data = torch.load(path, weights_only=True)
    assert data["format"] == FORMAT
    data["state"]["covar_module.raw_outputscale"] += 1.0  # a tampered hyperparameter
    torch.save(data, tmp_path / "tampered.pt")
    with pytest.raises(ParameterError, match="does not reproduce") as info:
        load_model(tmp_path / "tampered.pt")
    assert info.value.param == "path"


@pytest.mark.parametrize("iters,warm", [(150_000, None), (100, 2**40)])
def test_a_model_saved_before_the_iteration_bound_loads(iters, warm, tmp_path):
    """A file whose fit options exceed MAX_ITERS (written before the bound) loads, with its
    predictions, and reads the counts as the bound."""
    from flockgp.gp.fit import MAX_ITERS

    learner = _learned("exact", n=1, batch=1)
    path = save_model(learner.model, tmp_path / "m.pt")
    data = torch.load(path, weights_only=True)
    data["fit"]["iters"], data["fit"]["warm_iters"] = iters, warm
    torch.save(data, tmp_path / "old.pt")
    loaded = load_model(tmp_path / "old.pt")
    assert loaded.fit_options.iters == min(iters, MAX_ITERS)
    assert loaded.fit_options.warm_iters == (
        loaded.fit_options.iters if warm is None else MAX_ITERS
    )
    p = torch.rand(1, 1, 4, 2, generator=torch.Generator().manual_seed(2), dtype=DT)
    torch.testing.assert_close(loaded.posterior(p).mean, learner.model.posterior(p).mean,
                               rtol=0, atol=0)  # fmt: skip


@pytest.mark.parametrize("batch", [1, 2, 5])
def test_a_saved_model_as_the_prior_of_another_run(batch, tmp_path):
    """f_hat of the new run is the saved posterior mean; member b takes the model's member
    b mod 2 (checked against the saved model itself, evaluated with member b's state in that
    member's slot); a model of another flock size, and a path without a model, are refused."""
    learner = _learned("exact", n=3, batch=2, dim=2)
    save_model(learner.model, tmp_path / "model.pt")
    prior = make_prior(str(tmp_path), None)
    assert isinstance(prior, LearnedPrior)
    prior = prior.bind(3, batch, 2)
    x = torch.randn(3, batch, 2, 2, generator=torch.Generator().manual_seed(3), dtype=DT)
    got = prior.at(x)
    assert got.shape == (3, batch, 2)
    for b in range(batch):
        j = b % 2
        slots = torch.zeros(3, 2, 2, dtype=DT)
        slots[:, j] = x[:, b, 1]  # velocity inputs
        want = learner.model.frozen.mean(slots)[:, j]
        torch.testing.assert_close(got[:, b], want, rtol=1e-12, atol=1e-12)
    with pytest.raises(ParameterError, match="holds a model of n = 3") as info:
        LearnedPrior.load(tmp_path).bind(4, 1, 2)
    assert info.value.param == "prior"
    with pytest.raises(ParameterError, match="holds no learned model") as info:
        LearnedPrior.load(tmp_path / "nothing.pt")
    assert info.value.param == "prior"
    with pytest.raises(ParameterError, match="a run directory holding model.pt"):
        make_prior(str(tmp_path / "no-such-run"), None)


def test_a_model_learned_in_float32_loads_in_its_own_dtype(tmp_path):
    """A float32 run's model.pt loads (its predictions checked in float32), and a prior bound
    at another dtype leaves the shared model as it was."""
    learner = _learned("exact", n=2, batch=1)
    model = learner.model.to(torch.float32)
    save_model(model, tmp_path / "model.pt")
    loaded = load_model(tmp_path / "model.pt", dtype=torch.float32)
    assert loaded.dtype == torch.float32
    p = torch.rand(2, 1, 2, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(loaded.frozen.mean(p), model.frozen.mean(p), rtol=0, atol=0)
    prior = LearnedPrior(loaded)
    bound = prior.bind(2, 1, 2, dtype=torch.float64)
    assert loaded.dtype == torch.float32 and bound._bound.dtype == torch.float64
    assert prior._bound is None  # the shared prior is left as it was


def test_a_prior_shared_by_two_controllers_of_other_batches(tmp_path):
    """Each controller binds its own copy of a shared learned prior."""
    from flockgp.control import FlockingController
    from flockgp.graphs import henneberg

    graph = henneberg(n=3, dim=2, seed=0)
    learner = _learned("exact", n=3, batch=2, dim=2)
    prior = LearnedPrior(learner.model)
    one, two = FlockingController(graph, prior=prior), FlockingController(graph, prior=prior)
    one.bind(1)
    two.bind(5)
    q = torch.zeros(1, 3, 2, dtype=DT)
    assert one(q, q).shape == (1, 3, 2) and two(q.expand(5, -1, -1), q.expand(5, -1, -1)).shape
    assert one(q, q).shape == (1, 3, 2)  # the first is untouched by the second's binding
    assert prior._bound is None and learner.model.batch_shape == (3, 2, 2)
