"""The argument checks (flockgp.errors) and the public entries that use them: each refusal a
ParameterError naming the argument, each accepted value returned normalized."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flockgp.errors import ParameterError, check_count, check_device, check_seed


@pytest.mark.parametrize("value,want", [(0, 0), (np.int64(3), 3), (2**63 - 1, 2**63 - 1)])
def test_a_seed_torch_and_numpy_both_take(value, want):
    assert check_seed("seed", value) == want
    torch.Generator().manual_seed(want)
    np.random.default_rng(want)


@pytest.mark.parametrize("value", [-1, 2**63, True, 1.0, "3", None])
def test_a_seed_that_either_refuses_is_refused(value):
    with pytest.raises(ParameterError) as exc:
        check_seed("seed", value)
    assert exc.value.param == "seed"


COUNTS = [(2, 2, True), (1, 2, False), (4.0, 1, True), (2.5, 1, False), (True, 1, False)]


@pytest.mark.parametrize("value,least,ok", [*COUNTS, (0, 1, False)])
def test_a_count_and_its_least_value(value, least, ok):
    if ok:
        assert check_count("m", value, least) == int(value)
    else:
        with pytest.raises(ParameterError, match="m=") as exc:
            check_count("m", value, least, why="for a GP")
        assert ("for a GP" in str(exc.value)) and (str(least) in str(exc.value) or least == 1)


@pytest.mark.parametrize("value,ok", [(4, True), (4.0, True), (5, False), (2**70, False)])
def test_a_count_and_its_largest_value(value, ok):
    if ok:
        assert check_count("iters", value, most=4) == 4
    else:
        with pytest.raises(ParameterError, match="iters=") as exc:
            check_count("iters", value, most=4, why="of one fit")
        assert exc.value.param == "iters" and "<= 4 (of one fit)" in str(exc.value)


@pytest.mark.parametrize(
    "value,want", [(None, "cpu"), ("cpu", "cpu"), (torch.device("cpu"), "cpu")]
)
def test_a_device_is_normalized(value, want):
    assert check_device("device", value) == torch.device(want)


@pytest.mark.parametrize(
    "value", ["tpu", "mps", 3.5, "cuda:x"] + ([] if torch.cuda.is_available() else ["cuda"])
)
def test_another_device_is_refused(value):
    with pytest.raises(ParameterError) as exc:
        check_device("device", value)
    assert exc.value.param == "device"


def _entries():
    from flockgp import graphs
    from flockgp.control import FlockingController
    from flockgp.gp import GPLearner
    from flockgp.simulate import SimConfig

    g = graphs.henneberg(dim=2, n=4)
    return {
        "learner device": (lambda: GPLearner(budget=10).bind(4, 1, 2, device="tpu"), "device"),
        "learner budget 1": (lambda: GPLearner(budget=1), "budget"),
        "controller device": (lambda: FlockingController(g).bind(1, device="tpu"), "device"),
        "controller name": (lambda: FlockingController(g, name="../x"), "name"),
        "sim device": (lambda: SimConfig(device="tpu"), "device"),
        "sim steps": (lambda: SimConfig(T=1e308), "T"),
        "henneberg seed": (lambda: graphs.henneberg(dim=2, n=4, seed=-1), "seed"),
        "henneberg scale": (lambda: graphs.henneberg(dim=2, n=4, scale=1e300), "scale"),
        "coincident shape": (
            lambda: graphs.framework(
                q0=[[0, 0], [1, 0], [0, 1]],
                edges=[[0, 1], [1, 2], [0, 2]],
                shape=[[0, 0], [0, 0], [1, 1]],
            ),
            "shape",
        ),
    }


@pytest.mark.parametrize("name", sorted(_entries()))
def test_a_public_entry_names_the_argument_it_refuses(name):
    make, param = _entries()[name]
    with pytest.raises(ParameterError) as exc:
        make()
    assert exc.value.param == param
