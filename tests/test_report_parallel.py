"""The report's figures drawn on several processes: the same files as drawn on one.

``build_outputs(workers=1)`` draws everything in the calling process (the code
path of the serial report); ``workers=2`` shares the figures and GIFs with a
worker process started with ``spawn``. Both must write the same files: PNGs
and GIFs byte for byte (the same code, Matplotlib, FreeType and settings draw
them, and Agg's rasterizer and Pillow's encoders are deterministic, so the
tolerance is zero: any difference means a worker drew with other data or
settings), SVGs and ``report.html`` equal once Matplotlib's per-save random ids
and date are taken out.
"""

from __future__ import annotations

import base64
import errno
import io
import multiprocessing
import os
import re
import shutil
import time
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from matplotlib.layout_engine import ConstrainedLayoutEngine

import quadblf.experiments.report as report
from quadblf import Backstepping, SimSettings, simulate
from quadblf.cli import main
from quadblf.experiments import DrawingWorkers, build_outputs, load_study
from quadblf.model.constraints import Constraints
from quadblf.plots import plot_attitude_errors


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A complete short ``reproduce`` of the paper variant (runs, figures, GIFs, report)."""
    out = tmp_path_factory.mktemp("parallel") / "study"
    argv = ["reproduce", "--variant", "paper", "--duration", "2", "--timeseries", "parquet"]
    assert main([*argv, "--out", str(out)]) == 0  # every sample: other bounds may be set
    return out


def _normal_svg(text: str) -> str:
    """An SVG without what differs between two saves of one figure: the date, the ids."""
    text = re.sub(r"<dc:date>[^<]*</dc:date>", "", text)
    return re.sub(r"\b[a-z][0-9a-f]{10}\b", "ID", text)  # clip paths, markers: 'p3b69d67ff5'


def _normal_html(text: str, root: Path) -> str:
    def svg(m: re.Match[str]) -> str:
        return m.group(1) + _normal_svg(base64.b64decode(m.group(2)).decode())

    text = re.sub(r"(data:image/svg\+xml;base64,)([A-Za-z0-9+/=]+)", svg, text)
    # the creation date of the study is the same; the folder names differ
    return text.replace(str(root), "ROOT")


def _files(root: Path) -> dict[str, Path]:
    return {
        str(p.relative_to(root)): p
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.suffix in (".png", ".svg", ".gif", ".html")
    }


def test_two_processes_write_the_same_report_as_one(study, tmp_path, monkeypatch):
    one, two = tmp_path / "one", tmp_path / "two"
    for d in (one, two):
        shutil.copytree(study, d)
        for f in _files(d).values():
            f.unlink()  # what is compared below is written by the build under test
    # bounds other than the study's: the workers must draw with those given here
    bounds = Constraints(phi=0.02, theta=(-0.03, 0.01), z=0.4, x=0.3, y=0.3)
    a = build_outputs(one, workers=1, animations=True, constraints=bounds)
    drawn_here = []
    real_render = report._render

    def counted(job, s):
        drawn_here.append(job.path.name)
        return real_render(job, s)

    monkeypatch.setattr(report, "_render", counted)  # this process only: not the worker
    b = build_outputs(two, workers=2, animations=True, constraints=bounds)
    monkeypatch.undo()
    # the worker drew some figures and this process the others
    n_jobs = sum(len(f) for f in b["figures"].values()) + 3  # + 3 GIFs
    assert 0 < len(drawn_here) < n_jobs
    fa, fb = _files(one), _files(two)
    assert list(fa) == list(fb)
    assert sum(k.endswith(".gif") for k in fa) == 3
    # the figure jobs' PNGs, and the bounds section's margins figure (drawn by the section)
    assert sum(k.endswith(".png") for k in fa) == n_jobs - 3 + 1 >= 20
    assert "bounds/figures/margins.png" in fa
    for name, pa in fa.items():
        pb = fb[name]
        if name.endswith((".png", ".gif")):
            assert pa.read_bytes() == pb.read_bytes(), name
        elif name.endswith(".svg"):
            assert _normal_svg(pa.read_text()) == _normal_svg(pb.read_text()), name
        else:
            assert _normal_html(pa.read_text(), one) == _normal_html(pb.read_text(), two)
    # the report's figure list: same titles, captions, files, in the same order
    for v in a["figures"]:
        rows_a = [
            (f["title"], f["explain"], f["width"], Path(f["png"]).name) for f in a["figures"][v]
        ]
        rows_b = [
            (f["title"], f["explain"], f["width"], Path(f["png"]).name) for f in b["figures"][v]
        ]
        assert rows_a == rows_b
    titles = [f["title"] for f in a["figures"]["paper"]]
    assert titles[0] == "Fig. 4: Real and reference positions (backstepping, paper variant)"
    assert "Barrier margins (paper variant)" in titles
    assert multiprocessing.active_children() == []


def test_workers_started_before_the_study_is_written_draw_the_same_report(
    study, tmp_path, monkeypatch
):
    # quadblf reproduce starts its drawing workers before it simulates: they must read
    # the study when they draw, not when they start
    one, two = tmp_path / "one", tmp_path / "two"
    with DrawingWorkers(two, workers=2) as pool:
        assert not two.exists() and pool.executor is not None
        for d in (one, two):
            shutil.copytree(study, d)
            for f in _files(d).values():
                f.unlink()
        drawn_here = []
        real_render = report._render

        def counted(job, s):
            drawn_here.append(job.path.name)
            return real_render(job, s)

        monkeypatch.setattr(report, "_render", counted)  # this process only
        b = build_outputs(two, pool=pool, animations=True)
        monkeypatch.undo()
        assert pool.executor is not None  # left running for its owner
    assert pool.executor is None
    a = build_outputs(one, workers=1, animations=True)
    n_jobs = sum(len(f) for f in b["figures"].values()) + 3
    assert 0 < len(drawn_here) < n_jobs  # the early workers drew their share
    fa, fb = _files(one), _files(two)
    assert list(fa) == list(fb)
    for name, pa in fa.items():
        if name.endswith((".png", ".gif")):
            assert pa.read_bytes() == fb[name].read_bytes(), name
        elif name.endswith(".svg"):
            assert _normal_svg(pa.read_text()) == _normal_svg(fb[name].read_text()), name
        else:
            assert _normal_html(pa.read_text(), one) == _normal_html(fb[name].read_text(), two)
    assert a["table2"] == b["table2"]
    assert multiprocessing.active_children() == []


def test_workers_started_for_another_folder_are_refused(study, tmp_path):
    with DrawingWorkers(tmp_path / "elsewhere", workers=2) as pool:
        with pytest.raises(ValueError, match="pool"):
            build_outputs(study, pool=pool)
    assert multiprocessing.active_children() == []


def _jobs_and_study(out: Path, n: int):
    manifest, results = load_study(out)
    jobs = report._figure_jobs(out, manifest, ["paper"])[:n]
    return jobs, (manifest, results, report.PAPER_CONSTRAINTS)


def _die(job):  # in the worker process: it dies as if killed
    os._exit(3)


def test_a_worker_that_dies_leaves_its_figures_to_this_process(study, tmp_path, monkeypatch):
    out = tmp_path / "s"
    shutil.copytree(study, out)
    jobs, s = _jobs_and_study(out, 4)
    before = {job.path.name: job.path.with_suffix(".png").read_bytes() for job in jobs}
    for job in jobs:
        job.path.with_suffix(".png").unlink()
    monkeypatch.setattr(report, "_worker_render", _die)
    records = report._render_all(jobs, out, s, workers=2)
    assert [r["png"] for r in records] == [str(j.path.with_suffix(".png")) for j in jobs]
    for job in jobs:  # drawn here instead, the same as in reproduce
        assert job.path.with_suffix(".png").read_bytes() == before[job.path.name]
    assert multiprocessing.active_children() == []


def _full_disk(job):  # in the worker process
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(job.path.with_suffix(".png")))


def test_an_error_in_a_worker_is_raised_here_and_stops_the_workers(study, tmp_path, monkeypatch):
    out = tmp_path / "s"
    shutil.copytree(study, out)
    jobs, s = _jobs_and_study(out, 6)
    monkeypatch.setattr(report, "_worker_render", _full_disk)
    with pytest.raises(OSError, match="No space left") as info:
        report._render_all(jobs, out, s, workers=2)
    assert info.value.filename == str(jobs[0].path.with_suffix(".png"))
    assert multiprocessing.active_children() == []


def test_ctrl_c_while_drawing_leaves_the_previous_output_and_no_worker(
    study, tmp_path, monkeypatch
):
    out = tmp_path / "out"
    shutil.copytree(study, out)
    before = {
        k: p.read_bytes()
        for k, p in sorted((q.relative_to(out), q) for q in out.rglob("*") if q.is_file())
    }
    calls = []
    real_render = report._render

    def interrupted(job, s):  # this process's third figure; the worker is drawing its own
        calls.append(job)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real_render(job, s)

    monkeypatch.setattr(report, "_render", interrupted)
    rc = main(["reproduce", "--variant", "paper", "--duration", "0.3", "--out", str(out)])
    assert rc == 130
    assert multiprocessing.active_children() == []  # stopped, not left drawing
    time.sleep(1.0)  # a worker left running would write into the removed staging folder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    after = {
        k: p.read_bytes()
        for k, p in sorted((q.relative_to(out), q) for q in out.rglob("*") if q.is_file())
    }
    assert after == before
    assert len(calls) == 3


def test_workers_must_be_a_positive_integer(study):
    from quadblf.errors import ConfigError

    for bad in (0, -1, 1.5, True):
        with pytest.raises(ConfigError, match="workers"):
            build_outputs(study, workers=bad)


def test_temporaries_of_a_stopped_worker_are_removed_and_nothing_else(tmp_path):
    job = report._Job("positions", "paper", "paper/blf", tmp_path / "fig14_blf_positions")
    keep = [tmp_path / "fig14_blf_positions.png", tmp_path / ".fig14_blf_positions_x.png.1.tmp"]
    keep += [tmp_path / "fig14_blf_positions.svg", tmp_path / ".fig15_blf_controls.png.a.tmp"]
    gone = [
        tmp_path / ".fig14_blf_positions.png.k2j4.tmp",
        tmp_path / ".fig14_blf_positions.svg.zz.tmp",
    ]
    for p in keep + gone:
        p.write_bytes(b"x")
    report._remove_temporaries(job)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in keep)


def _corners_in_svg(svg: str) -> list[tuple[float, float]]:
    """First points (pt; y from the top) of every patch: axes backgrounds among them."""
    found = re.finditer(r'<g id="patch_\d+">\s*<path d="M ([-\d.]+) ([-\d.]+)', svg)
    return [(float(m.group(1)), float(m.group(2))) for m in found]


def test_each_figure_is_laid_out_once_and_its_svg_keeps_the_png_layout(tmp_path, monkeypatch):
    r = simulate(Backstepping(), settings=SimSettings(duration=4.0))
    fresh = plot_attitude_errors(r, title="t")
    fresh.savefig(io.BytesIO(), format="png", dpi=report.PNG_DPI)  # the PNG's layout alone
    png_layout = [ax.get_position().bounds for ax in fresh.axes]
    runs = []
    real_execute = ConstrainedLayoutEngine.execute

    def counted(self, fig):
        runs.append(fig)
        return real_execute(self, fig)

    monkeypatch.setattr(ConstrainedLayoutEngine, "execute", counted)
    fig = plot_attitude_errors(r, title="t")
    saved = report._save(fig, tmp_path / "fig")
    assert len(runs) == 1
    assert [ax.get_position().bounds for ax in fig.axes] == png_layout
    # the SVG's axes (72 pt per inch, y down) have their lower-left corners where the
    # PNG's layout put them
    w, h = (x * 72 for x in fig.get_size_inches())
    corners = np.array(_corners_in_svg(Path(saved["svg"]).read_text()))
    for x0, y0, _, _ in png_layout:
        assert np.min(np.hypot(corners[:, 0] - x0 * w, corners[:, 1] - (1 - y0) * h)) < 2e-3
    # which is not the layout an SVG laid out by itself gets (else this test could not
    # tell the two apart)
    alone = plot_attitude_errors(r, title="t")
    with matplotlib.rc_context({"svg.fonttype": "none"}):
        alone.savefig(io.BytesIO(), format="svg")
    own = np.array([ax.get_position().bounds for ax in alone.axes])
    assert np.max(np.abs(own - np.array(png_layout))[:, [0, 2]]) * w > 0.05


def test_progress_keeps_job_order_and_counts_aloud_after_a_silence(monkeypatch):
    """Lines in job order whatever order the jobs end in, and a count when TICK seconds
    passed without a line (the main process draws from the end of the list)."""
    import time
    from pathlib import Path

    from quadblf.experiments import report

    clock = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    jobs = [
        report._Job("animation", "paper", "paper/blf", Path("a.gif")),
        report._Job("positions", "paper", "paper/blf", Path("f1")),
        report._Job("controls", "paper", "paper/blf", Path("f2")),
        report._Job("positions", "mambo", "mambo/blf", Path("f3")),
    ]
    lines: list[str] = []
    done = report._ordered_progress(jobs, lines.append)
    clock[0] += 1.0
    done(3, {})  # the last job first: nothing in order yet, and no silence
    assert lines == []
    clock[0] += report.TICK
    done(2, {})  # still waiting for job 0, after TICK s: a count
    assert lines == ["  ... 2 of 4 figures and animations drawn"]
    done(0, {"gif": "a.gif", "size": "2000"})
    done(1, {})
    assert lines[1:] == [
        "animation a.gif (2 kB)",
        "figures for the paper variant written",
        "figures for the mambo variant written",
    ]
