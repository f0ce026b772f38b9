"""benchmarks/guarantee.py: its tables read the keys a real run's metrics.json has (a short
learning run), and print what they hold."""

from __future__ import annotations

import pytest

from benchmarks import guarantee

#: one worker runs the module: its module fixture is made once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("guarantee_bench")


@pytest.fixture(scope="module")
def short():
    shared = ["graph=triangle", "disturbance=alignment", "sim.T=1.5", "gp.budget=30"]
    shared += ["gp.fit.iters=20", "gp.fit.warm_iters=5", "bound.candidates=64"]
    return {
        "late": guarantee.one(shared),
        "all": guarantee.one([*shared, "bound.hull=all"]),
        "matern": guarantee.one([*shared, "kernel=matern"]),
    }


def test_table_reads_the_run(short):
    bound = short["late"]["bound"]
    text = guarantee.table({"triangle": short})
    row = text.splitlines()[-1]
    fied = bound["rules"]["fiedler"]
    assert row.startswith("| triangle | " + guarantee._g(bound["error_late"]))
    for rule in guarantee.RULES:
        r = bound["rules"][rule]
        assert guarantee._radius(r, "b") in row and guarantee._radius(r, "b_law17") in row
        assert guarantee._radius(r, "b_gain_aware") in row
        w = short["all"]["bound"]["rules"][rule]
        assert guarantee._radius(w, "b") in row
    assert f"({guarantee._g(fied['law17']['ratio'], '.0f')}x)" in row
    assert "- " not in row.split("|")[6]  # every law-(17) bound is there


def test_kernel_table_reads_assumption_3(short):
    text = guarantee.kernel_table(
        {("triangle", "rbf"): short["late"], ("triangle", "m"): short["matern"]}
    )
    rbf, matern = text.splitlines()[-2:]
    assert "| rbf | no |" in rbf and "| m | yes |" in matern
