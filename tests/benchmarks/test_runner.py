"""The benchmark runner and the benchmarks written for it, at their tiny size: each runs and
returns well-formed rows (benchmarks are not timed tests: no speed is asserted here)."""

from __future__ import annotations

import json
import math

import pytest
from _tiers import quick_sample

from benchmarks import __main__ as runner
from benchmarks import big_learning, core, gp, learning, scaling
from benchmarks.common import Row, fmt, markdown


def check_rows(rows: list[Row], benchmark: str) -> None:
    assert rows and all(isinstance(r, Row) for r in rows)
    for r in rows:
        assert r.benchmark == benchmark and r.case and r.metric
        assert math.isfinite(r.flockgp) and r.flockgp > 0, r
        if r.peer is not None:
            assert math.isfinite(r.peer_value) and r.peer_value > 0, r
            want = r.flockgp / r.peer_value if r.higher_is_better else r.peer_value / r.flockgp
            assert r.ratio == pytest.approx(want)
        else:
            assert r.ratio is None
        assert (r.met is None) == (r.target is None), r
        json.dumps(r.as_dict())  # plain data


BENCHMARKS = [core, gp, learning, scaling, big_learning]


@pytest.mark.parametrize(
    "module",
    quick_sample(BENCHMARKS, 1, single=True, ids=[m.__name__ for m in BENCHMARKS]),
)
def test_benchmark_runs_tiny_and_returns_rows(module, tmp_path):
    kwargs = {"out_dir": tmp_path} if module is scaling else {}
    check_rows(module.run("tiny", **kwargs), module.__name__.split(".")[-1])
    if module is scaling:
        assert (tmp_path / "scaling.png").stat().st_size > 10_000


def test_runner_writes_results_and_records_a_failure(tmp_path, monkeypatch, capsys):
    def broken(size):
        raise RuntimeError("boom")

    monkeypatch.setattr(core, "run", broken)
    monkeypatch.setattr(gp, "run", lambda size: [Row("gp", size, "s", 2.0, False)])
    rc = runner.main(["--size", "tiny", "--only", "core,gp", "--out", str(tmp_path)])
    assert rc == 1
    report = json.loads((tmp_path / "results.json").read_text())
    assert report["size"] == "tiny" and report["machine"]["threads"] == 1
    assert "boom" in report["modules"]["core"]["error"]
    assert report["modules"]["gp"]["rows"] and "error" not in report["modules"]["gp"]
    md = (tmp_path / "results.md").read_text()
    assert "| gp |" in md and "core: RuntimeError: boom" in md


@pytest.mark.slow  # a learning run in a subprocess
def test_big_learning_run_fits_and_reports_its_own_peak():
    """The tiny run reaches its first switch (a fit of every GP), in its own process."""
    (peak, wall) = big_learning.run("tiny")
    p = peak.extra
    assert p["fits"] >= 1 and p["fit_time_s"] > 0 and p["n"] == 50 and p["steps"] == 60
    assert peak.metric == "MiB" and peak.flockgp == p["peak_mib"] and wall.flockgp == p["wall_s"]


def test_runner_merge_keeps_the_other_modules(tmp_path, monkeypatch):
    """--merge reruns the --only modules into results.json; the others keep their rows and the
    time they were measured, and results.md names what was rerun."""
    monkeypatch.setattr(core, "run", lambda size: [Row("core", "a", "s", 1.0, False)])
    monkeypatch.setattr(gp, "run", lambda size: [Row("gp", "b", "s", 2.0, False)])
    out = ["--size", "tiny", "--out", str(tmp_path)]
    assert runner.main([*out, "--only", "core,gp"]) == 0
    first = json.loads((tmp_path / "results.json").read_text())
    monkeypatch.setattr(gp, "run", lambda size: [Row("gp", "b", "s", 3.0, False)])
    monkeypatch.setattr(runner, "datetime", _Later)
    assert runner.main([*out, "--only", "gp", "--merge"]) == 0
    merged = json.loads((tmp_path / "results.json").read_text())
    assert list(merged["modules"]) == ["core", "gp"]
    assert merged["started"] == first["started"]
    assert merged["modules"]["core"] == first["modules"]["core"]
    assert merged["modules"]["gp"]["rows"][0]["flockgp"] == 3.0
    assert merged["modules"]["gp"]["measured"] == _Later.STAMP
    md = (tmp_path / "results.md").read_text()
    assert "| core | a | 1 s |" in md and "| gp | b | 3 s |" in md
    assert f"rerun alone with --merge: gp at {_Later.STAMP}" in md.splitlines()[0]
    # without --merge the report holds this run's modules only
    assert runner.main([*out, "--only", "gp"]) == 0
    assert list(json.loads((tmp_path / "results.json").read_text())["modules"]) == ["gp"]


@pytest.mark.parametrize(("key", "value"), [("cpu", "another CPU"), ("threads", 2)])
def test_runner_merge_refuses_another_machine(key, value, tmp_path, monkeypatch, capsys):
    """A results.json measured elsewhere is refused with one line naming what differs, and is
    left as it was."""
    monkeypatch.setattr(gp, "run", lambda size: [Row("gp", "b", "s", 2.0, False)])
    out = ["--size", "tiny", "--out", str(tmp_path), "--only", "gp"]
    assert runner.main(out) == 0
    report = json.loads((tmp_path / "results.json").read_text())
    report["machine"][key] = value
    (tmp_path / "results.json").write_text(json.dumps(report))
    before = (tmp_path / "results.json").read_text()
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        runner.main([*out, "--merge"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{key}={value!r} there" in err and "--merge" in err
    assert (tmp_path / "results.json").read_text() == before


class _Later(runner.datetime):
    """datetime whose now() is a fixed later time (a second run's stamp)."""

    STAMP = "2030-01-01T00:00:00+00:00"

    @classmethod
    def now(cls, tz=None):
        return runner.datetime.fromisoformat(cls.STAMP)


@pytest.mark.parametrize("only", ["nope", "core,nope", "", ","])
def test_runner_refuses_an_unknown_module(only, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        runner.main(["--only", only, "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert exc.value.code == 2 and f"--only={only!r}" in err and "choose from core," in err
    assert ("nope" in err) == ("nope" in only)
    assert not (tmp_path / "results.json").exists()


@pytest.mark.parametrize(
    ("value", "text"),
    [(None, ""), (0.0, "0"), (5800.4, "5800"), (3.2e6, "3.2e6"), (12.34, "12.3"), (2e-4, "2e-4")],
)
def test_fmt(value, text):
    assert fmt(value) == text


def test_markdown_ratio_and_target_columns():
    rows = [Row("x", "fast", "s", 1.0, False, "peer", 4.0, "< 2 s", True)]
    line = markdown(rows).splitlines()[-1]
    assert line == "| x | fast | 1 s | peer: 4 | 4x | < 2 s | yes |"


@pytest.mark.parametrize(
    ("value", "text"), [(300.0, "300"), (2000.0, "2,000"), (5e5, "5e5"), (3e6, "3e6")]
)
def test_scaling_tick_labels(value, text):
    assert scaling._tick(value, None) == text
