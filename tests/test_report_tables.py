"""The report's tables in words: numbers that cannot break, bounds as written, columns and glossary."""

import math
import re

import numpy as np
import pytest

from quadblf.experiments.columns import COLUMNS, column, format_angle, format_bound, format_number
from quadblf.experiments.report import _glossary, _html_table


@pytest.mark.parametrize(
    ("value", "digits", "text"),
    [
        (1.9203e-4, 3, "1.92×10⁻⁴"),
        (-1.9203e-4, 3, "−1.92×10⁻⁴"),
        (0.020349, 3, "0.0203"),
        (0.0009996, 3, "0.00100"),  # rounds up into the next decade, still positional
        (9.9996e-5, 3, "1.00×10⁻⁴"),
        (123456.0, 3, "1.23×10⁵"),
        (30.0, 3, "30.0"),
        (0.05311, 4, "0.05311"),
        (-4.43, 3, "−4.43"),
        (0.0, 3, "0"),
        (7, 3, "7"),
        (None, 3, "—"),
        (math.nan, 3, "n/a"),
        ("tilt_limit", 3, "tilt_limit"),
        # containers and NumPy values as text, never their Python repr
        ({"m": 0.3, "Ix": -0.2}, 3, "m=0.300, Ix=−0.200"),
        ((1, 2.5, None), 3, "1, 2.50, —"),
        ([np.float64(1e-7)], 3, "1.00×10⁻⁷"),
        (np.int64(-3), 3, "−3"),
        (np.array([0.5, 2.0]), 3, "0.500, 2.00"),
    ],
)
def test_numbers_have_few_digits_and_no_breakable_exponent(value, digits, text):
    out = format_number(value, digits)
    assert out == text
    # no "e-04" that a browser may break after the hyphen
    assert not re.search(r"\de[+-]?\d", out)


def test_format_number_round_trips_to_its_digits():
    for v in (3.14159e-7, 2.71828, 6.02214e23, -1.6e-19, 0.000123456):
        out = format_number(v, 3)
        plain = (
            out.replace("−", "-")
            .replace("×10", "e")
            .translate(str.maketrans("⁻⁰¹²³⁴⁵⁶⁷⁸⁹", "-0123456789"))
        )
        assert float(plain) == pytest.approx(v, rel=5e-3)


def test_angles_as_multiples_of_pi_or_degrees():
    assert format_angle(math.pi / 10) == "π/10 (18°)"
    assert format_angle(math.pi) == "π (180°)"
    assert format_angle(-2 * math.pi / 3) == "−2π/3 (−120°)"
    assert format_angle(0.3) == "17.19°"  # no simple multiple of π
    assert format_bound("phi", math.pi / 10) == "|e<sub>φ</sub>| &lt; π/10 (18°)"
    assert format_bound("x", 5.0) == "|e<sub>x</sub>| &lt; 5 m"
    assert format_bound("theta", (-math.pi / 10, math.pi / 5)) == (
        "−π/10 (−18°) &lt; e<sub>θ</sub> &lt; π/5 (36°)"
    )


def test_every_report_column_has_words_a_unit_or_none_and_a_description():
    from quadblf.experiments.paper import AXES

    for name in ("rmse_x", "u1_steady", "saturation_fraction", "convergence_time", "violations"):
        c = COLUMNS[name]
        assert "_" not in c.label and c.description
    assert (
        COLUMNS["saturation_fraction"].unit == "%" and COLUMNS["saturation_fraction"].scale == 100
    )
    assert {COLUMNS[f"rmse_{a}"].unit for a in AXES} == {"m", "deg"}
    assert column("unknown_thing").label == "unknown thing"


def test_html_table_groups_headers_converts_units_and_keeps_the_raw_names_in_the_glossary():
    names = ["run", "status", "rmse_x", "rmse_phi", "saturation_fraction", "violations"]
    rows = [["mambo/blf_paper_gains", "barrier_left", 0.0339, 1.9e-4, 0.111, 2]]
    text = _html_table(names, rows)
    assert text.startswith('<div class="tablewrap">')
    assert '<th colspan="2" class="group">RMSE over the whole run</th>' in text
    assert text.count('rowspan="2"') == 4  # the ungrouped columns span both header rows
    assert "Saturated samples" in text and "(%)" in text
    assert '<td class="num">11.1</td>' in text  # 0.111 shown as 11.1 %
    assert '<td class="num">1.90×10⁻⁴</td>' in text
    assert "mambo/<wbr>blf_<wbr>paper_<wbr>gains" in text
    assert "saturation_fraction" not in text  # the raw name only in the glossary
    gloss = _glossary(names)
    assert gloss.count("<dt>") == 5  # the two RMSE columns share one entry
    assert "<code>saturation_fraction</code>" in gloss


def test_bounds_in_plain_words_for_csv_and_markdown():
    assert format_bound("phi", math.pi / 10, text=True) == "|e_φ| < π/10 (18°)"
    assert format_bound("z", (-1.5, 0.3), text=True) == "−1.5 m < e_z < 0.3 m"
    # the claims' reason: every bound in words, no dict or raw radians
    from quadblf.experiments.paper import evaluate_claims, study_runs
    from quadblf.model.constraints import PAPER_CONSTRAINTS
    from quadblf.sim.single import simulate

    runs = [r for r in study_runs(("paper",), duration=0.05, baselines=False) if r.main]
    assert sorted(r.controller.name for r in runs) == ["adaptive", "backstepping", "blf"]
    results = {
        f"paper/{r.name}": simulate(
            r.controller, r.reference, vehicle=r.vehicle, plant=r.plant, settings=r.settings
        )
        for r in runs
    }
    manifest = {
        "runs": [
            {
                "key": f"paper/{r.name}",
                "variant": "paper",
                "controller": r.controller.name,
                "main": True,
            }
            for r in runs
        ]
    }
    claims = evaluate_claims(manifest, results, constraints=PAPER_CONSTRAINTS)
    reason = next(c.reason for c in claims if c.claim == "BLF never violates its constraints")
    assert reason == (
        "errors (actual − desired) against the bounds |e_φ| < π/10 (18°), "
        "|e_θ| < π/10 (18°), |e_ψ| < π (180°), |e_z| < 3 m, |e_x| < 5 m, |e_y| < 5 m"
    )


def _manifest(durations):
    return {
        "runs": [
            {"key": f"paper/c{i}", "settings": {"simulation": {"duration": d}}}
            for i, d in enumerate(durations)
        ]
    }


def test_table_ii_note_gives_the_study_run_length():
    from quadblf.experiments.report import _run_length

    assert _run_length(_manifest([30.0, 30.0])) == ("whole 30-s run", "")
    words, caution = _run_length(_manifest([12.0, 12.0]))
    assert words == "whole 12-s run" and "30-s runs" in caution
    assert _run_length(_manifest([6.0, 30.0]))[0] == "whole run (6 to 30 s)"


def test_no_animations_removes_only_the_study_gifs(tmp_path):
    import json

    from quadblf.experiments.report import remove_report_animations

    runs = [
        {"key": f"{v}/{c}", "variant": v, "controller": c, "main": c != "blf_paper_gains"}
        for v in ("paper", "mambo")
        for c in ("backstepping", "adaptive", "blf", "blf_paper_gains")
    ]
    (tmp_path / "manifest.json").write_text(json.dumps({"runs": runs}))
    files = {}
    for v in ("paper", "mambo"):
        for c in ("backstepping", "adaptive", "blf", "blf_paper_gains", "mine"):
            p = tmp_path / v / "animations" / f"{c}.gif"
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(b"GIF89a")
            files[(v, c)] = p
    removed = remove_report_animations(tmp_path)
    gone = {(v, c) for (v, c), p in files.items() if not p.exists()}
    # the report embeds the first variant's main runs: those, and nothing else, go
    assert gone == {("paper", "backstepping"), ("paper", "adaptive"), ("paper", "blf")}
    assert sorted(removed) == sorted(files[k] for k in gone)


def test_a_note_of_an_older_study_shows_its_mismatch_in_words():
    from quadblf.experiments.paper import MISMATCH, mismatch_text, note_text

    old = "MAMBO_LIMITS_GAINS; rotor limits; plant mismatch " + str(MISMATCH)
    assert note_text(old) == "MAMBO_LIMITS_GAINS; rotor limits; plant mismatch " + mismatch_text()
    assert mismatch_text() == "m +30 %, Ix +20 %, Iy −20 %, Iz +20 %"
    for kept in ("paper gains (7.1)", "a {set} of words", "{'a': 'b'}"):
        assert note_text(kept) == kept


def _study(rows):
    """A manifest and runs table of ``(key, status, (rmse_x, rmse_y, rmse_z))`` rows."""
    manifest = {
        "runs": [
            {
                "key": key,
                "variant": key.split("/")[0],
                "controller": key.split("/")[1].removeprefix("tuned_"),
                "main": not key.split("/")[1].startswith("tuned_"),
                "group": "tuned" if "tuned_" in key else "paper",
                "note": "a note",
                "settings": {"simulation": {"duration": 5.0}},
            }
            for key, _, _ in rows
        ]
    }
    runs = [
        {"run": key, "status": status, "t_end": 5.0 if status == "completed" else 2.5}
        | {f"rmse_{a}": v for a, v in zip("xyz", rmse, strict=True)}
        for key, status, rmse in rows
    ]
    return manifest, runs


def test_tracking_ranking_orders_completed_runs_by_position_rmse():
    from quadblf.experiments.report import position_rmse, tracking_ranking

    manifest, runs = _study(
        [
            ("mambo/backstepping", "completed", (0.15, 0.15, 0.15)),  # 0.26 m
            ("mambo/tuned_blf", "completed", (0.2, 0.0, 0.0)),  # 0.2 m: best
            ("mambo/adaptive", "tilt_limit", (0.01, 0.01, 0.01)),  # stopped early: left out
            ("mambo/blf", "completed", (math.nan, 0.1, 0.1)),  # no number: left out
            ("paper/blf", "completed", (0.01, 0.0, 0.0)),  # another variant
        ]
    )
    assert position_rmse(runs[0]) == pytest.approx(math.sqrt(3 * 0.15**2))
    ranked = tracking_ranking(manifest, runs, "mambo")
    assert [r["key"] for r in ranked] == ["mambo/tuned_blf", "mambo/backstepping"]
    assert ranked[0]["position_rmse"] == pytest.approx(0.2)
    assert [r["main"] for r in ranked] == [False, True]


def test_summary_says_what_was_left_out_and_why():
    from quadblf.experiments.paper import Claim
    from quadblf.experiments.report import _anchor, _summary

    manifest, runs = _study(
        [
            ("paper/backstepping", "completed", (0.1, 0.1, 0.1)),
            ("paper/blf_paper_gains", "barrier_left", (0.1, 0.1, 0.1)),
        ]
    )
    claims = [Claim("paper", "BLF converges within 5 s", "< 5 s", "", "not comparable", "x")]
    figures = {"paper": [{"svg": "/s/paper/figures/run_blf_paper_gains.svg"}]}
    text = _summary(manifest, claims, runs, figures, [], True, {"claims": "claims", "runs": "runs"})
    # only the paper variant: no ranking on the real Mambo, and it says so
    assert "The mambo variant was not run" in text and "Best tracking" not in text
    # the run that stopped, linked to the figure of why, with its status and time
    fig = _anchor("fig", "paper", "run_blf_paper_gains")
    assert fig == "fig-paper-run_blf_paper_gains"
    assert (
        f"<a href='#{fig}'><code>paper/blf_paper_gains</code></a> (barrier_left at 2.50 s)" in text
    )
    assert "1 claim verdict(s) not comparable" in text
    assert "--no-animations" in text and "--timeseries parquet" in text
    assert "Runs of 5 s, not the paper's 30 s" in text  # the ratios compare unlike runs
    assert "paper variant, 0 of 1 hold (not comparable: 1)" in text
