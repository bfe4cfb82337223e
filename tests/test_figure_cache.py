"""The report draws only what changed (issue 27, item 2): a figure is kept when what it is
drawn from is unchanged, and drawn again whenever its data, its bounds, its files or the
code that draws it changed.

Which figures are drawn is counted by wrapping ``report._render`` (``workers=1``: every
figure in this process). The figures each run is drawn into are written here from the
manifest, not taken from the report's own code.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import quadblf.experiments.figure_cache as figure_cache
import quadblf.experiments.report as report
from quadblf.cli import main
from quadblf.experiments import build_outputs, load_study
from quadblf.model.constraints import Constraints

COMPARISONS = {"compare_errors", "compare_thrust", "compare_margins"}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A short ``reproduce`` of the paper variant, every sample saved, GIFs included."""
    out = tmp_path_factory.mktemp("cache") / "study"
    argv = ["reproduce", "--variant", "paper", "--duration", "2", "--timeseries", "parquet"]
    assert main([*argv, "--certify-runs", "0", "--out", str(out)]) == 0
    return out


@pytest.fixture
def copy(study, tmp_path):
    """The study without its figures, GIFs and digests."""
    dest = tmp_path / "study"
    shutil.copytree(study, dest)
    for name in _figure_files(dest):
        (dest / "paper" / name).unlink()
    return dest


@pytest.fixture
def drawn(monkeypatch):
    """The names of the figures and GIFs drawn (``report._render`` calls), in this process."""
    names: list[str] = []
    real = report._render

    def counted(job, s):
        names.append(job.path.name)
        return real(job, s)

    monkeypatch.setattr(report, "_render", counted)
    return names


def _figure_files(root: Path) -> dict[str, bytes]:
    """The report's figures, GIFs and their digests (not the certify table's figure)."""
    return {
        str(p.relative_to(root / "paper")): p.read_bytes()
        for p in sorted((root / "paper").rglob("*"))
        if p.is_file() and p.suffix in (".png", ".svg", ".gif", ".digest")
    }


def _all_figures(root: Path) -> set[str]:
    names = {p.stem for p in (root / "paper" / "figures").glob("*.png")}
    return names | {p.name for p in (root / "paper" / "animations").glob("*.gif")}


def _rows(info):
    return [(f["title"], f["explain"], f["width"], Path(f["png"]).name, f["data"]) for f in info]


def test_an_unchanged_study_is_drawn_once_and_then_kept(copy, drawn):
    first = build_outputs(copy, workers=1, animations=True)
    n = len(drawn)
    assert n == len(_all_figures(copy)) >= 20  # every figure and GIF had no digest yet
    before = _figure_files(copy)
    assert sum(k.endswith(".digest") for k in before) == n
    again = build_outputs(copy, workers=1, animations=True)
    assert len(drawn) == n  # nothing drawn the second time
    assert _figure_files(copy) == before  # not even rewritten (the SVGs carry their date)
    # the report lists the same figures, with the same titles, sizes and embedded SVGs
    assert _rows(again["figures"]["paper"]) == _rows(first["figures"]["paper"])


def _scale_column(study: Path, key: str, column: str, factor: float) -> None:
    """Change one saved series of run ``key`` as a new run would: the file and the digests
    ``metrics.json`` and the manifest keep of it."""
    run = study / key
    df = pd.read_parquet(run / "timeseries.parquet")
    df[column] = df[column] * factor
    df.to_parquet(run / "timeseries.parquet")
    meta = json.loads((run / "metrics.json").read_text())
    data = (run / "timeseries.parquet").read_bytes()
    meta["files"]["timeseries.parquet"]["sha256"] = hashlib.sha256(data).hexdigest()
    (run / "metrics.json").write_text(json.dumps(meta))
    manifest = json.loads((study / "manifest.json").read_text())
    for e in manifest["runs"]:
        if e["key"] == key:
            e["metrics_sha256"] = hashlib.sha256((run / "metrics.json").read_bytes()).hexdigest()
    (study / "manifest.json").write_text(json.dumps(manifest))


def test_a_changed_run_redraws_the_figures_drawn_from_it_and_no_other(copy, drawn):
    build_outputs(copy, workers=1, animations=True)
    drawn.clear()
    manifest = json.loads((copy / "manifest.json").read_text())
    blf = next(e for e in manifest["runs"] if e["variant"] == "paper" and e["controller"] == "blf")
    assert blf["main"]
    _scale_column(copy, blf["key"], "x", 1.001)  # the flown x, a little off
    build_outputs(copy, workers=1, animations=True)
    # BLF's own five figures, its GIF, and every figure that overlays the main runs
    own = {p.stem for p in (copy / "paper" / "figures").glob("fig1[4-8]_blf_*.png")}
    expected = own | {"blf.gif"} | COMPARISONS
    expected |= {p.stem for p in (copy / "paper" / "figures").glob("baselines_*.png")}
    assert len(own) == 5
    assert sorted(drawn) == sorted(expected)
    # the adaptive estimates and backstepping's figures were kept
    assert "adaptive_estimates" not in drawn and not any("backstepping" in d for d in drawn)


def test_changed_bounds_redraw_every_figure(copy, drawn):
    build_outputs(copy, workers=1)
    n = len(drawn)
    drawn.clear()
    build_outputs(copy, workers=1, constraints=Constraints(x=0.3, y=0.3, z=0.4))
    assert len(drawn) == n


def test_changed_plotting_code_redraws_every_figure(copy, drawn, monkeypatch):
    build_outputs(copy, workers=1, animations=True)
    n = len(drawn)
    drawn.clear()
    real = figure_cache.code_fingerprint
    monkeypatch.setattr(figure_cache, "code_fingerprint", lambda: "0" * 64 + real()[64:])
    build_outputs(copy, workers=1, animations=True)
    assert len(drawn) == n


def test_the_code_fingerprint_follows_every_source_file_and_the_rc_settings(tmp_path, monkeypatch):
    import matplotlib

    from quadblf._compile import jit

    # the fingerprint holds the digest of the package's sources ...
    code = figure_cache.code_fingerprint()
    monkeypatch.setattr(jit, "SOURCE_DIGEST", "1" * 64)
    assert figure_cache.code_fingerprint() != code
    monkeypatch.undo()
    assert figure_cache.code_fingerprint() == code
    # ... which an edit of the plotting code changes
    pkg = Path(figure_cache.__file__).resolve().parents[1]
    tree = tmp_path / "quadblf"
    shutil.copytree(pkg, tree, ignore=shutil.ignore_patterns("__pycache__"))
    before = jit.source_digest(tree)
    plots = tree / "plots.py"
    plots.write_text(plots.read_text().replace('"tab:blue",', '"tab:cyan",', 1))
    assert jit.source_digest(tree) != before
    # and Matplotlib's settings, those that change a saved figure
    with matplotlib.rc_context({"lines.linewidth": 3.0}):
        assert figure_cache.code_fingerprint() != code
    assert figure_cache.code_fingerprint() == code
    backend = matplotlib.get_backend()
    fallback = matplotlib.rcParams["backend_fallback"]
    matplotlib.use("Agg", force=False)  # as quadblf certify does: 'agg' becomes 'Agg'
    try:
        assert figure_cache.code_fingerprint() == code
    finally:
        matplotlib.use(backend)
        matplotlib.rcParams["backend_fallback"] = fallback


def test_an_edited_or_missing_figure_file_is_drawn_again(copy, drawn):
    build_outputs(copy, workers=1)
    drawn.clear()
    figs = copy / "paper" / "figures"
    png = figs / "fig14_blf_positions.png"
    png.write_bytes(png.read_bytes()[:-100])  # truncated
    (figs / "compare_thrust.svg").unlink()
    (figs / "fig07_backstepping_position_errors.digest").unlink()  # an interrupted drawing
    build_outputs(copy, workers=1)
    assert sorted(drawn) == [
        "compare_thrust",
        "fig07_backstepping_position_errors",
        "fig14_blf_positions",
    ]
    build_outputs(copy, workers=1)
    assert len(drawn) == 3


def test_a_link_planted_at_a_figure_is_not_kept(copy, drawn, tmp_path):
    build_outputs(copy, workers=1)
    drawn.clear()
    png = copy / "paper" / "figures" / "fig14_blf_positions.png"
    outside = tmp_path / "outside.png"
    outside.write_bytes(png.read_bytes())  # the very bytes: only the link is wrong
    png.unlink()
    png.symlink_to(outside)
    build_outputs(copy, workers=1)
    assert drawn == ["fig14_blf_positions"]
    assert not png.is_symlink() and outside.read_bytes() == png.read_bytes()


def test_each_figure_is_given_only_the_runs_its_digest_covers(study):
    """``_draw`` receives the runs of ``_sources`` and nothing else: whatever it reads
    is in the figure's digest (a figure drawing a run not in its sources raises)."""
    manifest, _ = load_study(study)
    jobs = report._figure_jobs(study, manifest, ["paper"])
    sources = {job.path.name: {e["key"] for e in report._sources(job, manifest)} for job in jobs}
    main_runs = {e["key"] for e in manifest["runs"] if e["main"]}
    baselines = {e["key"] for e in manifest["runs"] if e.get("group") == "baselines"}
    assert sources["fig14_blf_positions"] == {"paper/blf"}
    assert sources["adaptive_estimates"] == {"paper/adaptive"}
    for name in COMPARISONS:
        assert sources[name] == main_runs
    assert sources["baselines_errors"] == main_runs | baselines and baselines


def test_a_second_reproduce_copies_the_unchanged_figures_and_draws_none(
    study, tmp_path, monkeypatch
):
    out = tmp_path / "out"
    shutil.copytree(study, out)
    before = _figure_files(out)
    drawn: list[str] = []
    started: list[int] = []
    real_render, real_start = report._render, report._start_pool
    monkeypatch.setattr(report, "_render", lambda job, s: drawn.append(1) or real_render(job, s))
    monkeypatch.setattr(
        report, "_start_pool", lambda n, o, c: started.append(n) or real_start(n, o, c)
    )
    argv = ["reproduce", "--variant", "paper", "--duration", "2", "--timeseries", "parquet"]
    # with the certify table: it draws a figure of its own, switching Matplotlib to Agg
    assert main([*argv, "--certify-runs", "4", "--out", str(out)]) == 0
    assert drawn == [] and started == []  # no figure drawn, no drawing process started
    # the same files (a figure drawn again would differ: each SVG holds its date)
    assert _figure_files(out) == before
    page = (out / "report.html").read_text()
    bounds = len(list((out / "bounds" / "figures").glob("*.png")))  # the margins figure
    assert bounds == 1
    assert page.count("data:image/svg+xml;base64,") == len(_all_figures(out)) - 3 + bounds
    # runs changed by other settings: every figure is drawn, in drawing processes again
    argv[argv.index("--duration") + 1] = "1.5"
    assert main([*argv, "--certify-runs", "0", "--out", str(out)]) == 0
    assert drawn and (started or report._workers(None) == 1)
    digests = {k: v for k, v in _figure_files(out).items() if k.endswith(".digest")}
    assert len(digests) == len(_all_figures(out))
    assert all(before[k] != v for k, v in digests.items())


def test_digests_of_two_loads_of_the_same_runs_are_equal_and_differ_for_other_runs(study):
    _, a = load_study(study)
    _, b = load_study(study)
    for key in a:
        assert figure_cache.result_digest(a[key]) == figure_cache.result_digest(b[key])
    r = a["paper/blf"]
    digest = figure_cache.result_digest(r)
    r.x[5, 8] = np.nextafter(r.x[5, 8], np.inf)  # one ulp of x at one sample
    assert figure_cache.result_digest(r) != digest
    r.x[5, 8] = b["paper/blf"].x[5, 8]
    r.wall_time += 1.0  # no figure draws the wall time
    assert figure_cache.result_digest(r) == digest
