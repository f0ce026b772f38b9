"""``python -m flockgp.plot``: a run's figures redrawn from its files alone are the figures the
run wrote (same names, same pixels), the animation joins them on request, and bad input gets
one line naming the argument and exit code 2."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _helpers import file_tree
from matplotlib.image import imread
from PIL import Image

from flockgp.artifacts import PER_AGENT
from flockgp.run import run
from flockgp.viz import redraw

#: one worker runs the module: its module fixture is made once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("redraw")

#: the paper's 3D scenario, short: learning with known and nominal beside it (51 records)
OVERRIDES = ["experiment=tetra", "sim.T=0.5", "gp.budget=20", "gp.fit.iters=10"]
OVERRIDES += ["gp.fit.warm_iters=3"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A run's artifacts as the CLI writes them (the figures' titles in metrics.json)."""
    out = tmp_path_factory.mktemp("run")
    run([*OVERRIDES, "progress=false"], out)
    return out


def _files(root: Path, suffix: str) -> list[Path]:
    return sorted(p.relative_to(root) for p in root.rglob(f"*.{suffix}"))


@pytest.mark.slow
def test_redrawn_figures_are_the_runs(run_dir, tmp_path, capsys):
    """Same file names and the same pixels (exactly: the same arrays through the same code)."""
    wrote = _files(run_dir, "png")
    assert len(wrote) == 10  # 4 per main run (forces, bound: it learns), 2 per variant, 2 compare
    assert redraw.main([str(run_dir), "--out", str(tmp_path)]) == 0
    assert _files(tmp_path, "png") == wrote
    out, err = capsys.readouterr()
    printed = sorted(Path(line).relative_to(tmp_path) for line in out.split())
    assert printed == wrote
    # progress: each file as it is written, with the seconds so far, then the total
    lines = err.strip().splitlines()
    assert len(lines) == len(wrote) + 1 and lines[-1].startswith("flockgp.plot: done in ")
    assert f"{len(wrote)} files" in lines[-1]
    seconds = [float(line.split()[1]) for line in lines[:-1]]
    assert seconds == sorted(seconds) and {line.split()[-1] for line in lines[:-1]} == {
        p.name for p in wrote
    }
    for rel in wrote:
        a, b = imread(run_dir / rel), imread(tmp_path / rel)
        assert a.shape == b.shape and np.array_equal(a, b), rel


@pytest.mark.slow
def test_an_out_reused_for_another_run_keeps_only_that_runs_figures(run_dir, tmp_path):
    """The learning run with its variants, then its nominal variant alone, into one --out:
    the bound, forces and comparison figures of the first are gone, the second's are there."""
    out = tmp_path / "out"
    assert redraw.main([str(run_dir), "--out", str(out), "--animate"]) == 0
    assert (out / "figures" / "bound.png").exists() and (out / "animation.gif").exists()
    nominal = run_dir / "compare" / "nominal"
    assert redraw.main([str(nominal), "--out", str(out)]) == 0
    assert _files(out, "png") == _files(nominal, "png")  # the nominal run's figures alone
    assert not (out / "compare").exists() and not (out / "animation.gif").exists()
    assert redraw.main([str(nominal), "--out", str(run_dir)]) == 0  # a run's dir: kept
    assert (run_dir / "figures" / "bound.png").exists()


@pytest.mark.parametrize("fmt", ["svg"])
def test_format_and_no_figures(run_dir, tmp_path, fmt):
    """--format: the same figures as vector files; the main run alone, for speed (its copy's
    metrics.json names no variants)."""
    alone = tmp_path / "alone"
    shutil.copytree(run_dir, alone, ignore=shutil.ignore_patterns("compare", "compare_*"))
    metrics = json.loads((alone / "metrics.json").read_text())
    metrics.pop("compare")
    (alone / "metrics.json").write_text(json.dumps(metrics))
    redraw.redraw(alone, tmp_path / "out", fmt)
    stems = sorted(p.with_suffix("") for p in _files(tmp_path / "out", fmt))
    assert stems == sorted(p.with_suffix("") for p in _files(alone, "png"))
    assert [p.name for p in stems] == ["bound", "forces", "metrics", "trajectories"]
    assert redraw.redraw(alone, tmp_path / "none", fmt, figures=False) == []


@pytest.mark.slow
def test_animation_has_every_record(run_dir, tmp_path):
    """--animate: animation.gif of nominal beside learning; 51 records, fewer than the 120
    default frames, give 51 frames."""
    assert redraw.main([str(run_dir), "--out", str(tmp_path), "--no-figures", "--animate",
                      "--dpi", "30"]) == 0  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["animation.gif"]
    im = Image.open(tmp_path / "animation.gif")
    assert im.n_frames == 51 and im.size == (round(2 * 4.8 * 30), round(5.0 * 30))


def _error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        redraw.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    return err.strip()


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["{missing}"], "RUN_DIR='{missing}'"),
        (["{empty}"], "RUN_DIR='{empty}'"),
        (["{run}", "--format", "jpg"], "--format: invalid choice: 'jpg'"),
        (["{run}", "--animate", "avi"], "--animate: invalid choice: 'avi'"),
        (["{run}", "--animate", "--frames", "0"], "--frames=0"),
        (["{run}", "--animate", "--fps", "-2"], "--fps=-2.0"),
        (["{run}", "--animate", "--member", "3"], "--member=3"),
        (["{run}", "--member", "1"], "--member=1"),  # the figures draw it too: checked alike
        (["{run}", "--frames", "many"], "--frames: invalid int value: 'many'"),
        (["{run}", "--out", "{file}"], "--out='{file}'"),
        ([], "RUN_DIR"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(run_dir, tmp_path, capsys, args, named):
    (tmp_path / "empty").mkdir()
    (tmp_path / "file").write_text("")
    where = {"missing": tmp_path / "missing", "empty": tmp_path / "empty", "run": run_dir,
             "file": tmp_path / "file"}  # fmt: skip
    args = [a.format(**where) for a in args]
    err = _error(args, capsys)
    assert err.startswith("flockgp.plot: error: ") and named.format(**where) in err, err
    assert not (run_dir / "animation.gif").exists()


def test_the_command_line(tmp_path):
    """The module runs as a program: bad input exits 2 with one line."""
    cmd = [sys.executable, "-m", "flockgp.plot", str(tmp_path / "nope"), "--animate"]
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2
    assert bad.stderr.strip() == (
        f"flockgp.plot: error: RUN_DIR='{tmp_path / 'nope'}': no such directory"
    )


def _edit_json(name, change):
    def edit(d: Path):
        m = json.loads((d / name).read_text())
        change(m)
        (d / name).write_text(json.dumps(m))

    return edit


def _edit_trajectory(**arrays):
    def edit(d: Path):
        a = dict(np.load(d / "trajectory.npz"))
        a.update({k: v(a) if callable(v) else v for k, v in arrays.items()})
        np.savez(d / "trajectory.npz", **a)

    return edit


def _link_variant(d: Path):
    """compare/nominal moved out of the run dir, a link left in its place."""
    outside = d.parent / "victim" / "nominal"
    shutil.move(d / "compare" / "nominal", outside)
    (d / "compare" / "nominal").symlink_to(outside)


#: files read back that are not what they should be: one line naming the file, exit 2
CORRUPT = {
    "metrics.json a list": (lambda d: (d / "metrics.json").write_text("[]"), "metrics.json"),
    "metrics.json truncated": (lambda d: (d / "metrics.json").write_text('{"contr'), "metrics"),
    "compare a string": (_edit_json("metrics.json", lambda m: m.update(compare="x")), "compare"),
    "compare a path": (
        _edit_json("metrics.json", lambda m: m.update(compare={"../../victim": {}})),
        "not a variant name",
    ),
    "titles a list": (_edit_json("metrics.json", lambda m: m.update(titles=[1])), "titles"),
    "compare names the main run": (
        _edit_json("metrics.json", lambda m: m.update(compare={m["controller"]: {}})),
        "the main controller's name",
    ),
    "compare a link": (_link_variant, "compare/nominal is a link"),
    "q of 2 dims": (_edit_trajectory(q=np.zeros((3, 4))), "q has shape (3, 4)"),
    "zero records": (
        _edit_trajectory(**{k: (lambda a, k=k: a[k][:0]) for k in ("t", *PER_AGENT)}),
        "R >= 1",
    ),
    "edges out of range": (_edit_trajectory(edges=np.array([[0, 99], [1, 2]])), "edges"),
    "bound.npz truncated": (lambda d: open(d / "bound.npz", "r+b").truncate(100), "bound.npz"),
}


@pytest.mark.parametrize("case", sorted(CORRUPT))
def test_a_corrupt_run_file_is_one_line_naming_it(run_dir, tmp_path, capsys, case):
    edit, words = CORRUPT[case]
    victim = tmp_path / "victim"
    victim.mkdir()
    copy = shutil.copytree(run_dir, tmp_path / "run")
    edit(copy)
    before = file_tree(victim)
    err = _error([str(copy), "--out", str(tmp_path / "figs")], capsys)
    assert err.startswith(f"flockgp.plot: error: RUN_DIR='{copy}': ") and words in err, err
    assert file_tree(victim) == before  # nothing written outside


def test_an_out_that_cannot_be_written_is_one_line_and_exit_4(run_dir, capsys):
    with pytest.raises(SystemExit) as exc:
        redraw.main([str(run_dir), "--out", "/dev/null/x"])
    assert exc.value.code == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("flockgp.plot: error: /dev/null/x"), err


@pytest.mark.slow  # a batched run and two redraws
def test_the_figures_draw_the_member_asked_for(tmp_path):
    """A CLI run with viz.member=1 draws member 1 (its bands the batch's); flockgp.plot
    --member 1 redraws those pixels, and so does flockgp.plot alone (the run's member), where
    --member 0 draws other ones."""
    out = tmp_path / "run"
    run(["controller=nominal", "compare=[]", "sim.T=0.3", "sim.batch=2", "viz.member=1",
         "progress=false"], out)  # fmt: skip
    for member in (1, 0, None):  # None: the run's own
        again = tmp_path / f"m{member}"
        flag = [] if member is None else ["--member", str(member)]
        assert redraw.main([str(out), *flag, "--out", str(again)]) == 0
        for name in ("trajectories.png", "metrics.png"):
            same = np.array_equal(imread(out / "figures" / name), imread(again / "figures" / name))
            assert same is (member != 0), (name, member)
