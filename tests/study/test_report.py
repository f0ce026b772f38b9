"""The sweep report on hand-made sweep dirs (.hydra/overrides.yaml + metrics.json or
error.json), against numpy's mean and sample std of the values written."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest
from _sweeps import make_job, run_metrics

from flockgp.study import report

KEYS = report.DEFAULT_KEYS


@pytest.fixture
def sweep(tmp_path, rng):
    """gp.budget=25,400 x kernel=rbf,matern (a group choice) x seed=0,1,2, sim.batch=3; one
    job of bad input (error.json), one still running (neither), one diverged."""
    want: dict[tuple, dict[str, list]] = {}
    fits: dict[tuple, list] = {}
    nominal: dict[tuple, list] = {}
    num = 0
    for budget in (25, 400):
        for kernel in ("rbf", "matern"):
            for seed in (0, 1, 2):
                ov = [f"gp.budget={budget}", f"kernel={kernel}", f"seed={seed}", "sim.T=2"]
                ov += ["compare=[nominal]", "gp/data=window"]
                setting = (str(budget), kernel)
                if (budget, kernel, seed) == (400, "matern", 2):
                    make_job(tmp_path, num, ov, error={"status": "invalid", "error": "bad"})
                elif (budget, kernel, seed) == (25, "matern", 0):
                    make_job(tmp_path, num, ov)  # running
                else:
                    vals = {k: list(rng.lognormal(np.log(budget), 0.5, 3)) for k in KEYS[:4]}
                    nom = {k: list(rng.normal(500.0, 20.0, 3)) for k in KEYS[:4]}
                    status = "diverged" if (budget, kernel, seed) == (400, "rbf", 1) else "ok"
                    fit = float(rng.uniform(0.1, 1.0))
                    m = run_metrics(vals, status, fit, run_metrics(nom))
                    make_job(tmp_path, num, ov, m)
                    if status == "ok":
                        for k, v in vals.items():
                            want.setdefault(setting, {}).setdefault(k, []).extend(v)
                        fits.setdefault(setting, []).append(fit)
                        nominal.setdefault(setting, []).extend(nom[KEYS[0]])
                num += 1
    return tmp_path, want, fits, nominal


def _csv(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_rows_pool_seeds_and_members(sweep):
    root, want, fits, nominal = sweep
    report.write(root, figures=False)
    rows = {(r["gp.budget"], r["kernel"]): r for r in _csv(root / "summary.csv")}
    assert set(rows) == set(want) | {("400", "matern")} | {("25", "matern")}
    assert list(_csv(root / "summary.csv")[0])[:2] == ["gp.budget", "kernel"]  # no seed column
    for setting, values in want.items():
        row = rows[setting]
        for key, v in values.items():
            assert float(row[f"{key}_mean"]) == pytest.approx(np.mean(v), rel=1e-12)
            assert float(row[f"{key}_std"]) == pytest.approx(np.std(v, ddof=1), rel=1e-12)
            assert int(row[f"{key}_n"]) == len(v)
        f = fits[setting]  # one sample per job
        assert float(row["gp.fit_time_s_mean"]) == pytest.approx(np.mean(f), rel=1e-12)
        assert int(row["gp.fit_time_s_n"]) == len(f)
        k0 = KEYS[0]
        assert float(row[f"{k0}_nominal_mean"]) == pytest.approx(np.mean(nominal[setting]))
    assert rows[("400", "rbf")][f"{KEYS[0]}_n"] == "6"  # the diverged seed is not pooled
    assert (rows[("400", "rbf")]["jobs"], rows[("400", "rbf")]["jobs_ok"]) == ("3", "2")
    assert rows[("25", "matern")]["jobs_ok"] == "2"


def test_markdown_lists_every_job_not_pooled(sweep):
    root, *_ = sweep
    report.write(root, figures=False)
    md = (root / "summary.md").read_text()
    assert "12 jobs: 1 diverged, 1 invalid, 9 ok, 1 running" in md
    assert "Same in every job: sim.T=2, compare=[nominal], gp/data=window" in md
    assert "(seed=0,1,2)" in md
    bad = md.split("## Jobs not pooled (3)")[1]
    for job, status in (("11", "invalid"), ("3", "running"), ("7", "diverged")):
        wanted = [ln for ln in bad.splitlines() if ln.startswith(f"| {job} | {status}")]
        assert len(wanted) == 1, (job, status, bad)
    assert "late \\|delta\\| [length/s] (nominal)" in md  # pipes escaped; the unit added
    assert "all are pooled" not in md


@pytest.mark.parametrize("variant", ["ok", "diverged"])
def test_a_report_whose_jobs_all_ended_ok_says_so_and_lists_none(tmp_path, variant):
    """No "Jobs not pooled (0)" heading over an empty list; a job whose compare variant
    failed is pooled (its main controller ended ok), the variant listed apart, unpooled."""
    for i in range(2):
        m = run_metrics({"mean_velocity_drift": [1.0 + i]})
        m["compare"] = {"nominal": {**run_metrics({"mean_velocity_drift": [3.0]}),
                                    "status": variant if i else "ok"}}  # fmt: skip
        make_job(tmp_path, i, [f"gp.budget={10 * (i + 1)}"], m)
    report.write(tmp_path, figures=False)
    md = (tmp_path / "summary.md").read_text()
    assert "## Jobs not pooled" not in md  # the main controller ended ok in both jobs
    partly = " (1 with a controller beside that did not end ok)" if variant != "ok" else ""
    assert f"2 jobs: 2 ok{partly}. Same in every job" in md
    assert md.endswith("Every job ended ok, its variants too: all are pooled.\n") is (
        variant == "ok"
    )
    assert ("## Controllers run beside that did not end ok (1)" in md) is (variant != "ok")
    if variant != "ok":
        assert "| 1 | nominal | diverged | stopped at t=None |" in md
    rows = list(csv.DictReader((tmp_path / "summary.csv").open()))
    assert [r["mean_velocity_drift_n"] for r in rows] == ["1", "1"]  # the main: pooled
    assert [r["mean_velocity_drift_nominal_n"] for r in rows] == ["1", "1" if variant == "ok"
                                                                   else "0"]  # fmt: skip


@pytest.mark.parametrize("batch", [True, False], ids=["members", "scalars-only"])
def test_a_job_adds_its_members_or_its_scalar(tmp_path, batch):
    values = {"shape_error_final": [1.0, 2.0, 6.0]}
    make_job(tmp_path, 0, ["x=1", "seed=0"], run_metrics(values, batch=batch))
    make_job(tmp_path, 1, ["x=1", "seed=1"], run_metrics({"shape_error_final": [5.0]}))
    swept, rows = report.aggregate(report.jobs(tmp_path), ["shape_error_final"])
    assert swept == []  # seed alone: one setting
    samples = [1.0, 2.0, 6.0, 5.0] if batch else [3.0, 5.0]
    mean, std, n = rows[0].stats["shape_error_final"]
    assert (mean, n) == (pytest.approx(np.mean(samples)), len(samples))
    assert std == pytest.approx(np.std(samples, ddof=1))


@pytest.mark.parametrize(
    "values,cell",
    [
        ([1.0, None, 2.0], "1.5 ± 0.707 (n=2; 1 never settled)"),
        ([None, None], "2 never settled"),
        ([4.0], "4 (n=1)"),
    ],
    ids=["some", "none", "all"],
)
def test_null_members_are_left_out_and_counted(tmp_path, values, cell):
    """A member that never settled has settling_time null: the mean is over the others, and
    the table says how many it left out (a cell is never blank for want of a settled run)."""
    m = run_metrics({"settling_time": [1.0] * len(values)})
    m["members"]["settling_time"] = list(values)
    make_job(tmp_path, 0, ["a=1"], m)
    make_job(tmp_path, 1, ["a=2"], run_metrics({"settling_time": [1.0]}))
    keys = ["settling_time", "absent_key"]
    _, rows = report.aggregate(report.jobs(tmp_path), keys)
    settled = [v for v in values if v is not None]
    assert rows[0].stats["settling_time"][::2] == (
        (pytest.approx(np.mean(settled)), len(settled))
        if settled
        else (pytest.approx(np.nan, nan_ok=True), 0)
    )
    assert rows[0].nulls == {"settling_time": values.count(None), "absent_key": 0}
    assert rows[0].stats["absent_key"][2] == 0
    md = report.markdown(tmp_path, report.jobs(tmp_path), ["a"], rows, keys, {})
    assert f"| 1 | 1 (1) | {cell} |  |" in md
    nulls = values.count(None)
    note = "; null samples, counted apart: settling_time never settled."
    assert (note in md) is bool(nulls)
    table = list(csv.DictReader(io.StringIO(report.table_csv(["a"], rows, keys))))
    assert ("settling_time_null" in table[0]) is bool(nulls)
    assert "absent_key_null" not in table[0]
    if nulls:
        assert [r["settling_time_null"] for r in table] == [str(nulls), "0"]
        assert table[0]["settling_time_n"] == str(len(settled))


def test_a_controller_beside_that_never_settled_keeps_its_column(tmp_path):
    """controller=nominal compare=[learning] where the learning law's members never settle:
    its settling_time column stays, saying so, in summary.md and summary.csv."""
    for i in range(2):
        learning = run_metrics({"settling_time": [1.0, 1.0]})
        learning["members"]["settling_time"] = [None, None]
        main = run_metrics({"settling_time": [2.0 + i, 3.0]}, compare={"learning": learning})
        make_job(tmp_path, i, [f"gp.budget={5 * (i + 1)}"], main)
    report.write(tmp_path, ["settling_time"], figures=False)
    md = (tmp_path / "summary.md").read_text()
    assert "| gp.budget | jobs (ok) | settling_time [s] | settling_time [s] (learning) |" in md
    assert "| 5 | 1 (1) | 2.5 ± 0.707 (n=2) | 2 never settled |" in md
    table = list(csv.DictReader((tmp_path / "summary.csv").open()))
    assert [r["settling_time_learning_null"] for r in table] == ["2", "2"]
    assert [r["settling_time_null"] for r in table] == ["0", "0"]


def test_a_sweep_with_no_finished_job_still_reports(tmp_path):
    for i in range(2):
        make_job(tmp_path, i, [f"gp.budget={10 * (i + 1)}"])
    (tmp_path / "sweep.json").write_text(json.dumps({"jobs": 5}))
    paths = report.write(tmp_path)
    assert {p.name for p in paths} >= {"summary.csv", "summary.md", "summary.png"}
    md = (tmp_path / "summary.md").read_text()
    assert "2 jobs of 5 expected: 2 running" in md and "## Jobs not pooled (2)" in md
    rows = _csv(tmp_path / "summary.csv")
    assert [r["gp.budget"] for r in rows] == ["10", "20"]
    assert all(r[f"{KEYS[0]}_n"] == "0" and r[f"{KEYS[0]}_mean"] == "" for r in rows)


def test_rows_sort_numerically_and_keys_keep_their_spelling(tmp_path):
    for i, (b, data) in enumerate([(100, "first"), (25, "window"), (8, "first"), (25, "first")]):
        make_job(tmp_path, i, [f"gp.budget={b}", f"gp/data={data}", "+extra=1"],
                 run_metrics({"shape_error_final": [float(b)]}))  # fmt: skip
    swept, rows = report.aggregate(report.jobs(tmp_path), ["shape_error_final"])
    assert swept == ["gp.budget", "gp/data"]
    assert [tuple(r.setting.values()) for r in rows] == [
        ("8", "first"), ("25", "first"), ("25", "window"), ("100", "first")
    ]  # fmt: skip
    assert report.collect(tmp_path)[0]["extra"] == "1"  # '+' dropped; collect keeps its rows


def test_the_cli_writes_the_report_and_checks_its_argument(sweep, tmp_path, capsys):
    root, *_ = sweep
    for path in root.glob("*/metrics.json"):
        path.write_text(json.dumps({**json.loads(path.read_text()), "lyapunov_final": 0.5}))
    assert report.main([str(root), "--keys", "lyapunov_final", "--no-figures"]) == 0
    header = next(csv.reader(open(root / "summary.csv")))
    assert "lyapunov_final_mean" in header and "velocity_disagreement_final_mean" in header
    assert "| gp.budget | kernel |" in capsys.readouterr().out
    assert report.main([str(tmp_path / "nowhere")]) == 2
    (tmp_path / "empty").mkdir()
    assert report.main([str(tmp_path / "empty")]) == 2
    assert "holds no job (.hydra/overrides.yaml) below it" in capsys.readouterr().err
    one = make_job(tmp_path, "a-run", ["gp.budget=10"], run_metrics({"drift": [1.0]}))
    assert report.main([str(one)]) == 2  # a single run's dir: what it is, in one line
    err = capsys.readouterr().err.strip()
    why = "is a run's dir, not a sweep's: a report pools the jobs below a sweep dir"
    assert err == f"flockgp.report: error: sweep_dir={str(one)!r} {why} (hydra.sweep.dir)"
    assert not (one / "summary.md").exists()


def test_figures_are_written_one_per_metric_and_combined(sweep):
    root, *_ = sweep
    paths = report.write(root)
    names = {p.name for p in paths}
    assert names >= {"summary.png", *(f"summary_{k}.png" for k in KEYS)}
    for p in paths:
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


#: a job file that is not what it should be: (file, content, the reason the report gives)
CORRUPT = [
    ("metrics.json", "[]", "metrics.json: holds a list, not an object"),
    ("metrics.json", '{"contr', "metrics.json: not JSON (truncated or corrupt)"),
    (
        "metrics.json",
        '{"controller": "c", "members": [1]}',
        "metrics.json: 'members' is not an object",
    ),
    ("metrics.json", '{"controller": "c", "compare": "x"}', "metrics.json: not a run's metrics"),
    ("metrics.json", '{"status": "ok"}', "metrics.json: not a run's metrics"),
    ("error.json", "[1]", "error.json: holds a list, not an object"),
    (".hydra/overrides.yaml", "5", ".hydra/overrides.yaml: not a list of overrides"),
    (".hydra/overrides.yaml", "[a: b", ".hydra/overrides.yaml: not YAML"),
]


@pytest.mark.parametrize("name,text,why", CORRUPT)
def test_a_corrupt_job_is_listed_with_its_file_and_the_rest_reported(tmp_path, name, text, why):
    values = {k: [1.0, 2.0] for k in KEYS[:4]}
    make_job(tmp_path, 0, ["gp.budget=25"], metrics=run_metrics(values))
    bad = make_job(tmp_path, 1, ["gp.budget=50"], metrics=run_metrics(values))
    if name == "error.json":  # read where a job left no metrics.json
        (bad / "metrics.json").unlink()
    (bad / name).write_text(text)
    (tmp_path / "sweep.json").write_text("[1]")  # a corrupt state: no count, no id
    jobs = {j.name: j for j in report.jobs(tmp_path)}
    assert jobs["0"].status == "ok"
    assert jobs["1"].status == "corrupt" and jobs["1"].error == why
    assert report.main([str(tmp_path), "--no-figures"]) == 0
    md = (tmp_path / "summary.md").read_text()
    assert "1 corrupt, 1 ok" in md and why.replace("|", "\\|") in md
    rows = _csv(tmp_path / "summary.csv")  # the ok job pooled, the corrupt one not
    assert [r["velocity_disagreement_final_n"] for r in rows if r.get("gp.budget", "25") == "25"]
    assert sum(int(r["velocity_disagreement_final_n"] or 0) for r in rows) == 2
    assert rows[0]["velocity_disagreement_final_mean"] == "1.5"


def test_a_sweep_dir_it_cannot_write_is_one_line_and_exit_4(tmp_path, capsys, monkeypatch):
    make_job(tmp_path, 0, ["a=1"], metrics=run_metrics({k: [1.0] for k in KEYS[:4]}))

    def full(path, write):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(report, "atomic_write", full)
    assert report.main([str(tmp_path), "--no-figures"]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"flockgp.report: error: {tmp_path / 'summary.csv'}: No space left on device"]


def test_a_job_whose_hydra_is_a_file_is_listed_corrupt(tmp_path):
    make_job(tmp_path, 0, ["a=1"], metrics=run_metrics({k: [1.0] for k in KEYS[:4]}))
    (tmp_path / "1").mkdir()
    (tmp_path / "1" / ".hydra").write_text("not a folder")
    got = {j.name: (j.status, j.error) for j in report.jobs(tmp_path)}
    assert got == {"0": ("ok", None), "1": ("corrupt", ".hydra: not a folder")}


@pytest.mark.parametrize("objective", ["lyapunov_final", "velocity_disagreement_final"])
def test_the_report_of_a_finished_sweep_has_its_objective(tmp_path, rng, objective, capsys):
    """python -m flockgp.report, run on its own, reads the sweep's objective from the jobs'
    records and redraws its figure, as the report at the sweep's end does."""
    keys = (*KEYS[:4], "lyapunov_final")
    for num, budget in enumerate((25, 50, 100)):
        vals = {k: list(rng.lognormal(np.log(budget), 0.5, 3)) for k in keys}
        job = make_job(tmp_path, num, [f"gp.budget={budget}"], run_metrics(vals, "ok", 0.5))
        record = {"identity": f"id{num}", "config": {"objective": objective}}
        (job / "job.json").write_text(json.dumps(record))
    old = tmp_path / f"summary_{objective}.png"
    old.write_bytes(b"an older figure")
    assert report.objectives(tmp_path) == [objective]
    assert report.main([str(tmp_path)]) == 0
    header = next(csv.reader(open(tmp_path / "summary.csv")))
    assert f"{objective}_mean" in header
    assert old.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # redrawn, not left as it was
    assert f"summary_{objective}.png" in capsys.readouterr().err


def test_a_sweep_without_records_reports_the_default_keys(sweep):
    root, *_ = sweep
    assert report.objectives(root) == []


@pytest.mark.parametrize(
    ("key", "values", "policy"),
    [("gp.data.threshold", ("1", "2"), True), ("gp/data", ("first", "variance"), True),
     ("kernel", ("rbf", "matern"), False)],
)  # fmt: skip
def test_a_policy_sweep_reports_the_switches(tmp_path, key, values, policy):
    """A sweep of the data policy (gp/data or a gp.data.* key) reports Assumption 2's switch
    count and last switch time beside the default metrics, each setting's own; another
    sweep does not add them."""
    for i, v in enumerate(values):
        m = run_metrics({"mean_velocity_drift": [1.0 + i]}, fit_time=0.5)
        m["gp"].update(switches=10 * (i + 1), last_switch_time=2.5 * (i + 1))
        make_job(tmp_path, str(i), [f"{key}={v}"], m)
    report.write(tmp_path, figures=False)
    rows = {r[key]: r for r in csv.DictReader((tmp_path / "summary.csv").open())}
    md = (tmp_path / "summary.md").read_text()
    assert ("gp.switches_mean" in next(iter(rows.values()))) is policy
    assert ("| switches |" in md) is policy and ("| last switch (s) |" in md) is policy
    if policy:
        for i, v in enumerate(values):
            assert float(rows[v]["gp.switches_mean"]) == 10 * (i + 1)
            assert float(rows[v]["gp.last_switch_time_mean"]) == 2.5 * (i + 1)


@pytest.mark.parametrize(
    ("key", "budgets", "widths", "note"),
    [
        # T = 2 s at 0.025 s: 80 samples; budgets 200 and 400 both stop at 80 points
        ("gp.budget", (40, 200, 400), (40, 80, 80),
         "gp.budget=200: at most 80 points of 200 (2 of 2 jobs); gp.budget=400: at most 80 "
         "points of 400 (2 of 2 jobs)"),
        ("gp.budget", (40, 80), (40, 80), None),  # every budget filled: no note
        ("kernel", (200, 200), (80, 80),  # not a budget sweep: no column, the note still
         "kernel=k0: at most 80 points of 200 (2 of 2 jobs); kernel=k1: at most 80 points of "
         "200 (2 of 2 jobs)"),
        # the values as the table shows them (a long number to 4 digits), not as written
        ("sim.max_state", (200, 200), (80, 80),
         "sim.max_state=1e+08: at most 80 points of 200 (2 of 2 jobs); sim.max_state=2e+08: "
         "at most 80 points of 200 (2 of 2 jobs)"),
    ],
)  # fmt: skip
def test_a_budget_never_filled_is_said(tmp_path, key, budgets, widths, note):
    """A sweep of gp.budget reports the data width the runs reached (gp.m); settings whose
    runs ended short of their budget are named under the table and on summary.png."""
    num = 0
    for i, (budget, width) in enumerate(zip(budgets, widths, strict=True)):
        value = {"gp.budget": budget, "sim.max_state": f"{(i + 1) * 1e8}"}.get(key, f"k{i}")
        for seed in (0, 1):
            m = run_metrics({"mean_velocity_drift": [1.0 + i, 2.0 + i]}, fit_time=0.5)
            m.update(graph="tetra", disturbance="tetra")
            m["gp"].update(m=width, budget=budget)
            make_job(tmp_path, num, [f"{key}={value}", f"seed={seed}", "sim.T=2"], m)
            num += 1
    report.write(tmp_path, figures=False)
    rows = {r[key]: r for r in csv.DictReader((tmp_path / "summary.csv").open())}
    md = (tmp_path / "summary.md").read_text()
    budget_sweep = key == "gp.budget"
    assert ("| points m |" in md) is budget_sweep
    if budget_sweep:
        for budget, width in zip(budgets, widths, strict=True):
            assert float(rows[str(budget)]["gp.m_mean"]) == width
    _, table = report.aggregate(report.jobs(tmp_path), report.DEFAULT_KEYS)
    assert "; ".join(report.unfilled(table)) == (note or "")
    assert ("The budget was not filled" in md) is (note is not None)
    if note:
        assert note.replace("|", "\\|") in md


@pytest.mark.parametrize(
    ("budgets", "note"),
    [
        ((40, 400), "gp.budget=400: at most 80 points of 400 (1 of 1 jobs)"),
        ((100, 200, 300, 400), "gp.budget=100: at most 80 points of 100 (1 of 1 jobs); "
         "gp.budget=200: at most 80 points of 200 (1 of 1 jobs); and 2 more (summary.md)"),
    ],
)  # fmt: skip
def test_the_figures_title_names_the_scenario_and_what_every_job_shares(
    tmp_path, monkeypatch, budgets, note
):
    import flockgp.viz.report as figures

    seen = {}

    def spy(sweep, swept, rows, keys, labels, about=""):
        seen.update(swept=swept, about=about)
        return []

    monkeypatch.setattr(figures, "save_report_figures", spy)
    for i, budget in enumerate(budgets):
        m = run_metrics({"mean_velocity_drift": [1.0]}, fit_time=0.5)
        m.update(graph="six", disturbance="none")
        m["gp"].update(m=min(budget, 80), budget=budget)
        quiet = ["figures=false", "progress=false"]  # shared, but they change no result
        make_job(tmp_path, i, [f"gp.budget={budget}", "sim.T=2", *quiet, "kernel=matern"], m)
    report.write(tmp_path)
    assert seen["swept"] == ["gp.budget"]
    shared = "graph six, disturbance none; sim.T=2; kernel=matern"
    assert seen["about"] == f"{shared}\nbudget not filled: {note}"
    md = (tmp_path / "summary.md").read_text()  # the table's record names every override
    assert "Same in every job: sim.T=2, figures=false, progress=false, kernel=matern." in md


@pytest.mark.parametrize(
    "gp",
    [{"m": 40, "budget": float("inf")}, {"m": float("-inf"), "budget": 400},
     {"m": float("nan"), "budget": 400}, {"m": "40", "budget": 400}, {"m": None}, [1, 2]],
)  # fmt: skip
def test_a_gp_report_that_is_no_finite_count_is_left_out_of_the_note(tmp_path, gp):
    for i, budget in enumerate((10, 400)):
        m = run_metrics({"mean_velocity_drift": [1.0]})
        m["gp"] = gp if i else {"m": 10, "budget": 10}
        make_job(tmp_path, i, [f"gp.budget={budget}"], m)
    report.write(tmp_path, figures=False)
    assert "The budget was not filled" not in (tmp_path / "summary.md").read_text()


def test_no_points_column_where_no_controller_learns(tmp_path):
    """controller=nominal compare=[]: no run holds a GP report, so a budget sweep adds no
    empty column (a learning variant beside it adds its own: the test below)."""
    for i, budget in enumerate((10, 400)):
        m = run_metrics({"mean_velocity_drift": [1.0]})
        make_job(tmp_path, i, [f"gp.budget={budget}", "controller=nominal"], m)
    report.write(tmp_path, figures=False)
    assert "points m" not in (tmp_path / "summary.md").read_text()


def _copy_of(sweep_root, dest, sweep_id, sweep_json):
    """A copy of a hand-made sweep, its jobs' records naming ``sweep_id``; with
    ``sweep_json`` as a finished sweep's dir."""
    import shutil

    shutil.copytree(sweep_root, dest)
    if sweep_json:
        (dest / "sweep.json").write_text(json.dumps({"id": sweep_id, "jobs": 12}))
    for job in dest.iterdir():
        if (job / ".hydra").is_dir():
            record = {"identity": "x", "overrides": [], "config": {}, "sweep": sweep_id}
            (job / "job.json").write_text(json.dumps(record))


@pytest.mark.parametrize("sweep_json", [True, False])
def test_a_folder_of_several_sweeps_is_refused_not_pooled(
    sweep, tmp_path_factory, capsys, sweep_json
):
    root, *_ = sweep
    parent = tmp_path_factory.mktemp("parent")
    # with sweep.json: one sweep copied twice (its jobs' ids agree); without: two sweeps
    for name, sid in (("a", "s-a"), ("b", "s-a" if sweep_json else "s-b")):
        _copy_of(root, parent / name, sid, sweep_json)
    assert report.main([str(parent), "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "holds 2 sweeps" in err
    assert ("(a, b)" if sweep_json else "(s-a, s-b)") in err
    assert not list(parent.glob("summary*"))  # nothing written
    with pytest.raises(report.SweepsError):
        report.write(parent, figures=False)
    assert report.main([str(parent / "a"), "--no-figures"]) == 0  # one sweep: reported
    capsys.readouterr()


def test_a_key_in_some_jobs_only_is_not_same_in_every_job(sweep):
    root, *_ = sweep
    job = root / "0" / ".hydra" / "overrides.yaml"
    job.write_text(job.read_text() + "- figures=false\n")  # a resumed job's extra override
    report.write(root, figures=False)
    md = (root / "summary.md").read_text()
    assert "Same in every job: sim.T=2, compare=[nominal], gp/data=window." in md


@pytest.mark.parametrize("figures", [pytest.param(True, marks=pytest.mark.slow), False])
def test_an_earlier_reports_figures_do_not_outlive_its_tables(sweep, figures):
    root, *_ = sweep
    first = {p.name for p in report.write(root, (*KEYS, "lyapunov_final")) if p.suffix == ".png"}
    assert "summary_lyapunov_final.png" in first
    (root / "notes.png").write_bytes(b"mine")  # not a report's figure: kept
    second = {p.name for p in report.write(root, KEYS, figures=figures) if p.suffix == ".png"}
    assert {p.name for p in root.glob("*.png")} == second | {"notes.png"}
    assert ("summary.png" in second) == figures


@pytest.mark.parametrize(
    "key,why",
    [
        ("lyapnov_final", "is in no job's metrics.json"),  # a typo
        ("gp", "is no number in metrics.json (a dict)"),
        ("status", "is no number in metrics.json (a str)"),
    ],
)
def test_a_key_that_no_job_holds_as_a_number_is_one_line_and_exit_2(sweep, capsys, key, why):
    root, *_ = sweep
    assert report.main([str(root), "--keys", key, "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"flockgp.report: error: --keys={key!r}: {why}"
    assert not (root / "summary.md").exists()


def test_a_key_held_by_some_jobs_or_null_is_reported(sweep, capsys):
    root, *_ = sweep
    job = next(p for p in sorted(root.iterdir()) if (p / "metrics.json").exists())
    m = json.loads((job / "metrics.json").read_text())
    m.update(settling_time=None, rare=2.5)  # null in this job, absent from every other
    (job / "metrics.json").write_text(json.dumps(m))
    assert report.main([str(root), "--keys", "settling_time,rare", "--no-figures"]) == 0
    capsys.readouterr()


@pytest.mark.parametrize("argv", [[], ["a", "b"], ["a", "--nope"]])
def test_bad_arguments_are_one_line_and_exit_2(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        report.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("flockgp.report: error: ")


@pytest.mark.parametrize(("shared", "named"), [(3, 3), (8, 8), (12, 8)])
def test_the_title_names_at_most_eight_shared_overrides(tmp_path, monkeypatch, shared, named):
    """A sweep of many fixed overrides: the title names the first eight and how many more
    (summary.md lists them all); a job without graph or disturbance adds no scenario."""
    import flockgp.viz.report as figures

    seen = {}
    monkeypatch.setattr(figures, "save_report_figures", lambda *a: seen.update(about=a[5]) or [])
    fixed = [f"sim.k{i}={i}" for i in range(shared)]
    for i in range(2):
        make_job(tmp_path, i, [f"kernel=k{i}", *fixed], run_metrics({"mean_velocity_drift": [1.0]}))
    report.write(tmp_path)
    more = [f"and {shared - named} more (summary.md)"] if shared > named else []
    assert seen["about"] == "; ".join([*fixed[:named], *more])
    assert all(f in (tmp_path / "summary.md").read_text() for f in fixed)


@pytest.mark.parametrize(
    ("main", "beside"),
    [("learning", ("known", "nominal")),  # experiment=tetra: the oracle and the nominal law
     ("nominal", ("learning",))],  # controller=nominal compare=[learning]
)  # fmt: skip
def test_every_controller_run_beside_the_main_one_is_pooled(tmp_path, main, beside):
    """Each compare variant gets its own columns in summary.md and summary.csv, pooled over
    the ok runs whose variant ended ok, its mean and sample std those of its members."""
    drift = {0: ([1.0, 3.0], [2.0]), 1: ([5.0, 9.0], [4.0])}  # main's members, a variant's
    for b, (mine, theirs) in drift.items():
        for seed in (0, 1):
            variants = {
                v: {**run_metrics({"mean_velocity_drift": [x + 10 * k + seed for x in theirs]}),
                    "controller": v}
                for k, v in enumerate(beside)
            }  # fmt: skip
            m = run_metrics({"mean_velocity_drift": [x + seed for x in mine]}, compare=variants)
            m["controller"] = main
            make_job(tmp_path, f"{b}{seed}", [f"gp.budget={10 + b}", f"seed={seed}"], m)
    report.write(tmp_path, ["mean_velocity_drift"], figures=False)
    rows = {r["gp.budget"]: r for r in csv.DictReader((tmp_path / "summary.csv").open())}
    for b, (mine, theirs) in drift.items():
        row = rows[str(10 + b)]
        want = [x + s for s in (0, 1) for x in mine]
        assert float(row["mean_velocity_drift_mean"]) == pytest.approx(np.mean(want))
        assert float(row["mean_velocity_drift_std"]) == pytest.approx(np.std(want, ddof=1))
        for k, v in enumerate(beside):
            got = [x + 10 * k + s for s in (0, 1) for x in theirs]
            assert float(row[f"mean_velocity_drift_{v}_mean"]) == pytest.approx(np.mean(got))
            assert float(row[f"mean_velocity_drift_{v}_std"]) == pytest.approx(np.std(got, ddof=1))
            assert int(row[f"mean_velocity_drift_{v}_n"]) == 2
    md = (tmp_path / "summary.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| gp.budget"))
    want = ["drift [length/s]", *(f"drift [length/s] ({v})" for v in beside)]
    assert header.split(" | ")[2:] == [*want[:-1], want[-1] + " |"]
    names = ", ".join(beside)
    assert f'the main controller ({main}); "(name)": the controller run beside it ({names})' in md


@pytest.mark.parametrize("declared", [["gp.budget"], ["+gp.budget"], [], "gp.budget", [3]])
def test_a_partial_sweep_keeps_the_keys_it_declared_swept(tmp_path, declared):
    """An interrupted sweep of gp.budget=10,20,30 that wrote one job: gp.budget is still the
    table's column, not a value "Same in every job" (sweep.json's ``swept``; a record that is
    no list of keys is ignored)."""
    (tmp_path / "sweep.json").write_text(json.dumps({"jobs": 3, "swept": declared}))
    make_job(tmp_path, 0, ["gp.budget=10", "sim.T=2"], run_metrics({"drift": [1.0]}))
    report.write(tmp_path, ["drift"], figures=False)
    md = (tmp_path / "summary.md").read_text()
    kept = declared in (["gp.budget"], ["+gp.budget"])
    assert ("| gp.budget | jobs (ok) |" in md) is kept
    same = "Same in every job: sim.T=2." if kept else "Same in every job: gp.budget=10, sim.T=2."
    assert same in md and "1 jobs of 3 expected" in md
    header = next(csv.reader((tmp_path / "summary.csv").open()))
    assert (header[0] == "gp.budget") is kept


@pytest.mark.parametrize("short", [False, True], ids=["filled", "unfilled"])
def test_a_learning_variant_beside_a_nominal_main_reports_its_gp(tmp_path, short):
    """controller=nominal compare=[learning] over gp.budget: the learning variant's fit time
    and data width (its ``gp`` under ``compare``) are pooled in its own columns, and a budget
    it did not fill is named in the note, with the variant's name."""
    for i, (budget, width) in enumerate(((10, 10), (20, 15 if short else 20))):
        learning = run_metrics({"mean_velocity_drift": [3.0 + i]}, fit_time=0.5 + i)
        learning["gp"].update(m=width, budget=budget)
        main = run_metrics({"mean_velocity_drift": [9.0]}, compare={"learning": learning})
        main["controller"] = "nominal"
        make_job(tmp_path, i, [f"gp.budget={budget}"], main)
    report.write(tmp_path, figures=False)
    rows = {r["gp.budget"]: r for r in csv.DictReader((tmp_path / "summary.csv").open())}
    for i, (budget, width) in enumerate((("10", 10), ("20", 15 if short else 20))):
        assert float(rows[budget]["gp.m_learning_mean"]) == width
        assert float(rows[budget]["gp.fit_time_s_learning_mean"]) == 0.5 + i
        assert rows[budget]["gp.m_n"] == "0"  # the main controller does not learn
    md = (tmp_path / "summary.md").read_text()
    assert "| points m (learning) |" in md
    note = "gp.budget=20 (learning): at most 15 points of 20 (1 of 1 jobs)"
    assert (note in md) is short and ("The budget was not filled" in md) is short
