"""The tests' fork server (tests/_forkcli.py) against a fresh ``python -m flockgp.run``: the
same exit status, stdout and stderr, so that the CLI tests that fork test what a user runs."""

from __future__ import annotations

import subprocess

import _forkcli as forkcli
import pytest

CASES = [
    pytest.param(["gp.budgte=3"], id="refused-by-composition"),
    pytest.param(["sim.T=0.3", "sim.dt=0.2"], id="refused-by-the-run", marks=pytest.mark.slow),
    pytest.param(["graph=nope"], id="unknown-option", marks=pytest.mark.slow),
    pytest.param(["--help"], id="help", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("args", CASES)
def test_a_forked_call_is_a_fresh_process(tmp_path, args):
    (tmp_path / "fork").mkdir()
    (tmp_path / "fresh").mkdir()
    forked = forkcli.cli(tmp_path / "fork", *args, "figures=false", timeout=120)
    fresh = forkcli.cli(tmp_path / "fresh", *args, "figures=false", timeout=120, fresh=True)
    assert forked.returncode == fresh.returncode
    assert forked.stdout == fresh.stdout
    assert forked.stderr == fresh.stderr
    assert sorted(p.name for p in (tmp_path / "fork").iterdir()) == sorted(
        p.name for p in (tmp_path / "fresh").iterdir()
    )


@pytest.mark.slow
def test_a_call_past_its_timeout_is_killed_and_raises(tmp_path):
    with pytest.raises(subprocess.TimeoutExpired):
        forkcli.cli(tmp_path, "sim.T=600", "figures=false", "~bound", timeout=3)
    again = forkcli.cli(tmp_path, "gp.budgte=3", timeout=60)  # the server still serves
    assert again.returncode == 2 and "gp.budgte" in again.stderr
