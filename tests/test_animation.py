"""`quadblf animate`: body frame from the attitude, height = -z, bounds, frames of MP4 and GIF."""

import math

import numpy as np
import pytest

from quadblf import BLF, Backstepping, SimSettings, simulate
from quadblf.animation import body_axes, frame_times, make_figure, position_bounds
from quadblf.cli import main
from quadblf.model.constraints import Constraints

iio = pytest.importorskip("imageio.v2")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("anim") / "run"
    assert main(["simulate", "--controller", "blf", "--duration", "1.5", "--out", str(out)]) == 0
    return out


def test_body_axes_is_the_zyx_euler_rotation():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    for phi, theta, psi in rng.uniform(-1.2, 1.2, size=(20, 3)):
        expected = Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()
        np.testing.assert_allclose(body_axes(phi, theta, psi), expected, atol=1e-12)
    # a pure roll of +90 deg turns body y (right) into world +z (down)
    np.testing.assert_allclose(body_axes(math.pi / 2, 0, 0)[:, 1], [0, 0, 1], atol=1e-12)


def test_frame_times_cover_the_run_at_the_video_rate():
    t = frame_times(30.0, fps=15, speed=1.0)
    assert len(t) == 451 and t[0] == 0 and t[-1] == pytest.approx(30.0)
    np.testing.assert_allclose(np.diff(t), 1 / 15)
    t2 = frame_times(3.21, fps=10, speed=2.0)  # 0.2 s of flight per frame, then the end
    assert t2[-2] == pytest.approx(3.2) and t2[-1] == pytest.approx(3.21)
    with pytest.raises(ValueError, match="fps"):
        frame_times(1.0, fps=0)


def test_frame_shows_the_vehicle_at_its_height_and_its_body_frame():
    r = simulate(Backstepping(), settings=SimSettings(duration=2.0))
    anim = make_figure(r, arm=0.1)
    ax3 = anim.figure.axes[0]
    tq = 1.234
    anim.update(tq)
    i = int(np.searchsorted(r.t, tq, side="right")) - 1
    lines = ax3.lines
    trace = next(ln for ln in lines if ln.get_label() == "flown")
    xs, ys, hs = trace.get_data_3d()
    # the trace ends at the vehicle, drawn at height -z (the paper's z points down)
    assert (xs[-1], ys[-1], hs[-1]) == pytest.approx(
        (r.state("x")[i], r.state("y")[i], -r.state("z")[i])
    )
    assert np.all(hs <= 1e-9) and hs[-1] < -0.5  # z_d = 1 m is below the start
    R = body_axes(r.state("phi")[i], r.state("theta")[i], r.state("psi")[i])
    thrust_up = -R[:, 2] * np.array([1, 1, -1])  # -body z, shown with height up
    segments = [np.array(ln.get_data_3d()).T for ln in lines if len(ln.get_data_3d()[0]) == 2]
    p = np.array([xs[-1], ys[-1], hs[-1]])
    assert any(
        np.allclose(s[1] - s[0], 0.1 * thrust_up, atol=1e-12) and np.allclose(s[0], p)
        for s in segments
    )
    assert thrust_up[2] > 0.99  # nearly level: thrust points up on the screen
    time_text = [t.get_text() for t in ax3.texts]
    assert any(f"t = {r.t[i]:5.2f} s" in s for s in time_text)


def test_bounds_box_around_the_reference_when_in_view(run_dir):
    from quadblf.results.result import load_result

    r = load_result(run_dir)
    c, label = position_bounds(r)
    assert label.startswith("BLF") and c == Constraints()  # the run's own bounds (the paper's)
    anim = make_figure(r)
    # the paper's 5/5/3 m bounds are far larger than a 1.5-s flight: stated, not drawn
    assert not anim.info["box_in_view"]
    assert any("outside the view" in t.get_text() for t in anim.figure.axes[0].texts)
    tight = simulate(
        BLF(gains="paper", constraints=Constraints(x=0.4, y=0.4, z=(-1.5, 0.3))),  # e_z(0) = -1 m
        settings=SimSettings(duration=1.5),
    )
    anim = make_figure(tight)
    assert anim.info["box_in_view"]
    anim.update(1.0)
    i = int(np.searchsorted(tight.t, 1.0, side="right")) - 1
    box = [ln for ln in anim.figure.axes[0].lines if ln.get_color() == "tab:purple"]
    pts = np.concatenate([np.array(ln.get_data_3d()).T for ln in box])
    ref = np.array([tight.ref("x_d")[i], tight.ref("y_d")[i], -tight.ref("z_d")[i]])
    # e_z in [-1.5, 0.3] (z down) is a height band [ref - 0.3, ref + 1.5]
    np.testing.assert_allclose(pts.min(0), ref + [-0.4, -0.4, -0.3], atol=1e-12)
    np.testing.assert_allclose(pts.max(0), ref + [0.4, 0.4, 1.5], atol=1e-12)


def test_animate_writes_a_playable_mp4_and_gif(run_dir, tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    mp4 = tmp_path / "flight.mp4"
    assert main(["animate", str(run_dir), "--out", str(mp4), "--fps", "10"]) == 0
    with iio.get_reader(mp4, format="FFMPEG") as reader:
        assert reader.get_meta_data()["codec"] == "h264"
        frames = [f for f in reader]  # noqa: C416 (list() asks the reader for an infinite length)
    assert len(frames) == len(frame_times(1.5, fps=10)) == 16
    assert frames[0].shape == (540, 960, 3)
    # the vehicle moves and the cursor advances: first and last frames differ
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5
    assert frames[0].std() > 10  # not a blank frame
    gif = tmp_path / "flight.gif"
    assert main(["animate", str(run_dir), "--out", str(gif), "--fps", "5", "--dpi", "50"]) == 0
    g = iio.mimread(gif)
    assert len(g) == len(frame_times(1.5, fps=5)) and g[0].shape[:2] == (270, 480)


def test_animate_refuses_a_wrong_folder_or_suffix(run_dir, tmp_path, capsys):
    assert main(["animate", str(tmp_path)]) == 2
    assert main(["animate", str(run_dir), "--out", str(tmp_path / "x.avi")]) == 2
    assert not (tmp_path / "x.avi").exists()
    assert "--out" in capsys.readouterr().err


def test_blitted_frames_equal_full_redraws():
    # a frame draws only the moving artists over the kept picture of the rest; a full
    # redraw of the same figure (nothing animated) at the same time is the reference
    r = simulate(Backstepping(), settings=SimSettings(duration=2.0))
    anim = make_figure(r, dpi=40)
    times = (0.0, 0.7, 1.234, 2.0)
    blitted = [anim.frame(t) for t in times]
    for artist in anim.moving:
        artist.set_animated(False)
    canvas = anim.figure.canvas
    for t, got in zip(times, blitted, strict=True):
        anim.update(t)
        canvas.draw()
        full = np.asarray(canvas.buffer_rgba())[..., :3]
        assert got.shape == full.shape == (216, 384, 3)
        differs = np.any(got != full, axis=-1)
        # drawing order may differ where a moving artist crosses a legend: a few pixels
        assert differs.mean() < 0.002, (t, differs.mean())
    # and the frames do move: the vehicle, the trace and the cursors
    assert np.any(blitted[0] != blitted[-1], axis=-1).mean() > 0.005


def test_gif_frames_keep_the_rendered_pixels(tmp_path):
    from quadblf.animation import write_animation

    r = simulate(Backstepping(), settings=SimSettings(duration=1.0))
    path = write_animation(r, tmp_path / "a.gif", fps=4, dpi=40)
    frames = iio.mimread(path)
    times = frame_times(1.0, fps=4)
    assert len(frames) == len(times) == 5
    anim = make_figure(r, dpi=40)
    for t, f in zip(times, frames, strict=True):
        # one shared 256-colour palette, no dithering: nearly every pixel exact
        err = np.abs(f[..., :3].astype(int) - anim.frame(float(t)).astype(int))
        assert err.mean() < 1.0 and np.mean(err.max(-1) > 24) < 0.01
    assert not list(tmp_path.glob(".a.gif.*"))  # the temporary file was renamed


def test_the_clock_never_reads_minus_zero():
    from quadblf.animation import _clock_text

    assert _clock_text(0.0, -0.001) == "t =  0.00 s\nheight 0.00 m"
    assert _clock_text(1.5, -0.006) == "t =  1.50 s\nheight -0.01 m"
    assert _clock_text(12.25, 1.0) == "t = 12.25 s\nheight 1.00 m"


def test_animations_get_the_mode_of_every_other_output(run_dir, tmp_path):
    # the temporary file an animation is rendered into is created 0600 (mkstemp); the
    # published GIF and MP4 must have the mode of a new file, as every other output
    import os
    import stat

    from quadblf.animation import write_animation
    from quadblf.files import write_text_atomic
    from quadblf.results.result import load_result

    umask = os.umask(0o022)
    os.umask(umask)
    expected = 0o666 & ~umask
    write_text_atomic(tmp_path / "table.md", "x\n")
    assert stat.S_IMODE((tmp_path / "table.md").stat().st_mode) == expected
    r = load_result(run_dir)
    suffixes = [".gif"]
    try:
        import imageio_ffmpeg  # noqa: F401

        suffixes.append(".mp4")
    except ImportError:
        pass
    for suffix in suffixes:
        path = write_animation(r, tmp_path / f"flight{suffix}", fps=2, dpi=20)
        assert stat.S_IMODE(path.stat().st_mode) == expected, suffix
    assert not list(tmp_path.glob(".flight*"))  # no temporary file left


def _hovering_far_away(duration: float = 2.0):
    """A run whose U1 settles to 0.618 N within 1e-5 N, flown 1 km from the origin."""
    import dataclasses

    from quadblf._names import REF_NAMES, STATE_NAMES

    r = simulate(Backstepping(), settings=SimSettings(duration=duration))
    u = r.u.copy()
    u[:, 0] = 0.618 + 1e-5 * np.sin(7.0 * r.t)
    x, ref = r.x.copy(), r.reference.copy()
    x[:, STATE_NAMES.index("x")] += 1000.0
    ref[:, REF_NAMES.index("x_d")] += 1000.0
    return dataclasses.replace(r, u=u, u_applied=u, x=x, reference=ref)


def test_no_axis_writes_its_ticks_as_an_offset():
    # matplotlib's default would label the U1 panel "1e-5+6.18e-1" and the 3-D x axis
    # "+1e3": every tick must read as the value it marks
    r = _hovering_far_away()
    anim = make_figure(r, dpi=40)
    anim.frame(1.0)
    for ax in anim.figure.axes:
        for axis in (ax.xaxis, ax.yaxis, getattr(ax, "zaxis", None)):
            if axis is not None:
                assert axis.get_major_formatter().get_offset() == "", (ax, axis)
    x_ticks = [t.get_text() for t in anim.figure.axes[0].xaxis.get_majorticklabels()]
    assert any(t.startswith("1000") for t in x_ticks), x_ticks
    # a U1 constant to 1e-5 N is a flat line with ticks of a few digits, not a wave
    # magnified to the sixth decimal
    u1 = anim.figure.axes[-1]
    assert u1.get_ylabel() == "U1 (N)"
    labels = [t.get_text() for t in u1.get_yticklabels() if t.get_text()]
    assert labels and max(len(s) for s in labels) <= 4, labels


@pytest.mark.parametrize("size", [{}, "report"])
def test_no_label_overlaps_a_tick_label_or_another_text(size, monkeypatch):
    # every text drawn (axis labels, tick labels of the 3-D and the 2-D axes, legends,
    # the clock) is measured where it is drawn: 3-D tick labels are placed while drawing
    from matplotlib.text import Text

    from quadblf.experiments.report import ANIMATION_SETTINGS

    kwargs = {}
    if size == "report":
        kwargs = {k: ANIMATION_SETTINGS[k] for k in ("width", "height", "dpi")}
    drawn = {}  # the last place each text was drawn
    original = Text.draw

    def record(self, renderer):
        original(self, renderer)
        if self.get_visible() and self.get_text().strip():
            drawn[id(self)] = (self.get_text(), self.get_window_extent(renderer))

    monkeypatch.setattr(Text, "draw", record)
    for ctrl, duration in ((Backstepping(), 5.0), (BLF(), 30.0)):
        anim = make_figure(simulate(ctrl, settings=SimSettings(duration=duration)), **kwargs)
        drawn.clear()
        anim.frame(1.0)
        texts = list(drawn.values())
        assert any(s == "height −z (m)" for s, _ in texts)
        clashes = [
            (a, b)
            for i, (a, box_a) in enumerate(texts)
            for b, box_b in texts[i + 1 :]
            if box_a.overlaps(box_b)
        ]
        assert not clashes, (ctrl.name, clashes)
