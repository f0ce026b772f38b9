"""Shared fixtures for the GP tests: seeded float64 data (seeded inside the fixtures)."""

from __future__ import annotations

import pytest
import torch

DT = torch.float64


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(1234)


@pytest.fixture
def data(gen):
    """Raw GP data of a batch B=2, n=3 agents, d=2 outputs, p=2 inputs, m=25 samples."""
    B, n, d, p, m = 2, 3, 2, 2, 25
    X = 3.0 * torch.rand(B, n, m, p, generator=gen, dtype=DT) - 1.0
    Y = 40.0 * torch.sin(X.sum(-1, keepdim=True) + torch.arange(d, dtype=DT)) + 5.0
    Y = Y + 0.5 * torch.randn(B, n, m, d, generator=gen, dtype=DT)
    Xt = 3.0 * torch.rand(B, n, p, generator=gen, dtype=DT) - 1.0
    return {"X": X, "Y": Y, "Xt": Xt, "shape": (B, n, d), "p": p}


@pytest.fixture(autouse=True)
def _one_thread():
    """Run the GP tests single-threaded: on a small shared VM, intra-op threads on thousands of
    tiny tensor ops made the fits 10-30x slower and their runtime erratic."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
