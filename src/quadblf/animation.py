"""The flight in 3-D: an animation of a run, written as MP4 (imageio-ffmpeg) or GIF.

Each frame shows, on the left, the vehicle's body frame (its three axes and
the rotor arms, from the attitude), the reference path, the trace flown so
far and the box of the position bounds around the current reference point
(or, where that box is far larger than the flight, a note giving its size);
on the right, the position errors, the tilt and the heave force over the
whole run with a cursor at the frame's time. The paper's z axis points down:
everything is drawn with height ``h = -z`` upwards.

Nothing is written unless :func:`write_animation` is called; the frames are
built on a :class:`matplotlib.figure.Figure` with the Agg canvas (no display).
The figure is drawn in full once; each frame then restores that picture and
draws only what moves (the vehicle, the trace, the bound box, the clock and
the time cursors: blitting), about thirty times cheaper than a full redraw,
whose axes, ticks, legends and 3-D panes take ~0.3 s a frame. MP4 is encoded
by the ffmpeg binary that ``imageio-ffmpeg`` ships (``pip install
"quadblf[video]"``), fed the frames through ``imageio_ffmpeg.write_frames``;
GIF needs only Pillow.
"""

from __future__ import annotations

import errno
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator, ScalarFormatter

from ._names import AXES
from .errors import ConfigError, is_number
from .model.constraints import PAPER_CONSTRAINTS, Constraints
from .plots import _thin
from .results.result import SimResult

__all__ = [
    "body_axes",
    "frame_times",
    "frame_count",
    "check_animation",
    "MAX_FRAMES",
    "MAX_GIF_BYTES",
    "position_bounds",
    "AnimationFigure",
    "make_figure",
    "write_animation",
]


def body_axes(phi: float, theta: float, psi: float) -> np.ndarray:
    """The body frame's axes in the world frame of the paper (z down), as columns.

    ``R = Rz(psi) Ry(theta) Rx(phi)`` (Z-Y-X Euler angles, eq. 1): column
    ``k`` is body axis ``k`` (x forward, y right, z down) in world
    coordinates.

    Parameters
    ----------
    phi, theta, psi : float
        Roll, pitch, yaw (rad).

    Returns
    -------
    numpy.ndarray
        ``(3, 3)`` rotation matrix.
    """
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


MAX_FRAMES = 100_000
"""Most frames an animation may have (about two hours of video at 15 fps, an hour or more
of rendering): ``--fps 100000`` asked for 200,001, ``--speed 1e-9`` for 4.5e11."""
MAX_GIF_BYTES = 4e9
"""Most memory (B) a GIF's frames may take: Pillow writes a GIF from every frame at once
(RGB and palette, 4 bytes a pixel); an MP4 is encoded frame by frame."""


def _check_rates(fps: Any, speed: Any, fields: tuple[str, str]) -> tuple[float, float]:
    if not is_number(fps) or not (fps > 0 and math.isfinite(fps)):
        raise ConfigError(fields[0], fps, "> 0 (frames per second)")
    if not is_number(speed) or not (speed > 0 and math.isfinite(speed)):
        raise ConfigError(fields[1], speed, "> 0 (simulated seconds per video second)")
    return float(fps), float(speed)


def frame_count(
    t_end: float, *, fps: float, speed: float = 1.0, fields: tuple[str, str] = ("fps", "speed")
) -> float:
    """How many frames :func:`frame_times` gives, computed without making them.

    A float (it may be far beyond any array: ``speed = 1e-9``); ``fields`` name
    ``fps`` and ``speed`` in an error (the CLI's ``--fps``, ``--speed``).
    """
    fps, speed = _check_rates(fps, speed, fields)
    ratio = t_end * fps / speed  # the frames beyond the first
    if not math.isfinite(ratio) or ratio > 2.0**52:
        return math.inf
    step = speed / fps
    n = math.floor(t_end / step + 1e-9)
    return float(n + 1 + (n * step < t_end - 1e-9))


def check_animation(
    t_end: float,
    *,
    fps: float,
    speed: float,
    gif: bool,
    dpi: float,
    width: float = 9.6,
    height: float = 5.4,
    fields: tuple[str, str, str] = ("fps", "speed", "dpi"),
) -> int:
    """The frame count of an animation, checked before anything is drawn.

    At most :data:`MAX_FRAMES` frames and, for a GIF (``gif``), at most
    :data:`MAX_GIF_BYTES` (and this machine's memory) of frames held at once;
    ``dpi`` in 10-1000. ``fields`` name fps, speed and dpi in an error (the CLI's
    ``--fps``, ``--speed``, ``--dpi``).

    Returns
    -------
    int
        The number of frames.

    Raises
    ------
    ConfigError
        Naming ``fields[1]`` (speed) if it is below 1, else ``fields[0]`` (fps).
    """
    from .budget import check_memory

    if not is_number(dpi) or not (10 <= dpi <= 1000):
        raise ConfigError(fields[2], dpi, "10 to 1000 (pixels per inch)")
    n = frame_count(t_end, fps=fps, speed=speed, fields=fields[:2])
    name, value = (fields[1], speed) if speed < 1.0 else (fields[0], fps)
    fix = f"a lower {fields[0]} or a higher {fields[1]}"
    if n > MAX_FRAMES:
        raise ConfigError(
            name,
            value,
            f"at most {MAX_FRAMES} frames, but {t_end:g} s of flight at {fields[0]} {fps:g} "
            f"and {fields[1]} {speed:g} make {n:.4g}: {fix}",
        )
    if gif:
        pixels = float(round(width * dpi)) * float(round(height * dpi))
        check_memory(
            name,
            value,
            4.0 * pixels * n,
            what=f"a GIF of {int(n)} frames of {round(width * dpi)} x {round(height * dpi)}",
            fix=f"{fix}, a lower {fields[2]}, or an .mp4",
            limit=MAX_GIF_BYTES,
            limit_name="MAX_GIF_BYTES",
        )
    return int(n)


def frame_times(t_end: float, *, fps: float, speed: float = 1.0) -> np.ndarray:
    """The simulated times shown by the frames: ``speed`` seconds of flight per second of video.

    Parameters
    ----------
    t_end : float
        Last simulated time (s).
    fps : float
        Frames per second of the video (> 0).
    speed : float
        Simulated seconds per video second (> 0).

    Returns
    -------
    numpy.ndarray
        ``0, speed/fps, ...`` up to ``t_end``, with ``t_end`` itself last.
    """
    if frame_count(t_end, fps=fps, speed=speed) > MAX_FRAMES:  # before allocating them
        raise ConfigError("fps", fps, f"at most {MAX_FRAMES} frames (check_animation)")
    step = speed / fps
    n = int(math.floor(t_end / step + 1e-9))
    times = np.arange(n + 1) * step
    if times[-1] < t_end - 1e-9:
        times = np.append(times, t_end)
    return times


def position_bounds(result: SimResult) -> tuple[Constraints, str]:
    """The position bounds to draw: the BLF controller's own, else the paper's.

    Returns
    -------
    (Constraints, str)
        The bounds and a label saying whose they are.
    """
    ctrl = result.settings.get("controller", {})
    if isinstance(ctrl.get("constraints"), dict):
        return Constraints.from_dict(ctrl["constraints"]), "BLF position bounds"
    return PAPER_CONSTRAINTS, "paper's position bounds (not used by this controller)"


_BOX_EDGES = [
    (0, 1), (1, 3), (3, 2), (2, 0),
    (4, 5), (5, 7), (7, 6), (6, 4),
    (0, 4), (1, 5), (2, 6), (3, 7),
]  # fmt: skip


@dataclass
class AnimationFigure:
    """A figure of a run and the function that sets it to a time.

    Attributes
    ----------
    figure : Figure
        The figure (Agg canvas).
    update : callable
        ``update(t)`` sets the moving artists to the state at simulated time
        ``t`` (s); nothing is drawn.
    info : dict
        What the figure shows: the bounds' label, whether the bound box is
        drawn (``box_in_view``), the arm length used for the body frame (m).
    moving : list of Artist
        The artists that ``update`` changes (animated: a full draw of the
        figure leaves them out; :meth:`frame` draws them over the rest).
    """

    figure: Figure
    update: Callable[[float], None]
    info: dict[str, Any]
    moving: list[Any] = field(default_factory=list)
    _background: Any = None

    def frame(self, time: float) -> np.ndarray:
        """The picture at simulated time ``time`` (s), as RGB pixels.

        The first call draws the whole figure except the moving artists and
        keeps that picture; every call restores it, sets the moving artists
        to ``time`` and draws only them (blitting).

        Returns
        -------
        numpy.ndarray
            ``(height, width, 3)`` uint8 array (a copy), at the figure's dpi.
        """
        canvas = self.figure.canvas
        if not isinstance(canvas, FigureCanvasAgg):
            raise TypeError("AnimationFigure.frame needs the figure on an Agg canvas")
        if self._background is None:
            canvas.draw()
            self._background = canvas.copy_from_bbox(self.figure.bbox)
        self.update(time)
        canvas.restore_region(self._background)
        for artist in self.moving:
            self.figure.draw_artist(artist)
        return np.array(canvas.buffer_rgba())[..., :3]


def _clock_text(t: float, height: float) -> str:
    """The animation's clock: time and height, to 0.01 (a height just below zero
    reads ``0.00``, not ``-0.00``)."""
    h = round(float(height), 2) + 0.0  # -0.0 + 0.0 is 0.0
    return f"t = {t:5.2f} s\nheight {h:.2f} m"


LABELPAD_3D = {"x": 6.0, "y": 6.0, "z": 3.0}
"""Space (points) between each 3-D axis's tick labels and its label: x and y, drawn
slanted, need more; the upright z label, beside the right-hand panels, less."""

MIN_SPANS = (0.01, 1.0, 0.05)
"""Smallest height of the error (m), tilt (deg) and U1 (N) panels: a series nearly
constant (a settled hover: U1 = 0.618 N within 1e-5) is drawn as the flat line it is,
with ticks of a few digits, not magnified into a wave labelled to the sixth decimal."""


def _widen(ax: Any, span: float) -> None:
    """Widen ``ax``'s y range about its middle to at least ``span``."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - 0.5 * span, mid + 0.5 * span)


def _no_offset(ax: Any) -> None:
    """Tick labels of ``ax`` as plain values, never an offset (``1e-5+6.18e-1``) or a
    multiplier written apart from them, on each of its axes (x, y and, in 3-D, z)."""
    for name in ("xaxis", "yaxis", "zaxis"):
        axis = getattr(ax, name, None)
        if axis is not None and isinstance(axis.get_major_formatter(), ScalarFormatter):
            axis.set_major_formatter(ScalarFormatter(useOffset=False))
            axis.get_major_formatter().set_scientific(False)


def make_figure(
    result: SimResult,
    *,
    width: float = 9.6,
    height: float = 5.4,
    dpi: float = 100.0,
    arm: float | None = None,
) -> AnimationFigure:
    """Build the animation's figure for ``result``; nothing is written.

    Parameters
    ----------
    result : SimResult
        The run (from :func:`quadblf.simulate` or :func:`quadblf.results.result.load_result`).
    width, height : float
        Figure size (inches); at 100 dpi 960 x 540 pixels.
    dpi : float
        Pixels per inch of the frames (:meth:`AnimationFigure.frame`).
    arm : float, optional
        Length (m) of the drawn body axes and arms; default a fifth of the
        flight's extent (the Mambo's 6-cm arm would be invisible).

    Returns
    -------
    AnimationFigure
    """
    scene = _scene(result, arm)
    fig = Figure(figsize=(width, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(3, 2, width_ratios=(1.35, 1.0))
    trace, body, arms, box, clock = _draw_3d(fig, grid[:, 0], scene)
    cursors = _draw_panels(fig, [grid[i, 1] for i in range(3)], result)
    for ax in fig.axes:
        _no_offset(ax)
    status = "" if result.success else f" — {result.message}"
    name = result.settings.get("controller", {}).get("controller", "run")
    fig.suptitle(f"{name}{status}", fontsize=9)
    moving = [trace, *body, arms, *box, clock, *cursors]
    update = _updater(result, scene, trace, body, arms, box, clock, cursors)
    for artist in moving:
        artist.set_animated(True)
    update(0.0)
    fig.canvas.draw()  # lay out once (constrained); frames then only move artists
    fig.set_layout_engine("none")
    info = {
        "bounds_label": scene.bounds_label,
        "box_in_view": scene.box_in_view,
        "arm": scene.arm_len,
    }
    return AnimationFigure(fig, update, info, moving)


_BODY_COLOURS = ("tab:red", "tab:green", "tab:blue")
"""Body x, body y and thrust in the 3-D panel; e_x, e_y, e_z in the error panel."""


@dataclass(frozen=True)
class _Scene:
    """What the 3-D panel shows of a run: positions and reference as x, y and height
    ``h = -z`` (m), the view (its centre and half width), the arm length, the position
    bounds ``[lower, upper]`` of the errors in x, y and height, and ``k``: the stride of
    the drawn reference path and trace."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    h: np.ndarray
    xd: np.ndarray
    yd: np.ndarray
    hd: np.ndarray
    center: np.ndarray
    half: float
    arm_len: float
    bounds_label: str
    bx: np.ndarray
    by: np.ndarray
    bh: np.ndarray
    box_in_view: bool
    k: int


def _scene(result: SimResult, arm: float | None) -> _Scene:
    """The :class:`_Scene` of ``result`` (``arm``: as :func:`make_figure`'s)."""
    t = result.t
    if t.size < 2:
        raise ConfigError("result", f"{t.size} samples", "a run with at least two samples")
    x, y, h = result.state("x"), result.state("y"), -result.state("z")
    xd, yd, hd = result.ref("x_d"), result.ref("y_d"), -result.ref("z_d")
    pts = np.concatenate([np.stack([x, y, h], 1), np.stack([xd, yd, hd], 1)])
    lo, hi = pts.min(0), pts.max(0)
    extent = float(max(np.max(hi - lo), 0.5))
    center = 0.5 * (lo + hi)
    half = 0.6 * extent
    arm_len = arm if arm is not None else 0.2 * extent
    bounds, bounds_label = position_bounds(result)
    b = bounds.bounds()
    # [lower, upper] of the errors actual - desired, per displayed axis (x, y, h = -z)
    bx, by, bz = b[AXES.index("x")], b[AXES.index("y")], b[AXES.index("z")]
    bh = np.array([-bz[1], -bz[0]])  # an error of +e in z is -e in height
    box_in_view = max(bx[1] - bx[0], by[1] - by[0], bh[1] - bh[0]) <= 3.0 * extent
    if box_in_view:
        m = max(half, 0.55 * float(max(bx[1] - bx[0], by[1] - by[0], bh[1] - bh[0])))
        half = m
    k = max(1, t.size // 3000)
    return _Scene(
        t, x, y, h, xd, yd, hd, center, half, arm_len, bounds_label, bx, by, bh, box_in_view, k
    )


def _draw_3d(fig: Figure, where: Any, s: _Scene) -> tuple[Any, list[Any], Any, list[Any], Any]:
    """The 3-D panel at ``where`` of ``fig``: the reference path, the axes, the legend;
    its moving artists (the trace, the body axes, the arms, the bound box, the clock)."""
    ax3 = fig.add_subplot(where, projection="3d")
    # a little smaller than its box: the 3-D tick and axis labels, which the layout does
    # not see, stay clear of the panels on the right
    ax3.set_box_aspect(None, zoom=0.88)
    k, xd, yd, hd = s.k, s.xd, s.yd, s.hd
    ax3.plot(xd[::k], yd[::k], hd[::k], "k--", lw=0.9, label="reference path")
    (trace,) = ax3.plot([], [], [], color="tab:orange", lw=1.4, label="flown")
    colors = _BODY_COLOURS
    body = [ax3.plot([], [], [], color=c, lw=2.2)[0] for c in colors]
    arms = ax3.plot([], [], [], color="0.2", lw=3.0, solid_capstyle="round")[0]
    box = [ax3.plot([], [], [], color="tab:purple", lw=0.8, alpha=0.7)[0] for _ in _BOX_EDGES]
    bx, by, bh, center, half = s.bx, s.by, s.bh, s.center, s.half
    if s.box_in_view:
        box[0].set_label(s.bounds_label)
    else:
        sizes = f"x {bx[0]:g}…{bx[1]:g} m, y {by[0]:g}…{by[1]:g} m, height {bh[0]:g}…{bh[1]:g} m"
        ax3.text2D(
            0.0, 0.72, f"{s.bounds_label}:\n{sizes}\naround the reference (outside the view)",
            transform=ax3.transAxes, fontsize=6.5, color="tab:purple", va="top",
        )  # fmt: skip
    ax3.set_xlim(center[0] - half, center[0] + half)
    ax3.set_ylim(center[1] - half, center[1] + half)
    ax3.set_zlim(center[2] - half, center[2] + half)
    # tick labels at the panels' size, and the axis labels moved out past them (3-D
    # labels sit a fixed distance from the axis, over the ticks at matplotlib's sizes)
    ax3.tick_params(labelsize=7, pad=0)
    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):  # a foreshortened axis: fewer ticks
        axis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
    ax3.set_xlabel("x (m)", fontsize=8, labelpad=LABELPAD_3D["x"])
    ax3.set_ylabel("y (m)", fontsize=8, labelpad=LABELPAD_3D["y"])
    ax3.set_zlabel("height −z (m)", fontsize=8, labelpad=LABELPAD_3D["z"])
    ax3.plot([], [], color="tab:red", lw=2.2, label="body x (forward)")
    ax3.plot([], [], color="tab:green", lw=2.2, label="body y (right)")
    ax3.plot([], [], color="tab:blue", lw=2.2, label="thrust (−body z)")
    ax3.legend(loc="upper left", fontsize=6.5)
    clock = ax3.text2D(0.98, 0.98, "", transform=ax3.transAxes, ha="right", va="top", fontsize=9)
    return trace, body, arms, box, clock


def _draw_panels(fig: Figure, where: list[Any], result: SimResult) -> list[Any]:
    """The three panels at ``where`` of ``fig`` (position errors, tilt, U1 over the whole
    run); their time cursors."""
    t = result.t
    panels = [fig.add_subplot(w) for w in where]

    def series(ax: Any, y: np.ndarray, *args: Any, **kwargs: Any) -> None:
        tt, yy = _thin(t, y, 1000)  # min/max per bucket: peaks survive, frames stay cheap
        ax.plot(tt, yy, *args, **kwargs)

    for a, lab, col in zip(("x", "y", "z"), ("e_x", "e_y", "e_z"), _BODY_COLOURS, strict=True):
        series(panels[0], result.state(a) - result.ref(f"{a}_d"), color=col, lw=0.9, label=lab)
    panels[0].set_ylabel("error (m)", fontsize=8)
    panels[0].legend(fontsize=6.5, ncol=3, loc="upper right")
    series(panels[1], np.degrees(result.state("phi")), lw=0.9, label="roll φ")
    series(panels[1], np.degrees(result.state("theta")), lw=0.9, label="pitch θ")
    panels[1].set_ylabel("tilt (deg)", fontsize=8)
    panels[1].legend(fontsize=6.5, ncol=2, loc="upper right")
    series(panels[2], result.u[:, 0], lw=0.9, color="tab:blue", label="U1 commanded")
    if not np.allclose(result.u_applied[:, 0], result.u[:, 0]):
        series(panels[2], result.u_applied[:, 0], "--", lw=0.9, color="tab:red", label="applied")
    panels[2].set_ylabel("U1 (N)", fontsize=8)
    panels[2].legend(fontsize=6.5, ncol=2, loc="upper right")
    panels[2].set_xlabel("time (s)", fontsize=8)
    cursors = [p.axvline(0.0, color="k", lw=0.8) for p in panels]
    for p, span in zip(panels, MIN_SPANS, strict=True):
        p.grid(alpha=0.3)
        p.tick_params(labelsize=7)
        _widen(p, span)
    return cursors


def _updater(
    result: SimResult,
    s: _Scene,
    trace: Any,
    body: list[Any],
    arms: Any,
    box: list[Any],
    clock: Any,
    cursors: list[Any],
) -> Callable[[float], None]:
    """The figure's ``update(t)``: sets the moving artists of :func:`make_figure` to the
    state at time ``t``."""
    t, x, y, h, k, arm_len = s.t, s.x, s.y, s.h, s.k, s.arm_len

    def update(time: float) -> None:
        i = min(max(int(np.searchsorted(t, time, side="right")) - 1, 0), t.size - 1)
        trace.set_data_3d(
            np.append(x[: i + 1 : k], x[i]),
            np.append(y[: i + 1 : k], y[i]),
            np.append(h[: i + 1 : k], h[i]),
        )
        R = body_axes(result.state("phi")[i], result.state("theta")[i], result.state("psi")[i])
        p = np.array([x[i], y[i], h[i]])
        flip = np.array([1.0, 1.0, -1.0])  # world (z down) to display (height up)
        ends = (R[:, 0] * flip, R[:, 1] * flip, -R[:, 2] * flip)
        for line, d in zip(body, ends, strict=True):
            q = p + arm_len * d
            line.set_data_3d([p[0], q[0]], [p[1], q[1]], [p[2], q[2]])
        a1, a2 = R[:, 0] * flip * 0.6 * arm_len, R[:, 1] * flip * 0.6 * arm_len
        cross = np.array([p + a1, p - a1, p, p + a2, p - a2])
        arms.set_data_3d(cross[:, 0], cross[:, 1], cross[:, 2])
        if s.box_in_view:
            ref = np.array([s.xd[i], s.yd[i], s.hd[i]])
            corners = np.array(
                [
                    [ref[0] + ex, ref[1] + ey, ref[2] + eh]
                    for eh in s.bh
                    for ey in s.by
                    for ex in s.bx
                ]
            )
            for line, (u, v) in zip(box, _BOX_EDGES, strict=True):
                seg = corners[[u, v]]
                line.set_data_3d(seg[:, 0], seg[:, 1], seg[:, 2])
        clock.set_text(_clock_text(t[i], h[i]))
        for c in cursors:
            c.set_xdata([t[i], t[i]])

    return update


def write_animation(
    result: SimResult,
    path: str | Path,
    *,
    fps: int = 15,
    speed: float = 1.0,
    dpi: int = 100,
    width: float = 9.6,
    height: float = 5.4,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Render ``result`` as an animation and write it to ``path`` (``.mp4`` or ``.gif``).

    The file is written through a temporary file in the same folder and a
    rename: an interrupted render leaves the old file or none, never half a
    video.

    Parameters
    ----------
    result : SimResult
        The run.
    path : str or Path
        Output file; the suffix picks the format: ``.mp4`` (H.264, yuv420p,
        by the ffmpeg binary of ``imageio-ffmpeg``) or ``.gif`` (Pillow).
    fps : int
        Frames per second of the video.
    speed : float
        Simulated seconds per video second (2 plays a 30-s run in 15 s).
    dpi : int
        Pixels per inch of the frame (100: 960 x 540 for 9.6 x 5.4 inches).
        An MP4 frame of odd width or height loses its last column or row
        (H.264 in yuv420p needs even sizes).
    width, height : float
        Figure size (inches).
    progress : callable, optional
        ``progress(frame, n_frames)`` after each frame.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ConfigError
        For another suffix, ``.mp4`` without ``imageio-ffmpeg`` installed, or
        a ``dpi`` outside 10-1000.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ConfigError("out", str(path), "a file ending in .mp4 or .gif")
    if isinstance(dpi, bool) or not (10 <= dpi <= 1000):
        raise ConfigError("dpi", dpi, "10 to 1000 (pixels per inch)")
    t_end = result.t_end if result.t.size else 0.0
    check_animation(
        t_end, fps=fps, speed=speed, gif=suffix == ".gif", dpi=dpi, width=width, height=height
    )
    times = frame_times(t_end, fps=fps, speed=speed)
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg
        except ImportError:
            raise ConfigError(
                "out",
                str(path),
                'a .gif, or .mp4 with imageio-ffmpeg installed (pip install "quadblf[video]")',
            ) from None
    anim = make_figure(result, width=width, height=height, dpi=dpi)

    def frames() -> Any:
        for n, time in enumerate(times):
            yield anim.frame(float(time))
            if progress:
                progress(n + 1, len(times))

    from .files import atomic_file

    # through a temporary file and a rename, with the mode of every other output (0644)
    with atomic_file(path, suffix=suffix) as tmp:
        # each read back before it is put in place: ffmpeg on a full disk left an
        # unplayable file ("moov atom not found") and the command said it had written it
        if suffix == ".gif":
            _write_gif(tmp, frames(), fps, _artist_colours(anim.figure))
            check_gif(tmp)
        else:
            _write_mp4(tmp, frames(), fps, imageio_ffmpeg)
            check_mp4(tmp, len(times), imageio_ffmpeg)
    return path


def _incomplete(path: Path, detail: str) -> OSError:
    lines = [x.strip() for x in detail.splitlines() if x.strip()]
    line = next((x for x in lines if "moov" in x), lines[-1] if lines else "unreadable")
    return OSError(errno.EIO, f"the video written is incomplete ({line[:160]})", str(path))


def _check_boxes(path: Path) -> None:
    """The top-level boxes of an MP4 file (ISO/IEC 14496-12: a 32-bit big-endian size,
    a type, a 64-bit size after it when the first is 1, to the end when it is 0) cover
    it exactly and include ``moov`` and ``mdat``: a file cut short by a full disk (ffmpeg
    reads one that lost a few bytes of its ``moov`` all the same) ends inside a box."""
    data = path.read_bytes()
    at, kinds = 0, set()
    while at + 8 <= len(data):
        size, kind = int.from_bytes(data[at : at + 4], "big"), data[at + 4 : at + 8]
        if size == 1:
            size = int.from_bytes(data[at + 8 : at + 16], "big") if at + 16 <= len(data) else 0
        elif size == 0:
            size = len(data) - at
        if size < 8 or at + size > len(data):
            raise _incomplete(path, f"its {kind.decode('latin-1')!r} box is cut short")
        kinds.add(kind)
        at += size
    if at != len(data) or not {b"moov", b"mdat"} <= kinds:
        raise _incomplete(path, "moov atom not found" if b"moov" not in kinds else "trailing bytes")


def check_mp4(path: Path, n_frames: int, imageio_ffmpeg: Any) -> None:
    """Read an MP4 back (its container, and its frames decoded and counted by ffmpeg).

    Raises
    ------
    OSError
        ``EIO`` naming ``path``, for a file ffmpeg cannot read (a container never
        closed: ``moov atom not found``) or with another number of frames than
        ``n_frames``.
    """
    _check_boxes(path)
    try:
        found, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    except (RuntimeError, OSError) as exc:
        raise _incomplete(path, str(exc)) from None
    if found != n_frames:
        raise OSError(
            errno.EIO, f"the video written has {found} of its {n_frames} frames", str(path)
        )


def check_gif(path: Path) -> None:
    """Read a GIF back to its last frame (Pillow).

    Raises
    ------
    OSError
        ``EIO`` naming ``path``, for a file Pillow cannot read to its end.
    """
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.seek(getattr(im, "n_frames", 1) - 1)
            im.load()
    except (OSError, EOFError, ValueError, SyntaxError) as exc:
        raise _incomplete(path, f"{type(exc).__name__}: {exc}") from None


def _pack_rgb(pixels: np.ndarray) -> np.ndarray:
    """RGB pixels ``(..., 3)`` uint8 as one uint32 each (``r << 16 | g << 8 | b``)."""
    return pixels.reshape(-1, 3).astype(np.uint32) @ np.array([65536, 256, 1], np.uint32)


def _artist_colours(fig: Figure) -> np.ndarray:
    """The exact colours of every line and text of ``fig``, packed (see :func:`_pack_rgb`)."""
    from matplotlib.colors import to_rgb
    from matplotlib.lines import Line2D
    from matplotlib.text import Text

    found = [
        to_rgb(a.get_color())
        for a in fig.findobj(lambda a: isinstance(a, Line2D | Text))
        if isinstance(a, Line2D | Text)  # (for the type checker: findobj returns Artists)
    ]
    rgb = np.rint(np.array(found, dtype=float).reshape(-1, 3) * 255).astype(np.uint8)
    return np.unique(_pack_rgb(rgb))


def _write_gif(path: Path, frames: Any, fps: int, keep: np.ndarray) -> None:
    from PIL import Image

    pixels = list(frames)
    # One palette for every frame, so that Pillow stores each frame as the rectangle
    # that changed: the colours of the figure's lines and texts (``keep``, however few
    # their pixels), then the most frequent exact colours of the first, middle and last
    # frames (white, the greys, anti-aliased shades). Pillow maps each pixel to one of
    # them, fast and without dithering, but through a coarse colour cache that sends
    # white to a 252-grey entry; each entry is then set to the mean of the sample's
    # pixels that map to it (one k-means step), which gives white back exactly.
    sample = np.concatenate([pixels[0], pixels[len(pixels) // 2], pixels[-1]], axis=0)
    colours, counts = np.unique(_pack_rgb(sample), return_counts=True)
    frequent = colours[np.argsort(counts, kind="stable")[::-1]]
    top = np.concatenate([keep, frequent[~np.isin(frequent, keep)]])[:256]
    rgb = np.stack([top >> 16, (top >> 8) & 255, top & 255], axis=1).astype(np.float64)
    palette = Image.new("P", (1, 1))
    palette.putpalette(rgb.astype(np.uint8).ravel().tolist())

    def quantize(f: np.ndarray) -> Image.Image:
        return Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE)

    index = np.asarray(quantize(sample)).ravel()
    n = np.bincount(index, minlength=top.size)[: top.size]
    for k in range(3):
        total = np.bincount(index, weights=sample[..., k].ravel(), minlength=top.size)
        rgb[n > 0, k] = total[: top.size][n > 0] / n[n > 0]
    refined = np.rint(rgb).astype(np.uint8).ravel().tolist()
    images = []
    for f in pixels:
        im = quantize(f)
        im.putpalette(refined)
        images.append(im)
    images[0].save(
        path,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=int(1000 / fps),
        loop=0,
    )


def _write_mp4(path: Path, frames: Any, fps: int, imageio_ffmpeg: Any) -> None:
    writer = None
    for f in frames:
        h, w = f.shape[0] - f.shape[0] % 2, f.shape[1] - f.shape[1] % 2
        if writer is None:
            writer = imageio_ffmpeg.write_frames(
                str(path),
                (w, h),
                fps=fps,
                codec="libx264",
                pix_fmt_in="rgb24",
                pix_fmt_out="yuv420p",
                macro_block_size=1,
                output_params=["-preset", "veryfast"],
            )
            writer.send(None)  # start ffmpeg
        writer.send(np.ascontiguousarray(f[:h, :w]))
    if writer is not None:
        writer.close()
