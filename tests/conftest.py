"""Shared fixtures for the core tests: seeded random data (seeded inside the fixtures)."""

from __future__ import annotations

import numpy as np
import pytest
import torch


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
