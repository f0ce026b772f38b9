"""A peer whose extra is missing gives a row that says so (one mechanism for every peer
module), and the run goes on: no crash, no comparison."""

from __future__ import annotations

import math
import sys

import pytest

from benchmarks import ode_peers, sklearn_peer, vmas_peer


@pytest.mark.parametrize(
    "module, hidden, peers",
    [
        (sklearn_peer, ["sklearn"], {"scikit-learn"}),
        (vmas_peer, ["vmas"], {"vmas"}),
        (ode_peers, ["scipy", "scipy.integrate", "torchdiffeq", "torchode"],
         {"scipy", "torchdiffeq, torchode"}),
    ],
    ids=["sklearn", "vmas", "ode"],
)  # fmt: skip
def test_missing_peer_gives_an_unavailable_row(monkeypatch, module, hidden, peers):
    for name in hidden:
        monkeypatch.setitem(sys.modules, name, None)  # import raises ImportError
    rows = module.run("tiny")
    assert {r.peer for r in rows} == peers
    for r in rows:
        assert r.metric == "-" and math.isnan(r.flockgp) and r.ratio is None
        assert "not available here" in r.notes and ".[bench]" in r.notes


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="VmHWM is Linux's")
def test_a_spawned_process_reports_its_own_memory_peak():
    """A point spawned by a runner that holds 600 MiB reports its own peak, not the runner's:
    Linux carries ``ru_maxrss`` across exec from the forking process, so that every point of
    a full run once reported the runner's 5,233 MiB."""
    import subprocess

    from benchmarks.common import peak_rss_mib

    held = bytearray(600 * 2**20)
    held[::4096] = b"\x01" * len(held[::4096])  # resident, page by page
    code = "from benchmarks.common import peak_rss_mib; print(peak_rss_mib())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert peak_rss_mib() >= 600  # the runner's own peak holds what it touched
    assert float(out.stdout) < 300, out.stdout  # an interpreter and its imports
