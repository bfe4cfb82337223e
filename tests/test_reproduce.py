"""`quadblf reproduce` end to end, tables vs saved data, claims from data, `quadblf plot`."""

import csv
import json
import math
import re

import numpy as np
import pandas as pd
import pytest

from quadblf.cli import main
from quadblf.experiments import evaluate_claims, load_study
from quadblf.model.constraints import Constraints
from quadblf.results.metrics import rmse
from quadblf.results.result import load_result


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The study with every sample saved (float64 Parquet), so the tests can recompute."""
    out = tmp_path_factory.mktemp("repro") / "out"
    argv = ["reproduce", "--timeseries", "parquet", "--bounds-draws", "0", "--out", str(out)]
    assert main(argv) == 0
    return out


@pytest.fixture(scope="module")
def compact_study(tmp_path_factory):
    """The study as ``quadblf reproduce`` saves it by default."""
    out = tmp_path_factory.mktemp("repro_compact") / "out"
    assert main(["reproduce", "--out", str(out)]) == 0
    return out


def test_every_promised_file_exists_and_is_non_empty(study):
    manifest = json.loads((study / "manifest.json").read_text())
    keys = {e["key"] for e in manifest["runs"]}
    for variant in ("paper", "mambo"):
        for c in ("backstepping", "adaptive", "blf"):
            assert f"{variant}/{c}" in keys
    for key in keys:
        for f in ("timeseries.parquet", "metrics.json"):
            assert (study / key / f).stat().st_size > 0
    for variant in ("paper", "mambo"):
        figs = study / variant / "figures"
        for num in range(4, 19):
            found = list(figs.glob(f"fig{num:02d}_*.png"))
            assert len(found) == 1, num
            assert (
                found[0].stat().st_size > 5000
                and found[0].with_suffix(".svg").stat().st_size > 5000
            )
        for name in ("compare_errors", "compare_thrust", "compare_margins", "adaptive_estimates"):
            assert (figs / f"{name}.png").stat().st_size > 5000
    for t in ("table2.csv", "table2.md", "table2.tex", "claims.csv", "claims.md", "runs.csv"):
        assert (study / "tables" / t).stat().st_size > 100


def test_tables_parse_and_equal_metrics_recomputed_from_saved_series(study):
    with open(study / "tables" / "table2.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 3 * 6
    for row in rows:
        r = load_result(study / row["variant"] / row["controller"])
        ours = rmse(r)[row["axis"]]
        assert float(row["ours"]) == pytest.approx(ours, rel=1e-12)
        # and the metrics file written with the run agrees with the saved (float64) series
        m = json.loads((study / row["variant"] / row["controller"] / "metrics.json").read_text())
        assert m["rmse"][row["axis"]] == pytest.approx(ours, rel=1e-12, abs=1e-15)
        if row["paper_value"] not in ("", "nan"):
            pv = float(row["paper_value"])
            assert float(row["ratio"]) == pytest.approx(ours / pv, rel=1e-12)
    # the paper's unreadable "01,037" stays as printed, with no ratio
    theta = [r for r in rows if r["controller"] == "backstepping" and r["axis"] == "theta"]
    assert all(r["paper"] == "01,037" and r["ratio"] == "nan" for r in theta)
    md = (study / "tables" / "table2.md").read_text()
    assert md.count("| backstepping") == 2 and "e_x ours (m)" in md
    tex = (study / "tables" / "table2.tex").read_text()
    assert tex.count(r"\begin{tabular}") == 2


def test_html_is_self_contained(study):
    text = (study / "report.html").read_text()
    srcs = re.findall(r"""src=['"]([^'"]+)['"]""", text)
    assert len(srcs) >= 38
    # figures as SVG documents, the animations as GIFs
    assert all(s.startswith(("data:image/svg+xml;base64,", "data:image/gif;base64,")) for s in srcs)
    import base64

    for s in srcs:
        if s.startswith("data:image/svg+xml"):  # each a whole SVG document
            svg = base64.b64decode(s.split(",", 1)[1]).decode("utf-8")
            assert svg.lstrip().startswith("<?xml") and svg.rstrip().endswith("</svg>")
    assert "http://" not in text and "https://" not in text
    assert "<link" not in text and "<script" not in text
    assert "Table II" in text and "claims" in text


class _Cells(__import__("html.parser").parser.HTMLParser):
    """The text of every table cell (``th`` and ``td``) of an HTML page."""

    def __init__(self) -> None:
        super().__init__()
        self.cells: list[str] = []
        self._open: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag in ("td", "th"):
            self._open = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._open is not None:
            self.cells.append("".join(self._open))
            self._open = None

    def handle_data(self, data):
        if self._open is not None:
            self._open.append(data)


PYTHON_REPR = re.compile(
    r"""\{\s*['"]|\[\s*['"\d.-]|\(\s*['"]"""  # a dict, a list, a tuple of strings
    r"|\(\s*-?[\d.e+-]+(\s*,\s*-?[\d.e+-]+)+\s*,?\s*\)"  # a tuple of numbers
    r"|\b(np|numpy)\.\w+\(|\barray\(|\b(None|nan|inf)\b|<\w[\w.]* object at 0x"
)
"""What a Python repr leaves in text: ``{'m': 0.3``, ``[0.1, ...]``, ``(1, 2)``,
``np.float64(``, ``array(``, ``None``, ``nan``, ``<... object at 0x``."""


@pytest.mark.parametrize(
    "text",
    [
        "plant mismatch {'m': 0.3, 'Ix': 0.2}",
        "[0.1, 0.2]",
        "gains ('kp', 'kd')",
        "(0.3, -0.2)",
        "np.float64(0.5)",
        "array([1.])",
        "None",
        "nan",
        "<quadblf.control.pid.PID object at 0x7f00>",
    ],
)
def test_the_repr_pattern_finds_reprs(text):
    assert PYTHON_REPR.search(text)


def test_no_table_cell_of_the_report_shows_a_python_repr(study):
    parser = _Cells()
    parser.feed((study / "report.html").read_text(encoding="utf-8"))
    cells = parser.cells
    assert len(cells) > 500
    # words that look alike but are not reprs: a section number, units, a list in prose
    for fine in ("paper gains (7.1)", "(m)", "hover needs U1 = m g (0.618, 0.804 N for"):
        assert not PYTHON_REPR.search(fine), fine
    found = [c for c in cells if PYTHON_REPR.search(c)]
    assert not found, found[:10]
    # the mambo adaptive run's plant, in words (it printed {'m': 0.3, ...})
    assert any("plant mismatch m +30 %, Ix +20 %, Iy −20 %, Iz +20 %" in c for c in cells)


def test_report_embeds_one_animation_per_controller_by_default(study):
    import base64
    import io

    from PIL import Image

    text = (study / "report.html").read_text()
    gifs = re.findall(r"""src=['"]data:image/gif;base64,([^'"]+)['"]""", text)
    assert len(gifs) == 3  # backstepping, adaptive, BLF of the paper variant
    total = 0
    for data in gifs:
        raw = base64.b64decode(data)
        total += len(raw)
        with Image.open(io.BytesIO(raw)) as im:
            # 5 frames a second at 3 s of flight per second: a frame every 0.6 s, 0 to 30 s
            assert im.n_frames == 51 and im.size == (612, 344)
            assert im.info["duration"] == 200  # ms a frame (1000 / 5)
    assert total < 900e3  # about 200 kB each (stated under each in the report)
    assert text.count("figure class='animation'") == 3


def test_manifest_lists_every_setting(study):
    manifest = json.loads((study / "manifest.json").read_text())
    assert manifest["version"] and manifest["wall_time_s"] > 0 and "seeds" in manifest
    for e in manifest["runs"]:
        s = e["settings"]
        assert set(s) >= {
            "controller",
            "vehicle",
            "plant",
            "reference",
            "simulation",
            "vehicle_nominal",
        }
        from quadblf.control import registry

        names = registry.get(e["controller"]).gains_class().names()
        assert list(s["controller"]["gains"]) == list(names)
        assert {"derivatives", "filter_omega", "filter_zeta", "max_tilt", "thrust_floor"} <= set(
            s["controller"]["outer"]
        )
        assert s["simulation"]["dt"] == 0.001 and s["simulation"]["duration"] == 30.0
        if e["controller"] == "blf":
            assert set(s["controller"]["constraints"]) == {"phi", "theta", "psi", "z", "x", "y"}
        if e["controller"] == "adaptive":
            assert {"gamma", "normalize", "b_interval"} <= set(s["controller"])
    mambo_ad = next(e for e in manifest["runs"] if e["key"] == "mambo/adaptive")
    assert mambo_ad["settings"]["vehicle"]["m"] == pytest.approx(0.063 * 1.3)
    assert mambo_ad["settings"]["vehicle_nominal"]["m"] == pytest.approx(0.063)
    assert mambo_ad["settings"]["plant"]["rotor_saturation"] is True


def test_claim_verdicts_follow_the_data(study):
    manifest, results = load_study(study)
    base = {(c.variant, c.claim): c.verdict for c in evaluate_claims(manifest, results)}
    key = ("mambo", "Backstepping and adaptive violate the same bounds")
    assert base[key] == "does not hold"  # with the paper's bounds, neither violates here
    tight = evaluate_claims(manifest, results, constraints=Constraints(x=0.1))
    flipped = {(c.variant, c.claim): c.verdict for c in tight}
    assert flipped[key] == "holds"  # the t = 3 s jump (0.148 m) now leaves a 0.1 m bound
    # tightening the bound also flips "BLF never violates" for the BLF run
    assert base[("mambo", "BLF never violates its constraints")] == "holds"
    assert flipped[("mambo", "BLF never violates its constraints")] == "does not hold"
    # convergence verdict follows the tolerance
    loose = {
        (c.variant, c.claim): c.verdict
        for c in evaluate_claims(manifest, results, convergence_tol=2.0)
    }
    strict = {
        (c.variant, c.claim): c.verdict
        for c in evaluate_claims(manifest, results, convergence_tol=1e-6)
    }
    assert loose[("mambo", "BLF converges within 5 s")] == "holds"
    assert strict[("mambo", "BLF converges within 5 s")] == "does not hold"


def test_plot_regenerates_figures_from_saved_data_alone(study, monkeypatch):
    import quadblf.sim.single

    def no_simulation(*a, **k):
        raise AssertionError("plot must not simulate")

    monkeypatch.setattr(quadblf.sim.single, "simulate", no_simulation)
    monkeypatch.setattr("quadblf.experiments.paper.simulate", no_simulation)
    target = study / "paper" / "figures" / "fig04_backstepping_positions.png"
    target.unlink()
    (study / "report.html").unlink()
    assert main(["plot", str(study)]) == 0
    assert target.stat().st_size > 5000
    assert (study / "report.html").stat().st_size > 100000


def test_plot_on_a_folder_without_manifest_fails_cleanly(tmp_path):
    assert main(["plot", str(tmp_path)]) == 2


def test_timeseries_columns_for_every_run(study):
    df = pd.read_parquet(study / "mambo" / "adaptive" / "timeseries.parquet").head(5)
    assert {"b_z_hat", "U1_applied", "w1"} <= set(df.columns)
    assert np.isfinite(df.to_numpy(dtype=float)).all()
    assert not math.isnan(float(df["t"].iloc[0]))


def test_baselines_section_is_measured_from_the_saved_series(study):
    from quadblf.experiments.paper import baseline_names

    names = baseline_names()
    assert set(names) >= {"pid", "se3", "lqr"}
    manifest = json.loads((study / "manifest.json").read_text())
    for variant in ("paper", "mambo"):
        rows = pd.read_csv(study / "tables" / f"baselines_{variant}.csv")
        assert list(rows["controller"]) == ["backstepping", "adaptive", "blf", *names]
        for _, row in rows.iterrows():
            key = next(
                e["key"]
                for e in manifest["runs"]
                if e["variant"] == variant
                and e["controller"] == row["controller"]
                and (e["main"] or e.get("group") == "baselines")
            )
            df = pd.read_parquet(study / key / "timeseries.parquet")
            late = df["t"] >= 10.0
            err = np.sqrt(sum((df[a] - df[f"{a}_d"]) ** 2 for a in ("x", "y", "z")))
            # the table was computed from the same float64 series (the CSV writer keeps 9
            # digits of the table's numbers)
            assert row["max_pos_err_after_10s"] == pytest.approx(
                err[late].max(), rel=1e-8, abs=1e-12
            )
            rmse_x = math.sqrt(((df["x"] - df["x_d"]) ** 2).mean())
            assert row["rmse_x"] == pytest.approx(rmse_x, rel=1e-8, abs=1e-12)
        base = rows[rows["group"] == "baselines"]
        assert set(base["status"]) == {"completed"}
        if variant == "mambo":  # the issue's target, with rotor limits
            assert (base["max_pos_err_after_10s"] < 0.05).all()
        figs = study / variant / "figures"
        for name in ("baselines_errors", "baselines_thrust"):
            assert (figs / f"{name}.png").stat().st_size > 5000
    text = (study / "report.html").read_text()
    assert "The paper's controllers beside the baselines" in text
    for n in names:
        assert f"<td>{n}</td>" in text


# --- issue 18, item 2: Table II and the claims against the saved data -------------------------


def test_table2_equals_an_rmse_written_here_from_the_saved_series(study):
    """sqrt(mean((desired - actual)^2)) over every saved sample, angles in degrees,
    computed from timeseries.parquet with pandas alone (not quadblf.results.metrics)."""
    with open(study / "tables" / "table2.csv") as fh:
        rows = list(csv.DictReader(fh))
    checked = 0
    for row in rows:
        ts = pd.read_parquet(study / row["variant"] / row["controller"] / "timeseries.parquet")
        a = row["axis"]
        e = (ts[f"{a}_d"] - ts[a]).to_numpy()
        if a in ("phi", "theta", "psi"):
            e = e * (180.0 / math.pi)
        mine = math.sqrt(float(np.sum(e * e)) / e.size)
        # float64 series; the table's CSV keeps 9 significant digits (relative 5e-10); an N-1
        # mean changes the value by 1/(2N) ~ 2e-5
        assert float(row["ours"]) == pytest.approx(mine, rel=2e-9, abs=1e-13), row
        checked += 1
    assert checked == 36


def _set_errors(r, errors: dict, t_from: float = 0.0):
    """A copy of ``r`` whose state is desired - error (desired - actual = error) from t_from."""
    import dataclasses

    from quadblf._names import STATE_NAMES

    x = r.x.copy()
    m = r.t >= t_from
    for axis, err in errors.items():
        j = STATE_NAMES.index(axis)
        x[m, j] = r.desired(axis)[m] - np.broadcast_to(err, r.t.shape)[m]
    return dataclasses.replace(r, x=x)


def _exact(r, t_from: float = 0.0):
    return _set_errors(r, {a: 0.0 for a in ("x", "y", "z", "phi", "theta", "psi")}, t_from)


def _verdicts(manifest, results, variant):
    return {c.claim: c.verdict for c in evaluate_claims(manifest, results) if c.variant == variant}


def _comparable_variants(manifest, results):
    out = []
    for variant in ("paper", "mambo"):
        v = _verdicts(manifest, results, variant)
        if v and "not comparable" not in v.values():
            out.append(variant)
    assert out, "no variant whose six claims are all comparable"
    return out


def test_every_claim_verdict_flips_with_data_made_to_flip_it(study):
    """Each of the six claims, on data edited to make it hold and to make it fail."""
    import dataclasses

    manifest, results = load_study(study)
    for variant in _comparable_variants(manifest, results):
        key = {c: f"{variant}/{c}" for c in ("backstepping", "adaptive", "blf")}
        classical = (
            f"{variant}/backstepping_mismatch"
            if f"{variant}/backstepping_mismatch" in results
            else key["backstepping"]
        )

        def edited(changes, base=results, variant=variant):
            new = dict(base)
            new.update(changes)
            return _verdicts(manifest, new, variant)

        # 1. heave force: the steady U1 (last 1 s) set to the paper's values, then reversed
        def with_u1(r, value):
            u = r.u.copy()
            u[r.t >= r.t[-1] - 1.0, 0] = value
            return dataclasses.replace(r, u=u)

        claim = "Less heave force with BLF: 0.6 N (BLF), 0.8 N (adaptive), 0.9 N (backstepping)"
        paper_u = {"blf": 0.6, "adaptive": 0.8, "backstepping": 0.9}
        good = {key[c]: with_u1(results[key[c]], v) for c, v in paper_u.items()}
        assert edited(good)[claim] == "holds"
        bad = dict(good, **{key["blf"]: with_u1(results[key["blf"]], 0.66)})  # 0.06 N off
        assert edited(bad)[claim] == "does not hold"
        rev = {key[c]: with_u1(results[key[c]], 1.5 - v) for c, v in paper_u.items()}
        assert edited(rev)[claim] == "does not hold"

        # 2. BLF converges within 5 s: exact from 4.9 s, then a 0.1 m excursion at 20 s
        claim = "BLF converges within 5 s"
        blf = _set_errors(results[key["blf"]], {"x": 0.2, "y": 0.0, "z": 0.0})
        blf = _exact(blf, 4.9)
        assert edited({key["blf"]: blf})[claim] == "holds"
        late = _set_errors(blf, {"x": np.where(np.abs(blf.t - 20.0) < 0.01, 0.1, 0.0)})
        assert edited({key["blf"]: late})[claim] == "does not hold"

        # 3./4. violations: every run exact, then one sample beyond the x bound (5 m)
        spike = {"x": np.where(np.abs(results[key["blf"]].t - 10.0) < 5e-4, 6.0, 0.0)}
        clean = {k: _exact(results[k]) for k in key.values()}
        v = edited(clean)
        assert v["BLF never violates its constraints"] == "holds"
        assert v["Backstepping and adaptive violate the same bounds"] == "does not hold"
        v = edited(dict(clean, **{key["blf"]: _set_errors(clean[key["blf"]], spike)}))
        assert v["BLF never violates its constraints"] == "does not hold"
        both = {k: _set_errors(clean[key[k]], spike) for k in ("backstepping", "adaptive")}
        v = edited(dict(clean, **{key[k]: r for k, r in both.items()}))
        assert v["Backstepping and adaptive violate the same bounds"] == "holds"
        v = edited(dict(clean, **{key["backstepping"]: both["backstepping"]}))
        assert v["Backstepping and adaptive violate the same bounds"] == "does not hold"

        # 5. BLF smallest RMSE: BLF exact (others untouched), then BLF worse on one axis
        claim = "BLF has the smallest RMSE (Table II)"
        assert edited({key["blf"]: clean[key["blf"]]})[claim] == "holds"
        worse = _set_errors(clean[key["blf"]], {"psi": 0.01})
        others = {
            key[c]: _set_errors(clean[key[c]], {"psi": 0.001}) for c in ("backstepping", "adaptive")
        }
        assert edited(dict(others, **{key["blf"]: worse}))[claim] == "does not hold"

        # 6. adaptive removes the classical x error: less than half of it in the last 10 s
        claim = "Adaptive (and BLF) remove the classical x error"
        cl = _set_errors(results[classical], {"x": 0.03})
        assert (
            edited(
                {classical: cl, key["adaptive"]: _set_errors(results[key["adaptive"]], {"x": 0.01})}
            )[claim]
            == "holds"
        )
        assert (
            edited(
                {classical: cl, key["adaptive"]: _set_errors(results[key["adaptive"]], {"x": 0.02})}
            )[claim]
            == "does not hold"
        )


def test_tuned_table_pairs_hand_set_and_tuned_presets_measured_from_saved_series(study):
    from quadblf.control import registry

    manifest = json.loads((study / "manifest.json").read_text())
    rows = pd.read_csv(study / "tables" / "tuned_mambo.csv")
    tuned = [n for n in registry.names() if "tuned" in registry.get(n).presets]
    assert tuned, "no controller declares a tuned preset"
    assert list(rows["controller"]) == [n for n in tuned for _ in range(2)]
    assert list(rows["group"][1::2]) == ["tuned"] * len(tuned)
    assert "tuned" not in set(rows["group"][0::2])
    for _, row in rows.iterrows():
        entry = next(
            e
            for e in manifest["runs"]
            if e["variant"] == "mambo"
            and e["controller"] == row["controller"]
            and (
                e.get("group") == "tuned"
                if row["group"] == "tuned"
                else (e["main"] or e.get("group") == "baselines")
            )
        )
        df = pd.read_parquet(study / entry["key"] / "timeseries.parquet")
        rmse_z = math.sqrt(((df["z"] - df["z_d"]) ** 2).mean())
        assert row["rmse_z"] == pytest.approx(rmse_z, rel=1e-8, abs=1e-12)
    text = (study / "report.html").read_text()
    assert "Each controller tuned with the same budget" in text
    assert (
        "Each controller tuned with the same budget"
        in (study / "tables" / "baselines.md").read_text()
    )


# --- issue 12, item 5: the compact study (the default) --------------------------------------


def _folder_bytes(path):
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def test_the_default_study_folder_is_at_most_30_mb(compact_study, study):
    size = _folder_bytes(compact_study)
    assert size <= 30e6, f"{size / 1e6:.1f} MB"
    assert size < 0.5 * _folder_bytes(study)  # and the full save is the larger by far


def test_compact_tables_equal_those_recomputed_from_every_sample(compact_study, study):
    """The compact study's tables, built from the numbers saved in metrics.json, are the
    very tables the full-sample study recomputes from its float64 series."""
    names = sorted(p.name for p in (study / "tables").glob("*.csv"))
    assert {"table2.csv", "claims.csv", "runs.csv", "baselines_mambo.csv"} <= set(names)
    # but the section "Keeping inside the bounds", whose runs are flown apart from the
    # study's (not read from its series) and whose compute times are this machine's
    names.remove("bounds.csv")
    for name in names:
        assert (compact_study / "tables" / name).read_bytes() == (
            study / "tables" / name
        ).read_bytes(), name


def test_compact_series_are_every_kth_sample_of_the_full_series(compact_study, study):
    manifest = json.loads((study / "manifest.json").read_text())
    for e in manifest["runs"]:
        full = pd.read_parquet(study / e["key"] / "timeseries.parquet")
        part = pd.read_parquet(compact_study / e["key"] / "timeseries.parquet")
        n = len(full)
        k = max(1, math.ceil((n - 1) / 3000))  # written here, not taken from quadblf.files
        rows = sorted(set(range(0, n, k)) | {n - 1})
        assert len(part) == len(rows) <= 3001
        expect = full.iloc[rows].reset_index(drop=True)
        assert list(part.columns) == list(expect.columns)
        np.testing.assert_array_equal(part["t"].to_numpy(), expect["t"].to_numpy())
        for c in expect.columns:
            if expect[c].dtype == np.float64 and c != "t":
                assert part[c].dtype == np.float32
                np.testing.assert_array_equal(part[c].to_numpy(), expect[c].to_numpy(np.float32))
        meta = json.loads((compact_study / e["key"] / "metrics.json").read_text())
        assert meta["files"]["timeseries.parquet"]["every"] == k
        assert load_result(compact_study / e["key"]).compact_every == k


def test_a_compact_study_refuses_to_be_measured_against_other_bounds(compact_study):
    from quadblf.errors import ConfigError

    manifest, results = load_study(compact_study)
    evaluate_claims(manifest, results)  # the bounds it was saved with
    with pytest.raises(ConfigError, match="--timeseries parquet"):
        evaluate_claims(manifest, results, constraints=Constraints(x=0.1))
    with pytest.raises(ConfigError, match="convergence_tol"):
        evaluate_claims(manifest, results, convergence_tol=2.0)


def test_plot_rebuilds_the_compact_study_identically(compact_study, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(compact_study, copy)
    for f in (copy / "tables").glob("*"):
        f.unlink()
    assert main(["plot", str(copy)]) == 0
    for f in (compact_study / "tables").glob("*.csv"):
        assert (copy / "tables" / f.name).read_bytes() == f.read_bytes(), f.name


def test_summary_gives_each_claims_verdict_and_links_to_its_row(study):
    page = (study / "report.html").read_text(encoding="utf-8")
    summary = page[page.index("<section class='summary'>") : page.index("</section>")]
    with open(study / "tables" / "claims.csv") as fh:
        verdict_of = {(c["variant"], c["claim"]): c["verdict"] for c in csv.DictReader(fh)}
    table = re.search(r"<table class='verdicts'>(.*?)</table>", summary)[1]
    columns = re.findall(r"<th>(\w+) variant</th>", table)
    assert columns == ["paper", "mambo"]
    rows = re.findall(r"<tr><td>([^<]*)</td>(.*?)</tr>", table)
    assert len(rows) * len(columns) == len(verdict_of) == 12  # six claims, two variants
    classes = {"holds": "ok", "does not hold": "bad", "not comparable": "nc"}
    for claim, rest in rows:
        cells = re.findall(r"<td class='(\w*)'><a href='#(claim-[^']+)'>([^<]+)</a></td>", rest)
        assert len(cells) == len(columns)
        for variant, (cls, anchor, verdict) in zip(columns, cells, strict=True):
            # the verdict of this claim in this column's variant, coloured as in the table
            assert verdict == verdict_of[(variant, html_unescape(claim))], (variant, claim)
            assert cls == classes[verdict]
            # and its link goes to that claim's row of that variant in the claims table
            row = re.search(rf"<tr id='{anchor}'>(.*?)</tr>", page)
            assert row, anchor
            tds = [re.sub(r"<[^>]+>", "", td) for td in re.findall(r"<td[^>]*>(.*?)</td>", row[1])]
            assert (tds[0], html_unescape(tds[1]), tds[4]) == (
                variant,
                html_unescape(claim),
                verdict,
            )


def html_unescape(text: str) -> str:
    import html

    return html.unescape(text)


def test_summary_names_the_lowest_position_rmse_of_the_completed_mambo_runs(study):
    # recomputed here from runs.csv: RMS of the position error norm = sqrt(sum of RMSE^2)
    with open(study / "tables" / "runs.csv") as fh:
        runs = [r for r in csv.DictReader(fh) if r["run"].startswith("mambo/")]
    done = [r for r in runs if r["status"] == "completed"]
    assert len(done) < len(runs)  # runs that stopped early are in the study
    score = {r["run"]: math.sqrt(sum(float(r[f"rmse_{a}"]) ** 2 for a in "xyz")) for r in done}
    best = min(score, key=score.get)
    page = html_unescape((study / "report.html").read_text(encoding="utf-8"))
    summary = page[page.index("<section class='summary'>") : page.index("</section>")]
    found = re.search(r"Best tracking on the real Mambo</b>[^<]*<b>([^<]+)</b>, ([^ ]+) m", summary)
    named = re.search(r"Best tracking on the real Mambo</b>.*?<code>([^<]+)</code>", summary)
    assert named and named[1] == best
    assert found and float(found[2]) == pytest.approx(score[best], rel=5e-3)
    manifest = json.loads((study / "manifest.json").read_text())
    controller = next(e["controller"] for e in manifest["runs"] if e["key"] == best)
    assert found[1] in (controller, "BLF")
    assert "position RMSE" in summary and f"{len(done)} of the variant's {len(runs)}" in summary
    # what the report holds and leaves out: the animations made, and no note of none
    assert "3 animations</a>" in summary and "--no-animations" not in summary
    # the runs that stopped early are said to be left out, each by name
    for r in runs:
        if r["status"] != "completed":
            assert f"<code>{r['run']}</code>" in summary and r["status"] in summary


def test_every_link_of_the_report_has_its_target_and_every_section_is_in_the_contents(study):
    page = (study / "report.html").read_text(encoding="utf-8")
    ids = re.findall(r"""\sid=['"]([^'"]+)['"]""", page)
    assert len(ids) == len(set(ids))  # unique
    links = re.findall(r"""href=['"]#([^'"]+)['"]""", page)
    assert len(links) > 30
    assert not set(links) - set(ids)
    nav = page[page.index("<nav id='contents'") : page.index("</nav>")]
    in_contents = set(re.findall(r"""href=['"]#([^'"]+)['"]""", nav))
    sections = re.findall(r"<h([23]) id='([^']+)'>", page)
    assert {"summary", "runs", "table-ii", "baselines", "claims", "animations", "settings"} <= {
        s for _, s in sections
    }
    assert len(re.findall(r"<h[23][ >]", page)) == len(sections) + 1  # all but Contents' own
    assert {s for _, s in sections} == in_contents
    # the summary comes first, then the contents, then the sections
    assert page.index("id='summary'") < page.index("id='contents'") < page.index("id='variants'")


def test_the_bounds_section_measures_mpc_and_the_cbf_filter_on_the_mambo(compact_study):
    """Issue 28's must-show, as the study measures it: MPC and the CBF filter over
    backstepping keep every paper bound on the real Mambo with rotor limits; the filter
    over PID does not (its desired roll jumps at t = 3 s, docs/constraints.md); every
    method flew the same perturbed draws."""
    with open(compact_study / "tables" / "bounds.csv") as fh:
        rows = list(csv.DictReader(fh))
    nominal = {(r["variant"], r["method"]): r for r in rows if r["case"] == "nominal"}
    assert len(nominal) == 12
    for method in ("mpc", "cbf (backstepping)", "blf"):
        r = nominal[("mambo", method)]
        assert r["status"] == "completed" and r["violations"] == "0", r
        assert float(r["margin"]) < 1.0
    assert nominal[("mambo", "cbf (pid)")]["axes_left"] == "phi"
    assert float(nominal[("mambo", "mpc")]["period_ms"]) == 20.0
    assert float(nominal[("mambo", "mpc")]["median_ms"]) > 0.0
    tuned = {r["method"]: r for r in rows if r["case"] == "tuned"}
    assert set(tuned) == {m for v, m in nominal if v == "mambo"}
    assert {r["variant"] for r in tuned.values()} == {"mambo"}
    for m, r in tuned.items():  # the tuned gains flew: not the default preset's run
        assert r["rmse_x"] != nominal[("mambo", m)]["rmse_x"], m
    draws = [r for r in rows if r["case"] not in ("nominal", "tuned")]
    assert len(draws) == 4 * 6
    for case in {r["case"] for r in draws}:  # the same draw for every method
        masses = {r["mass_error"] for r in draws if r["case"] == case}
        assert len(masses) == 1, case
    page = (compact_study / "report.html").read_text(encoding="utf-8")
    assert "<h2 id='bounds'>Keeping inside the bounds</h2>" in page
    assert "Every method with its gains tuned by quadblf tune with the same budget (cma, 24" in page
    assert "<figure id='fig-bounds-margins'><img alt='Largest |e|/bound over time" in page
    for suffix in ("svg", "png"):
        assert (compact_study / "bounds" / "figures" / f"margins.{suffix}").stat().st_size > 5000
    assert "measured 20" in page  # when and where its compute times were measured
