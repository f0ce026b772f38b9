"""Shared fixtures for the core tests: seeded random data (seeded inside the fixtures)."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from hypothesis import settings

# Hypothesis's property tests: under "ci" (the default) each test draws the same examples on
# every run, so that a red CI names a change of the code, not a new draw; "explore"
# (HYPOTHESIS_PROFILE=explore, or pytest --hypothesis-profile=explore) draws new ones each run,
# to look for inputs the fixed draw misses (a failure prints the seed that reproduces it).
settings.register_profile("ci", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False, database=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


@pytest.fixture
def torch_gen():
    return torch.Generator().manual_seed(20240611)


@pytest.fixture
def single_thread():
    """One intra-op thread for dense linear algebra (an SVD on 2 busy cores spins otherwise)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(autouse=True, scope="session")
def _one_intra_op_thread():
    """One intra-op thread for the whole suite: on a small shared machine, OpenMP threads on
    thousands of tiny tensor ops made runs 10-30x slower and their runtime erratic."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
