"""Animations: the GIF (and MP4, where ffmpeg is) opens with the frame count, frame size and
frame rate asked for, stays under 10 MB at the defaults, draws predicted forces only where a
model runs, and refuses bad input; the frames are picked evenly (against exact arithmetic)."""

from __future__ import annotations

import io
from fractions import Fraction

import numpy as np
import pytest
from matplotlib import animation
from PIL import Image

from flockgp.artifacts import trajectory_arrays
from flockgp.errors import ParameterError
from flockgp.run import compose, run_variants
from flockgp.viz import AnimationFormat, View, VizConfig, animation_panels, frame_indices
from flockgp.viz import animation as anim

#: one worker runs the module: its module fixture is made once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("animation")

#: the tetra at T = 2 s, learning beside nominal, recorded every 10 steps: 201 records
OVERRIDES = ["experiment=tetra", "sim.T=2", "compare=[nominal]", "figures=false", "gp.budget=40"]
#: tab:cyan, the predicted force's colour; no blend of the other drawn colours (the agents'
#: tab10 blue, orange, green, red; grey, black, white) comes within 12 of it
CYAN = np.array([23, 190, 207])


@pytest.fixture(scope="module")
def results():
    runs = run_variants(compose(OVERRIDES))
    return {name: runs[name].result for name in animation_panels(runs)}


def _frames(path) -> tuple[Image.Image, int]:
    im = Image.open(path)
    return im, im.n_frames


class _Recorder(animation.PillowWriter):
    """PillowWriter that also keeps each frame as drawn, before the GIF's palette (which moves
    colours): the figure it is handed, saved as RGBA."""

    frames: list[np.ndarray] = []

    def grab_frame(self, **kwargs):
        buf = io.BytesIO()
        self.fig.savefig(buf, format="rgba", dpi=self.dpi)
        w, h = self.frame_size
        self.frames.append(np.frombuffer(buf.getvalue(), np.uint8).reshape(h, w, 4)[..., :3])
        super().grab_frame(**kwargs)


@pytest.mark.parametrize(("records", "frames"), [(201, 120), (2001, 120), (10, 10), (7, 3),
                                                 (5, 1), (101, 120), (3, 50)])  # fmt: skip
def test_frames_are_spread_evenly(records, frames):
    want = min(frames, records)
    if want == 1:
        ref = [0]
    else:  # k (R - 1) / (F - 1), rounded half up, in exact arithmetic
        ref = [int(Fraction(k * (records - 1), want - 1) + Fraction(1, 2)) for k in range(want)]
    got = frame_indices(records, frames)
    assert got.tolist() == ref
    assert len(set(ref)) == len(ref) and ref[0] == 0 and (want == 1 or ref[-1] == records - 1)


def test_panels_put_nominal_beside_the_main_run():
    assert animation_panels(["learning", "known", "nominal"]) == ["learning", "nominal"]
    assert animation_panels(["learning", "known"]) == ["learning"]
    assert animation_panels(["nominal"]) == ["nominal"]


@pytest.mark.slow
def test_gif_at_the_defaults_opens_and_stays_small(results, tmp_path):
    path = anim.animate(results, tmp_path / "animation.gif", title="tetra")
    im, n = _frames(path)
    assert n == 120  # 201 records, the default 120 frames
    assert im.size == (2 * 384, 400)  # two panels of 4.8 x 5 inches at 80 dpi
    assert im.info["duration"] == 50  # 20 fps
    assert path.stat().st_size < 10 * 2**20
    assert sorted(p.name for p in tmp_path.iterdir()) == ["animation.gif"]  # no temporary left


@pytest.mark.parametrize(("frames", "fps", "dpi", "view"),
                         [pytest.param(7, 5.0, 40, "follow", marks=pytest.mark.slow),
                          (4, 10.0, 30, "shared")])  # fmt: skip
def test_gif_follows_its_arguments(results, tmp_path, frames, fps, dpi, view):
    path = anim.animate(results, tmp_path / "a.gif", frames=frames, fps=fps, dpi=dpi, view=view)
    im, n = _frames(path)
    assert n == frames
    assert im.size == (round(2 * 4.8 * dpi), round(5.0 * dpi))
    assert im.info["duration"] == int(1000 / fps)


def test_fewer_records_than_frames_gives_every_record(results, tmp_path):
    arrays = {name: trajectory_arrays(r) for name, r in results.items()}
    for a in arrays.values():
        for k in ("t", "q", "v", "u", "f_true", "f_pred", "f_std"):
            a[k] = a[k][:6]
    _, n = _frames(anim.animate(arrays, tmp_path / "a.gif", frames=120, dpi=30))
    assert n == 6


def test_a_run_that_stopped_early_holds_its_last_record(results, tmp_path, monkeypatch):
    """The nominal run cut at record 60 of 201: its panel stays as it was from then on, while
    the learning panel moves on (frames at records 0, 40, ..., 200)."""
    arrays = {name: trajectory_arrays(r) for name, r in results.items()}
    for k in ("t", "q", "v", "u", "f_true", "f_pred", "f_std"):
        arrays["nominal"][k] = arrays["nominal"][k][:61]
    monkeypatch.setattr(animation, "PillowWriter", _Recorder)
    monkeypatch.setattr(_Recorder, "frames", [])
    anim.animate(arrays, tmp_path / "a.gif", frames=6, dpi=40)
    frames = _Recorder.frames
    top, half = int(0.15 * frames[0].shape[0]), frames[0].shape[1] // 2  # below the time
    left = [f[top:, :half] for f in frames]  # the learning panel (the main run, first)
    right = [f[top:, half:] for f in frames]  # the nominal one
    assert all(np.array_equal(right[2], x) for x in right[3:])  # records 80.. : held at 60
    assert not np.array_equal(right[1], right[2])  # 40 -> 60 still moved
    assert all(not np.array_equal(a, b) for a, b in zip(left, left[1:], strict=False))


def test_trajectory_arrays_and_results_draw_the_same(results, tmp_path):
    arrays = {name: trajectory_arrays(r) for name, r in results.items()}
    a = anim.animate(results, tmp_path / "a.gif", frames=3, dpi=30, title="x")
    b = anim.animate(arrays, tmp_path / "b.gif", frames=3, dpi=30, title="x")
    assert a.read_bytes() == b.read_bytes()


def _cyan_counts(runs, path, monkeypatch) -> list[tuple[int, int]]:
    """Per frame, the tab:cyan pixels of the left and right halves, as drawn."""
    monkeypatch.setattr(animation, "PillowWriter", _Recorder)
    monkeypatch.setattr(_Recorder, "frames", [])
    anim.animate(runs, path, frames=6)
    counts = []
    for frame in _Recorder.frames:
        near = np.linalg.norm(frame.astype(int) - CYAN, axis=-1) < 12
        half = frame.shape[1] // 2
        counts.append((int(near[:, :half].sum()), int(near[:, half:].sum())))
    return counts


def test_predicted_force_only_where_a_model_runs(results, tmp_path, monkeypatch):
    """tab:cyan (predicted f_hat + mu: arrows and legend) is in the learning panel only, in
    every frame, and moves with the arrows; the nominal law has no model (f_pred = 0), nor
    has the learning run once its f_pred is zeroed."""
    assert not np.any(results["nominal"].f_pred.numpy())
    counts = _cyan_counts(results, tmp_path / "a.gif", monkeypatch)
    assert len(counts) == 6
    assert all(left > 10 and right == 0 for left, right in counts), counts
    assert len({left for left, _ in counts}) > 1  # not the legend alone
    arrays = {name: trajectory_arrays(r) for name, r in results.items()}
    arrays["learning"]["f_pred"] = np.zeros_like(arrays["learning"]["f_pred"])
    assert _cyan_counts(arrays, tmp_path / "b.gif", monkeypatch) == [(0, 0)] * 6


def test_mp4_opens(results, tmp_path):
    ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="mp4 needs the imageio-ffmpeg extra")
    path = anim.animate(results, tmp_path / "a.mp4", frames=12, fps=10)
    count, secs = ffmpeg.count_frames_and_secs(str(path))
    assert count == 12 and secs == pytest.approx(1.2, abs=0.05)
    meta = next(ffmpeg.read_frames(str(path)))
    assert tuple(meta["size"]) == (768, 400)


@pytest.mark.parametrize(
    ("kwargs", "param"),
    [
        ({"path": "a.avi"}, "path"),
        ({"path": "a.gif", "format": "mp4"}, "path"),
        ({"format": "webm"}, "format"),
        ({"frames": 0}, "frames"),
        ({"frames": 2.5}, "frames"),
        ({"fps": -1}, "fps"),
        ({"dpi": 0}, "dpi"),
        ({"member": 1}, "member"),
        ({"view": "top"}, "view"),
    ],
)
def test_bad_arguments_name_themselves(results, tmp_path, kwargs, param):
    kwargs = {"path": "a.gif", **kwargs}
    path = tmp_path / kwargs.pop("path")
    with pytest.raises(ParameterError) as err:
        anim.animate(results, path, **kwargs)
    assert err.value.param == param
    assert not path.exists()


def test_mp4_without_ffmpeg_is_bad_input(results, tmp_path, monkeypatch):
    monkeypatch.setattr(anim, "ffmpeg_path", lambda: None)
    with pytest.raises(ParameterError) as err:
        anim.animate(results, tmp_path / "a.mp4")
    assert (err.value.param, err.value.value) == ("format", "mp4")


def test_viz_defaults():
    """The config's defaults: 120 frames at 20 fps (6 s), a GIF at 80 dpi, member 0."""
    cfg = VizConfig()
    assert (cfg.animate, cfg.frames, cfg.fps, cfg.dpi, cfg.member) == (False, 120, 20.0, 80, 0)
    assert (cfg.format, cfg.view) == (AnimationFormat.gif, View.follow)


@pytest.mark.parametrize(
    ("key", "value"),
    [("frames", 0), ("frames", "many"), ("fps", 0), ("fps", float("inf")), ("dpi", -3),
     ("member", -1), ("member", True), ("format", "avi"), ("view", "side")],
)  # fmt: skip
def test_viz_config_refuses(key, value):
    with pytest.raises(ParameterError) as err:
        VizConfig(**{key: value})
    assert err.value.param == key


@pytest.mark.parametrize(
    ("names", "shown", "want"),
    [
        (["learning", "known", "nominal"], ["learning", "nominal"], "learning vs nominal"),
        (["learning", "known"], ["learning"], "learning"),
    ],
)
def test_the_title_names_the_panels_drawn(names, shown, want):
    title = f"graph tetra, disturbance tetra: {names[0]} vs {', '.join(names[1:])}; rbf kernel; T"
    assert anim.drawn_title(title, names, shown) == (
        f"graph tetra, disturbance tetra: {want}; rbf kernel; T"
    )


@pytest.mark.parametrize(("sv", "sf", "model"), [(2.0, 0.5, True), (1.3, None, False)])
def test_the_legend_says_what_an_arrow_stands_for(sv, sf, model):
    """Plain scales: what an arrow as long as an edge (the largest d_k) stands for."""
    from matplotlib.figure import Figure

    ax = Figure().add_subplot()
    anim._legend(ax, sv, sf, model, ref=300.0)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[0].startswith("agents")
    assert f"velocity (an edge-long arrow: {300 / sv:.3g} length/s)" in labels
    assert any(x.startswith("real force") for x in labels) == (sf is not None)
    if sf is not None:
        assert f"real force (an edge-long arrow: {300 / sf:.3g} length/s^2)" in labels
    assert any(x.startswith("predicted force") for x in labels) == model
