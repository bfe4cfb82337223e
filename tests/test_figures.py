"""Figures that show the point: bounds readable, distinct series, applied inputs, failures marked."""

import re

import numpy as np
import pytest
from matplotlib.colors import to_rgba

from quadblf import BLF, Adaptive, Backstepping, PlantSettings, SimSettings, simulate
from quadblf.control import registry
from quadblf.model.constraints import Constraints, bound_fraction, constraint_violations
from quadblf.plots import (
    plot_attitude_errors,
    plot_compare_margins,
    plot_controls,
    plot_estimates,
    plot_position_errors,
    plot_run_failure,
    series_styles,
)


@pytest.fixture(scope="module")
def nominal():
    return simulate(Backstepping(), settings=SimSettings(duration=4.0))


@pytest.fixture(scope="module")
def limited_failure():
    # the paper's BLF gains under the Mambo's rotor limits leave a barrier near t = 3.2 s
    r = simulate(
        BLF(gains="paper"),
        plant=PlantSettings(rotor_saturation=True),
        settings=SimSettings(duration=5.0),
    )
    assert r.status.value == "barrier_left"
    return r


def _style(line):
    return (to_rgba(line.get_color()), line.get_linestyle())


def test_series_styles_are_distinct_for_any_number_and_keep_the_paper_colours():
    six = ["backstepping", "adaptive", "blf", "pid", "se3", "lqr"]
    st = series_styles(six)
    assert len(set(st.values())) == 6
    assert all(st[c][0] == registry.get(c).colour for c in ("backstepping", "adaptive", "blf"))
    many = [f"s{i}" for i in range(33)]
    assert len(set(series_styles(many).values())) == 33


def test_bound_fraction_is_the_error_over_the_bound_on_its_side(nominal):
    c = Constraints(x=(-0.01, 0.02))
    e = nominal.state("x") - nominal.ref("x_d")  # actual - desired
    expected = np.where(e >= 0, e / 0.02, e / -0.01)
    got = bound_fraction(nominal, "x", c)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0)
    assert (got >= 0).all()
    outside = got >= 1
    entries = int(np.count_nonzero(outside[1:] & ~outside[:-1]) + outside[0])
    assert constraint_violations(nominal, c)["x"]["count"] == entries


def test_error_panels_scale_to_the_error_and_show_the_fraction_of_the_bound(nominal):
    fig = plot_position_errors(nominal)
    axes = fig.axes
    assert len(axes) == 6  # raw error and fraction of the bound for x, y, z
    for row, axis in enumerate(("x", "y", "z")):
        raw, frac = axes[2 * row], axes[2 * row + 1]
        e = nominal.state(axis) - nominal.ref(f"{axis}_d")
        lo, hi = raw.get_ylim()
        # the bound (5 m, 5 m, 3 m) is off scale: the axes fit the error, not the bound
        assert hi == pytest.approx(1.2 * np.max(np.abs(e)), rel=1e-9)
        assert any("off scale" in t.get_text() for t in raw.texts)
        assert frac.get_yscale() == "log"
        y = frac.lines[0].get_ydata()
        assert np.max(y) == pytest.approx(np.max(np.abs(e)) / {"x": 5, "y": 5, "z": 3}[axis])
        assert any(np.allclose(ln.get_ydata(), 1.0) for ln in frac.lines[1:])
    # a bound within reach of the error is drawn on the raw panel
    tight = plot_attitude_errors(nominal, constraints=Constraints(phi=1e-4))
    raw_phi = tight.axes[0]
    bounds = [
        ln
        for ln in raw_phi.lines
        if len(ln.get_ydata()) and np.allclose(np.abs(ln.get_ydata()), np.degrees(1e-4))
    ]
    assert len(bounds) == 2


def test_margins_of_six_controllers_use_six_styles(nominal):
    results = {n: nominal for n in ("backstepping", "adaptive", "blf", "pid", "se3", "lqr")}
    fig = plot_compare_margins(results)
    labels = {registry.label(n) for n in results}
    styles = {_style(ln) for ln in fig.axes[0].lines if ln.get_label() in labels}
    assert len(styles) == 6
    assert len(fig.axes[0].get_legend().get_texts()) == 6 + 1  # six runs and the bound


def test_controls_show_applied_inputs_and_rotor_limits_where_limits_act(limited_failure):
    r = limited_failure
    fig = plot_controls(r)
    assert len(fig.axes) == 5
    for ax in fig.axes[:4]:
        labels = [ln.get_label() for ln in ax.lines]
        assert "commanded" in labels and "applied (after rotor limits)" in labels
    applied = next(ln for ln in fig.axes[0].lines if ln.get_label().startswith("applied"))
    # the applied U1 is the saturated one, and here it differs from the commanded one
    assert not np.allclose(r.u_applied[:, 0], r.u[:, 0])
    np.testing.assert_allclose(np.max(applied.get_ydata()), np.max(r.u_applied[:, 0]))
    limits = {
        round(float(ln.get_ydata()[0]), 1)
        for ln in fig.axes[4].lines
        if len(set(ln.get_ydata())) == 1
    }
    assert {372.0, 2630.7} <= limits
    # without limits (paper model) only the commanded input
    plain = plot_controls(simulate(Backstepping(), settings=SimSettings(duration=1.0)))
    assert len(plain.axes) == 4
    assert [ln.get_label() for ln in plain.axes[0].lines] == ["commanded"]


def test_failure_figure_marks_the_event_and_names_its_cause(limited_failure):
    r = limited_failure
    fig = plot_run_failure(r)
    for ax in fig.axes:
        marks = [ln for ln in ax.lines if np.allclose(ln.get_xdata(), r.t_end)]
        assert marks, ax.get_ylabel()
    assert r.message in fig.get_suptitle()
    assert any(f"{r.status.value} at t = " in t.get_text() for t in fig.axes[0].texts)
    # the axis that left its barrier is the one closest to it on the fraction panel
    # (the kernel stops inside an RK4 step, just after the last recorded sample)
    frac = {ln.get_label(): np.max(ln.get_ydata()) for ln in fig.axes[0].lines}
    axis = {"phi": "e_φ", "theta": "e_θ", "psi": "e_ψ"}.get(r.event["quantity"], "")
    assert axis and frac[axis] == max(v for k, v in frac.items() if k.startswith("e_"))
    assert frac[axis] > 0.9


def test_estimates_have_one_style_each_and_the_true_values_in_the_legend():
    from quadblf.control.adaptive import PARAMETER_NAMES, true_parameters
    from quadblf.model.parameters import MAMBO

    r = simulate(Adaptive(gains="paper"), settings=SimSettings(duration=1.0))
    tv = dict(zip(PARAMETER_NAMES, true_parameters(MAMBO), strict=True))
    fig = plot_estimates(r, true_values=tv)
    ax = fig.axes[0]
    estimates = [ln for ln in ax.lines if not ln.get_label().startswith("_")]
    assert len(estimates) == 11
    assert len({_style(ln) for ln in estimates}) == 11
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert len(legend) == 12 and legend[-1].startswith("true value")
    assert "true values" in fig.get_suptitle()


def test_report_pngs_are_200_dpi(nominal, tmp_path):
    from PIL import Image

    from quadblf.experiments.report import _save

    saved = _save(plot_controls(nominal), tmp_path / "fig")
    with Image.open(saved["png"]) as im:
        assert im.info["dpi"][0] == pytest.approx(200, abs=0.5)
        assert im.size[0] >= 7.0 * 200 - 1  # a 7-inch-wide figure
    assert (tmp_path / "fig.svg").stat().st_size > 1000


def _sup(n: str) -> str:
    return "".join("⁰¹²³⁴⁵⁶⁷⁸⁹"[int(c)] if c.isdigit() else "⁻" for c in n)


def _mathtext_as_plain(label: str) -> str:
    # written here, apart from quadblf.plots: Matplotlib's log labels -> plain text
    m = re.fullmatch(r"\$\\mathdefault\{(?:([0-9.]+)\\times)?10\^\{(-?\d+)\}\}\$", label)
    if m:
        return (m.group(1) + "×" if m.group(1) else "") + "10" + _sup(m.group(2))
    m = re.fullmatch(r"\$\\mathdefault\{([0-9.]+)\}\$", label)
    return m.group(1) if m else label


@pytest.mark.parametrize("lims", [(1e-6, 2.0), (0.02, 2.0), (0.3, 2.0)])
def test_log_panels_label_the_ticks_matplotlib_labels_in_plain_text(lims):
    # the fraction panels' labels: Matplotlib's own (which ticks, which numbers), written
    # without mathtext (10⁻², 2×10⁻¹); over 0.3 ... 2, less than a decade, minor ticks too
    from matplotlib.figure import Figure

    import quadblf.plots as plots

    def labels(plain: bool) -> list[str]:
        fig = Figure()
        ax = fig.add_subplot()
        ax.plot([0.0, 1.0], list(lims))
        if plain:
            plots._fraction_axes(ax)
        else:
            ax.set_yscale("log")
        ax.set_ylim(*lims)
        fig.draw_without_rendering()
        return [t.get_text() for t in ax.get_yticklabels(which="both")]

    # the unlabelled minor ticks have no Text of their own on our panels (_MinorTicks
    # draws them, test below): the labels drawn, in order
    ours, matplotlibs = labels(True), labels(False)
    assert [t for t in ours if t] == [_mathtext_as_plain(t) for t in matplotlibs if t]
    assert all("$" not in t for t in ours) and sum(t != "" for t in ours) >= 2
    if lims[0] == 1e-6:
        assert "10⁻⁶" in ours and "10⁰" in ours
    if lims[0] == 0.3:
        assert any("×10⁻¹" in t for t in ours)  # a minor tick labelled


def _fraction_panel(lims, height, light, subs=None):
    import io

    from matplotlib.figure import Figure
    from matplotlib.ticker import LogLocator
    from PIL import Image

    import quadblf.plots as plots

    fig = Figure(figsize=(4.0, height), dpi=100)
    ax = fig.add_subplot()
    ax.plot([0.0, 1.0], list(lims), lw=0.8)
    ax.axvline(0.5, lw=0.8)  # crossing the grid lines
    if subs is None:
        plots._fraction_axes(ax)
    else:  # minor ticks of the user's choosing, some on the major ones
        ax.set_yscale("log")
        ax.yaxis.set_minor_locator(LogLocator(10.0, subs=subs))
        ax.add_artist(plots._MinorTicks(ax.yaxis))
    ax.set_ylim(*lims)
    ax.grid(alpha=0.3, which="both")
    minor = [a for a in ax.get_children() if isinstance(a, plots._MinorTicks)]
    if not light:
        minor[0].hand_back()  # Matplotlib's own minor ticks
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return ax, minor, np.asarray(Image.open(buf)).astype(int)


@pytest.mark.parametrize(
    "lims, height, subs, expected",
    [
        ((1e-6, 2.0), 3.0, None, "2..9"),
        ((3e-4, 0.9), 3.0, None, "2..9"),
        # majors every 4th decade: Matplotlib's automatic minor ticks give way
        ((1e-8, 10.0), 1.2, None, "none"),
        # the minor ticks on a major one are Matplotlib's to drop
        ((1e-5, 10.0), 3.0, (1.0, 3.0), "3"),
    ],
)
def test_log_panels_draw_matplotlibs_minor_ticks_and_grid_lines(lims, height, subs, expected):
    # the fraction panels' minor ticks are two lines (marks, grid), not a Tick object each:
    # where Matplotlib puts them (closed form), and Matplotlib's pixels
    ax, minor, ours = _fraction_panel(lims, height, True, subs)
    assert len(minor) == 1 and ax.yaxis.get_minorticklocs().size == 0  # the axis draws none
    _, _, matplotlibs = _fraction_panel(lims, height, False, subs)
    lo, hi = lims
    k = np.arange(np.floor(np.log10(lo)), np.ceil(np.log10(hi)) + 1)
    mantissas = {"2..9": np.arange(2, 10), "3": np.array([3.0]), "none": np.array([])}
    want = np.sort(np.outer(mantissas[expected], 10.0**k).ravel())
    want = want[(want >= lo * (1 - 1e-12)) & (want <= hi * (1 + 1e-12))]
    np.testing.assert_allclose(minor[0].locations(), want, rtol=1e-12)
    assert want.size >= 5 or expected == "none"
    assert ours.shape == matplotlibs.shape
    # 1: antialiased edges of lines a pixel apart, blended in another order (one path for
    # the grid lines, drawn before the major ones); a line missing, doubled or moved is 10+
    assert np.abs(ours - matplotlibs).max() <= 1


def test_log_panel_zoomed_in_gets_matplotlibs_labelled_minor_ticks():
    # under a decade the minor ticks carry labels: the axis draws them itself again
    ax, minor, _ = _fraction_panel((1e-6, 2.0), 3.0, light=True)
    ax.set_ylim(0.3, 2.0)
    ax.figure.draw_without_rendering()
    assert minor[0] not in ax.get_children()
    labels = [t.get_text() for t in ax.get_yticklabels(minor=True)]
    assert any("×10⁻¹" in t for t in labels)


@pytest.mark.parametrize("n_samples, n", [(30001, 4000), (30001, 1000), (12345, 700)])
def test_thinned_lines_keep_every_buckets_extremes_and_every_spike(n_samples, n):
    """A line of more than 2 n points is drawn as the min and max of each of about n
    buckets, in time order: every one-sample spike, up or down, and the envelope of the
    signal over any stretch of buckets are those of the raw data."""
    from quadblf.plots import _thin

    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 30.0, n_samples)
    y = np.sin(t) + 0.01 * rng.standard_normal(n_samples)
    spikes = rng.choice(n_samples, 25, replace=False)
    y[spikes] += rng.choice([-5.0, 5.0], spikes.size) * rng.uniform(0.5, 1.0, spikes.size)
    tt, yy = _thin(t, y, n)
    assert tt.size <= 2 * n + 2 * int(np.ceil(n_samples / n)) and tt.size < n_samples
    assert np.all(np.diff(tt) >= 0)  # in time order: the line does not double back
    pairs = set(zip(t.tolist(), y.tolist(), strict=True))
    assert set(zip(tt.tolist(), yy.tolist(), strict=True)) <= pairs  # raw samples only
    for i in spikes:  # every spike is drawn, at its time
        assert np.any((tt == t[i]) & (yy == y[i])), i
    # the envelope over each bucket (here: each stretch of k samples) is the raw one
    k = int(np.ceil(n_samples / n))
    for start in range(0, n_samples - k + 1, k):
        raw = y[start : start + k]
        inside = (tt >= t[start]) & (tt <= t[start + k - 1])
        assert yy[inside].max() == raw.max() and yy[inside].min() == raw.min()
    assert (yy.max(), yy.min(), tt[0], tt[-1]) == (y.max(), y.min(), t[0], t[-1])


def test_short_lines_are_drawn_with_every_sample():
    from quadblf.plots import _thin

    t = np.linspace(0.0, 30.0, 3001)  # a compact study's 10-ms samples
    y = np.cos(t)
    tt, yy = _thin(t, y)
    assert tt is t and yy is y
