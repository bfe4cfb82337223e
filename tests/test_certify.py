"""quadblf certify: the Clopper-Pearson bound, the start sampler, the counts, resume, bad files."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import beta, binom, kstest

from quadblf._names import STATE_NAMES as NAMES
from quadblf.certify import (
    certify,
    clopper_pearson_upper,
    parse_certify,
    plot_outcomes,
    sample_errors,
    start_states,
    summarize_certify,
)
from quadblf.control.backstepping import Backstepping
from quadblf.control.blf import BLF, BLF_MAMBO_GAINS
from quadblf.errors import ConfigError
from quadblf.model.constraints import Constraints
from quadblf.references import Hover

# asymmetric bounds on four axes, symmetric on two
ASYM = Constraints(
    phi=(-0.1, 0.3), theta=0.2, psi=(-0.5, 1.0), z=(-1.5, 0.25), x=(-2.0, 1.0), y=1.5
)

CERTIFY = """
[sweep]
name = "t"
runs = 8
seed = 3
chunk_size = 4
[[controllers]]
name = "blf"
type = "blf"
gain_set = "mambo"
[[controllers]]
type = "backstepping"
[scenario]
duration = 1.5
rotor_saturation = true
reference = { type = "hover", position = [0.0, 0.0, 1.0] }
[uncertainty]
m = { dist = "uniform", low = -0.2, high = 0.2 }
[metrics]
constraints = { phi = [-0.3, 0.4], z = [-0.5, 0.3], x = 0.5, y = 0.5 }
[certify]
band = 0.2
keep = 2
axes = ["x", "z"]
"""


# --- the bound -----------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 7, 100, 10_000, 123_457])
def test_upper_bound_for_no_event_is_the_closed_form(n):
    # P(0 events | n, p) = (1 - p)^n = alpha  <=>  p = 1 - alpha^(1/n)
    assert clopper_pearson_upper(0, n) == pytest.approx(1.0 - 0.05 ** (1.0 / n), rel=1e-10)
    assert clopper_pearson_upper(0, n, 0.99) == pytest.approx(1.0 - 0.01 ** (1.0 / n), rel=1e-10)


def test_upper_bound_is_scipys_beta_quantile_and_solves_the_binomial_tail():
    for n, k in [(10, 1), (50, 7), (1000, 3), (10_000, 12), (200, 199)]:
        p = clopper_pearson_upper(k, n)
        assert p == pytest.approx(beta.ppf(0.95, k + 1, n - k), rel=1e-12)
        # independent of the beta identity: the bound is where P(X <= k) falls to 5 %
        assert binom.cdf(k, n, p) == pytest.approx(0.05, rel=1e-6)
    assert clopper_pearson_upper(5, 5) == 1.0
    # about 3/N for no event in N runs
    assert clopper_pearson_upper(0, 10_000) == pytest.approx(3.0 / 10_000, rel=0.002)


def test_upper_bound_refuses_impossible_counts():
    for k, n in [(-1, 10), (11, 10), (0, 0)]:
        with pytest.raises(ConfigError):
            clopper_pearson_upper(k, n)
    with pytest.raises(ConfigError):
        clopper_pearson_upper(0, 10, 1.0)


# --- the sampler ---------------------------------------------------------------------


def test_inside_starts_fill_each_barrier_uniformly_and_strictly():
    b = ASYM.bounds()
    e, axis = sample_errors(b, np.random.default_rng(11), 20_000)
    assert e.shape == (20_000, 6) and np.all(axis == -1)
    for k in range(6):
        lo, hi = b[k]
        assert np.all(e[:, k] > lo) and np.all(e[:, k] < hi), k
        # the whole interval, not a symmetric or shifted part of it
        assert e[:, k].min() < lo + 0.001 * (hi - lo) and e[:, k].max() > hi - 0.001 * (hi - lo)
        assert kstest(e[:, k], "uniform", args=(lo, hi - lo)).pvalue > 1e-3, k
    # the six axes independent
    assert np.all(np.abs(np.corrcoef(e.T) - np.eye(6)) < 0.05)


def test_a_draw_on_a_bound_is_moved_inside():
    class Edge:  # a generator whose uniforms are exactly 0 and 1 - 2^-53
        def random(self, shape):
            u = np.zeros(shape)
            u[1::2] = 1.0 - 2.0**-53
            return u

    b = np.array([[-0.1, 0.3]] * 6)
    e, _ = sample_errors(b, Edge(), 4)
    assert np.all(e > -0.1) and np.all(e < 0.3)


def test_outside_band_lies_just_beyond_one_barrier():
    b = ASYM.bounds()
    band = 0.1
    e, axis = sample_errors(b, np.random.default_rng(12), 6000, band=band)
    lo, hi = b[:, 0], b[:, 1]
    out = (e <= lo) | (e >= hi)
    assert np.all(out.sum(axis=1) == 1)
    assert np.all(out[np.arange(len(e)), axis])
    ratio = np.where(e >= 0, e / hi, e / lo)[np.arange(len(e)), axis]
    assert np.all(ratio > 1.0) and np.all(ratio <= 1.0 + band)
    assert ratio.min() < 1.001 and ratio.max() > 1.0 + 0.999 * band
    # every axis, both sides
    for k in range(6):
        sel = e[axis == k, k]
        assert (sel > 0).sum() > 300 and (sel < 0).sum() > 300, k


def test_starts_are_inside_the_blfs_own_barriers_and_the_band_outside():
    """The kernel's barrier check (not this module's) accepts every inside start, refuses
    every outside one; and each controller's actual start errors are the sampled ones."""
    ref = Hover(position=(0.0, 0.0, 1.0))
    blf = BLF(gains=BLF_MAMBO_GAINS, constraints=ASYM)
    rng = np.random.default_rng(5)
    e_in, _ = sample_errors(ASYM.bounds(), rng, 25)
    e_out, _ = sample_errors(ASYM.bounds(), rng, 25, band=0.05)
    for ctrl in (blf, Backstepping()):
        x0, settled = start_states(ctrl, ref, e_in)
        assert settled.all()
        for i in range(len(e_in)):
            xc = ctrl.initial_state(x0[i], ref)  # raises for a start outside a barrier
            diag = ctrl.evaluate(0.0, x0[i], ref, xc=xc).diagnostics
            actual = np.array(
                [
                    x0[i, 0] - diag["phi_d"],
                    x0[i, 2] - diag["theta_d"],
                    x0[i, 4] - 0.0,
                    x0[i, 6] - 1.0,
                    x0[i, 8],
                    x0[i, 10],
                ]
            )
            np.testing.assert_allclose(actual, e_in[i], atol=1e-9)
    x0, _ = start_states(blf, ref, e_out)
    for i in range(len(e_out)):
        with pytest.raises(ConfigError, match="barrier"):
            blf.initial_state(x0[i], ref)


# --- the whole -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("certify")
    import tomllib

    return certify(tomllib.loads(CERTIFY), out), out


def test_counts_rates_and_bounds_agree_with_the_table(small):
    result, out = small
    t = result.table
    assert len(t) == 2 * 8 * 2  # bands x runs x controllers
    s = result.to_dataframe()
    for r in s.itertuples(index=False):
        g = t[(t.band == r.band) & (t.controller == r.controller)]
        assert r.runs == len(g) == 8
        assert r.refused == (g.status == "refused_start").sum()
        left = ((g.violations > 0) | (g.status == "barrier_left")).sum()
        assert r.left == left
        if r.flown:
            assert r.rate == left / r.flown
            assert r.upper == pytest.approx(
                beta.ppf(0.95, left + 1, r.flown - left) if left < r.flown else 1.0
            )
    blf_out = s[(s.band == "outside") & (s.controller == "blf")].iloc[0]
    assert blf_out.refused == 8 and blf_out.flown == 0  # no BLF start beyond a barrier
    blf_in = s[(s.band == "inside") & (s.controller == "blf")].iloc[0]
    assert blf_in.refused == 0 and blf_in.unsettled == 0
    # every inside start is inside, for every controller, as sampled
    inside = t[t.band == "inside"]
    b = result.spec.constraints.bounds()
    for k, a in enumerate(("phi", "theta", "psi", "z", "x", "y")):
        assert ((inside[f"e0_{a}"] > b[k, 0]) & (inside[f"e0_{a}"] < b[k, 1])).all()
    # the same starts (errors) and plant draws for both controllers
    a_, b_ = (inside[inside.controller == c].set_index("run") for c in ("blf", "backstepping"))
    pd.testing.assert_frame_equal(a_.filter(like="e0_"), b_.filter(like="e0_"))
    pd.testing.assert_series_equal(a_["unc_m"], b_["unc_m"])
    for name in (
        "summary.md",
        "summary.csv",
        "certify.json",
        "certify.parquet",
        "figures/outcomes.png",
    ):
        assert (out / name).is_file(), name


def test_kept_series_are_the_first_violating_runs(small):
    result, out = small
    t = result.table
    for name in ("blf", "backstepping"):
        first = t[(t.band == "inside") & (t.controller == name) & t.left].sort_values("run")
        kept = sorted(run for c, run in result.series if c == name)
        assert kept == list(first.run[:2])
        for run in kept:
            res = result.series[(name, run)]
            row = first[first.run == run].iloc[0]
            assert res.status.value == row.status and res.t[-1] <= row.t_end + 1e-9
            assert (out / "series" / f"{name}-run{run}.parquet").is_file()


def test_resume_and_chunking_give_the_same_table(small, tmp_path):
    import tomllib

    result, _ = small
    data = tomllib.loads(CERTIFY)
    with pytest.raises(KeyboardInterrupt):
        certify(data, tmp_path, stop_after=1)
    with pytest.raises(ConfigError, match="resume"):
        certify(data, tmp_path)
    again = certify(data, tmp_path, resume=True)
    pd.testing.assert_frame_equal(again.table, result.table)
    data["sweep"]["chunk_size"] = 3
    other = certify(data)
    pd.testing.assert_frame_equal(other.summary, result.summary)


def test_figure_draws_outcomes_and_barriers(small):
    result, _ = small
    fig = plot_outcomes(result.table, result.spec.constraints, ("x", "z"))
    assert len(fig.axes) == 2
    ax = fig.axes[0]
    xs, ys = ax.lines[0].get_data()  # the barrier rectangle
    assert sorted(set(np.round(xs, 9))) == [-0.5, 0.5] and sorted(set(np.round(ys, 9))) == [
        -0.5,
        0.3,
    ]


def test_summary_counts_other_ends_apart():
    t = pd.DataFrame(
        {
            "band": ["inside"] * 5,
            "controller": ["c"] * 5,
            "status": ["completed", "tilt_limit", "barrier_left", "completed", "refused_start"],
            "violations": [0, 0, 0, 2, 0],
            "start_settled": [True] * 5,
            **{
                f"peak_ratio_{a}": [0.5, 0.7, 0.99, 1.3, np.nan]
                for a in ("phi", "theta", "psi", "z", "x", "y")
            },
        }
    )
    from quadblf.certify import _outcomes

    _outcomes(t)
    assert list(t.outcome) == ["kept", "ended", "left", "left", "refused"]
    s = summarize_certify(t).iloc[0]
    assert (s.runs, s.refused, s.flown, s.left, s.ended) == (5, 1, 4, 2, 1)
    assert s.rate == 0.5  # refused starts are not flown
    assert s.upper == pytest.approx(beta.ppf(0.95, 3, 2))
    assert s.upper_with_ended == pytest.approx(beta.ppf(0.95, 4, 1))
    assert s.worst_ratio == 1.3


@pytest.mark.parametrize(
    "patch, field",
    [
        ({"certify": {"band": 0.0}}, "certify.band"),
        ({"certify": {"band": 1.5}}, "certify.band"),
        ({"certify": {"axes": ["x", "x"]}}, "certify.axes"),
        ({"certify": {"confidence": 1.0}}, "certify.confidence"),
        ({"certify": {"N": 3}}, "certify.N"),
        ({"initial_state": {"z": 0.1}}, "initial_state.z"),
        ({"sweep": {"runs": 0}}, "sweep.runs"),
    ],
)
def test_bad_files_name_the_field(patch, field):
    import tomllib

    data = tomllib.loads(CERTIFY)
    for table, values in patch.items():
        data.setdefault(table, {}).update(values)
    with pytest.raises(ConfigError) as exc:
        parse_certify(data)
    assert exc.value.field == field


def test_blf_barriers_are_the_evaluation_bounds():
    import tomllib

    spec = parse_certify(tomllib.loads(CERTIFY))
    assert spec.sweep.controllers[0].controller.constraints == spec.constraints
    data = tomllib.loads(CERTIFY)
    data["controllers"][0]["constraints"] = {"x": 2.0}
    with pytest.raises(ConfigError, match="controllers.0..constraints"):
        parse_certify(data)


def test_cli_bad_file_is_one_line_and_exit_2(tmp_path, capsys):
    from quadblf.cli import main

    p = tmp_path / "c.toml"
    p.write_text(CERTIFY.replace("band = 0.2", "band = -1"))
    assert main(["certify", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "certify.band" in err[0]
    assert not (tmp_path / "o").exists()
    assert math.isfinite(clopper_pearson_upper(0, 1))


def test_a_start_beyond_the_tilt_limit_ends_early_without_flying():
    import tomllib

    from quadblf.certify import _all_states, _metrics
    from quadblf.sweep.run import draw_run

    spec = parse_certify(tomllib.loads(CERTIFY))
    sweep = _all_states(spec.sweep)
    x0 = np.zeros((3, 12))
    x0[:, 6] = 1.0
    x0[1, 2] = -1.49  # theta beyond the 85-degree tilt limit
    draws = [
        {**draw_run(spec.sweep, i), **{f"x0_{s}": float(x0[i, k]) for k, s in enumerate(NAMES)}}
        for i in range(3)
    ]
    ctrl = spec.sweep.controllers[1].controller
    m = _metrics(sweep, ctrl, draws, x0, None, None, "cpu")
    assert list(m.status) == ["completed", "tilt_limit", "completed"]
    assert m.event_quantity[1] == "theta" and m.t_end[1] == 0.0
    alone = _metrics(sweep, ctrl, [draws[0], draws[2]], x0[[0, 2]], None, None, "cpu")
    pd.testing.assert_frame_equal(m.iloc[[0, 2]].reset_index(drop=True), alone, check_dtype=False)


def test_study_table_goes_into_the_report_and_tables(small, tmp_path):
    from quadblf.experiments.certify_study import certify_file, certify_section
    from quadblf.experiments.paper import certify_plant

    result, _ = small
    (tmp_path / "certify" / "mambo").mkdir(parents=True)
    (tmp_path / "certify" / "mambo" / "summary.csv").write_text(result.summary.to_csv(index=False))
    tables = tmp_path / "tables"
    tables.mkdir()
    section = certify_section(tmp_path, tables)
    assert section is not None and section[0] == "How often the bounds hold"
    assert section[1].count("<tr>") == 3  # the header and the inside band's two controllers
    md = (tables / "certify.md").read_text()
    assert md.count("| mambo |") == 2  # the inside band's two controllers
    assert certify_section(tmp_path / "none", tables) is None
    # the study's variants: the paper's plant, and the same with rotor limits
    assert not certify_plant("paper").rotor_saturation and certify_plant("mambo").rotor_saturation
    spec = parse_certify(certify_file("mambo", 5, 1.0))
    assert spec.sweep.plant.rotor_saturation and spec.sweep.runs == 5 and not spec.outside
    assert [c.name for c in spec.sweep.controllers][:2] == ["blf (mambo)", "blf (paper)"]
