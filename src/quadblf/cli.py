"""Command-line interface: a thin layer over the library.

Every failure is one line on stderr:

* an input error (a configuration entry, an argument, an unreachable
  scheduler): exit status 2, before anything is computed or written;
* a bad output folder (a file, not writable, a symbolic link planted inside
  it; found before anything is computed) or an error of the system while
  working (a full disk, a permission refused): exit status 1, naming the path;
* a run that ended early or diverged (``quadblf simulate``: its status is not
  ``completed``, or its tracking verdict is ``diverged``): exit status 3, after
  its files and summary are written (:data:`EXIT_RUN_FAILED`);
* Ctrl-C: exit status 130;
* a closed standard output (``quadblf ... | head``): quiet, exit status 141
  (as a shell reports a SIGPIPE).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ._text import format_table
from .errors import ConfigError, OutputFolderError, escape
from .files import check_output_dir
from .results.status import Status, Tracking

__all__ = ["main", "format_table", "EXIT_RUN_FAILED"]

EXIT_RUN_FAILED = 3
"""Exit status of ``quadblf simulate`` for a run that did not complete (``tilt_limit``,
``barrier_left``, ``non_finite``) or whose tracking verdict is ``diverged``: a script
can tell a crash from a flight without reading ``metrics.json``."""


def _summary_text(metrics: dict[str, Any], name: str, gains: str = "") -> str:
    nan = float("nan")
    rm = metrics.get("rmse", {})
    mx = metrics.get("max_abs_error", {})
    rows = [
        [axis, unit, rm.get(axis), mx.get(axis)]
        for axis, unit in (
            ("x", "m"),
            ("y", "m"),
            ("z", "m"),
            ("phi", "deg"),
            ("theta", "deg"),
            ("psi", "deg"),
        )
    ]
    completed = metrics["status"] == Status.COMPLETED.value
    u1 = f"U1 commanded {metrics.get('u1_min', nan):.4g} to {metrics.get('u1_peak', nan):.4g} N"
    if "u1_applied_min" in metrics and metrics.get("saturation_fraction", 0) > 0:
        u1 += (
            f", applied {metrics['u1_applied_min']:.4g} to {metrics['u1_applied_max']:.4g} N "
            "(rotor limits)"
        )
    u1 += f"; final {metrics.get('u1_final', nan):.4g} N"
    if completed:
        u1 += f", mean over the last second {metrics.get('u1_steady', nan):.4g} N"
    tracking = metrics.get("tracking", "")
    window = metrics.get("rmse_window", {})
    lines = [
        f"{name}{f' ({gains})' if gains else ''}: {metrics['status']} ({metrics['message']}); "
        f"tracking: {tracking.replace('_', ' ')}",
        format_table(["axis", "unit", "rmse", "max |e|"], rows),
        *(
            [
                f"the RMSE covers {window['from']:.4g} to {window['to']:.4g} s of the "
                f"{window['asked']:.4g} s asked for: the run ended early"
            ]
            if window.get("short")
            else []
        ),
        u1,
        f"convergence time ({metrics.get('convergence_tol', 0)} m): "
        + (
            f"{metrics['convergence_time']:.3f} s"
            if metrics.get("convergence_time") is not None
            else "not reached"
        )
        + f"; rotors out of range {100 * metrics.get('saturation_fraction', 0):.2f} % of the time",
    ]
    cv = metrics.get("constraint_violations")
    if cv:
        rows = [[a, v["count"], v["time_outside"], v["peak_ratio"]] for a, v in cv.items()]
        lines.append("constraint bounds (|e|/eps >= 1 is a violation):")
        lines.append(format_table(["axis", "violations", "time outside (s)", "peak |e|/eps"], rows))
    return "\n".join(lines)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .config import load_config
    from .sim.single import check_record_size, simulate

    cfg = load_config(
        args.config,
        controller=args.controller,
        trajectory=args.trajectory,
        trajectory_file=args.trajectory_file,
        duration=args.duration,
        dt=args.dt,
        gains=args.gains,
        start=args.start,
    )
    check_output_dir(args.out)
    # before the compile notice, if any: the record, and the table and file made of it
    check_record_size(cfg.controller, cfg.settings, timeseries=args.timeseries)
    kwargs = cfg.simulate_kwargs()
    # a start the controller refuses (an error beyond a barrier) too: one line, not the
    # notice and a compile first (the check compiles only the start of a run, 2-3 s)
    cfg.controller.initial_state(kwargs["x0"], kwargs["reference"], kwargs["vehicle"])
    from ._compile.progress import compiling

    with compiling([cfg.controller], reference=type(kwargs["reference"])):
        result = simulate(cfg.controller, **kwargs)
    metrics = result.metrics(constraints=cfg.constraints)
    metrics["gains_source"] = cfg.gains_source
    metrics["start"] = cfg.start
    if result.t.size:  # what the plant received, after rotor limits
        metrics["u1_applied_min"] = float(result.u_applied[:, 0].min())
        metrics["u1_applied_max"] = float(result.u_applied[:, 0].max())
    out = Path(args.out)
    result.save(out, metrics=metrics, timeseries=args.timeseries)
    print(_summary_text(metrics, cfg.controller.name, cfg.gains_source))
    suffix = "parquet" if args.timeseries == "compact" else args.timeseries
    files = [] if args.timeseries == "none" else [str(out / f"timeseries.{suffix}")]
    print(f"wrote {' and '.join([*files, str(out / 'metrics.json')])}")
    failed = (
        metrics["status"] != Status.COMPLETED.value
        or metrics.get("tracking") == Tracking.DIVERGED.value
    )
    return EXIT_RUN_FAILED if failed else 0


def _cmd_gains(args: argparse.Namespace) -> int:
    """``quadblf gains [CONTROLLER]``: every preset of every (or one) controller."""
    from .control import registry

    for name in [args.controller] if args.controller else registry.names():
        cls = registry.get(name)
        gains_names = cls.gains_class().names()
        print(f"{name} ({cls.reference or cls.__qualname__})")
        if not cls.presets:
            print("  no presets; the gains type's defaults are used")
            continue
        rows = [
            [
                p + (" (default)" if p == cls.default_preset else ""),
                *(g.to_dict()[k] for k in gains_names),
            ]
            for p, g in cls.presets.items()
        ]
        for line in format_table(["preset", *gains_names], rows).splitlines():
            print("  " + line)
        print()
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    """``quadblf bench``: run benchmarks/suite.py (a clone's benchmarks, not a test)."""
    import runpy

    if args.benchmarks_dir is not None:
        root = Path(args.benchmarks_dir)
    else:
        here = Path(__file__).resolve()
        root = next(
            (d / "benchmarks" for d in (Path.cwd(), *here.parents) if (d / "benchmarks").is_dir()),
            Path.cwd() / "benchmarks",
        )
    suite = root / "suite.py"
    if not suite.is_file():
        raise ConfigError(
            "--benchmarks-dir", str(root), "the benchmarks/ folder of a quadblf clone"
        )
    if args.quick or args.record:  # benchmarks/quick.py: print, beside the reference figures
        if args.out is not None and not Path(args.out).parent.is_dir():  # before measuring
            raise ConfigError("--out", str(args.out), "a file in an existing folder")
        sys.path.insert(0, str(root))
        quick = runpy.run_path(str(root / "quick.py"))
        return int(quick["main"](record=args.record, out=args.out))
    argv = ["--out", str(args.out) if args.out else str(root.parent / "docs" / "performance.md")]
    argv += ["--repeats", str(args.repeats), "--sizes", args.sizes]
    argv += ["--rotorpy-repeats", str(args.rotorpy_repeats)]
    if args.rotorpy_python:
        argv += ["--rotorpy-python", args.rotorpy_python]
    flags = ("no_rotorpy", "no_install", "rotorpy_batched", "simd", "smoke", "ab_only")
    for flag in (*flags, "envs_only"):
        if getattr(args, flag):
            argv.append("--" + flag.replace("_", "-"))
    if args.ab:
        argv += ["--ab", args.ab]
    module = runpy.run_path(str(suite))
    return int(module["main"](argv))


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit status 2), as for configuration errors."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: error: {escape(message)}", file=sys.stderr)  # argv may hold "\n"
        sys.exit(2)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    import time

    from .experiments import DrawingWorkers, build_outputs, run_study, study_runs

    variants = ("paper", "mambo") if args.variant == "all" else (args.variant,)
    runs = study_runs(variants, duration=args.duration)
    from .errors import check_int
    from .experiments.certify_study import CERTIFY_RUNS

    args.certify_runs = check_int(
        "--certify-runs", CERTIFY_RUNS if args.certify_runs is None else args.certify_runs, 0
    )
    from .experiments.bounds_study import BOUNDS_DRAWS

    args.bounds_draws = check_int(
        "--bounds-draws", BOUNDS_DRAWS if args.bounds_draws is None else args.bounds_draws, 0
    )
    out = check_output_dir(args.out)
    tic = time.perf_counter()
    print(f"quadblf reproduce: {len(runs)} runs ({', '.join(variants)}) -> {out}")
    from ._compile.warmup import warm_announced
    from .files import committed_folder

    # everything is written into a fresh folder beside --out that replaces it at once
    # when complete: an interruption at any point leaves the previous output or the new one
    with committed_folder(out) as stage:
        from .experiments.bounds_study import host_controllers

        # the section "Keeping inside the bounds" flies host controllers in worker
        # processes: their run kernels compile here, once, beside the controllers', not
        # in each of those workers at once
        controllers = [r.controller for r in runs] + host_controllers()
        # the figure workers start (a second or two each) as soon as a core is free: while
        # the last controllers compile, or else while this process simulates
        early: list[DrawingWorkers] = []
        try:
            warm_announced(  # compile first (on every core), then run; each compile once
                controllers,
                stream=sys.stdout,
                on_idle=lambda: early.append(DrawingWorkers(stage, previous=out)),
            )
        except BaseException:
            for pool in early:
                pool.close()
            raise

        def say(line: str) -> None:
            print(line.replace(str(stage), str(out)))

        # figures unchanged since the output replaced are copied from it, not drawn
        with early[0] if early else DrawingWorkers(stage, previous=out) as pool:
            run_study(runs, stage, progress=say, timeseries=args.timeseries)
            from .experiments.bounds_study import run_bounds_study  # issue 28

            run_bounds_study(
                stage,
                variants,
                draws=args.bounds_draws,
                duration=args.duration,
                progress=say,
                previous=out,
            )
            if args.certify_runs:  # issue 29: the table "How often the bounds hold"
                from .experiments.certify_study import run_certify_study

                run_certify_study(
                    stage, variants, runs=args.certify_runs, duration=args.duration, progress=say
                )
            info = build_outputs(
                stage, progress=say, animations=args.animations, pool=pool, previous=out
            )
    _print_study_summary(info)
    print(f"done in {time.perf_counter() - tic:.1f} s; open {out / 'report.html'}")
    if args.open:
        import webbrowser

        if not webbrowser.open((out / "report.html").resolve().as_uri()):
            print(
                f"--open: no browser could be started here; open {out / 'report.html'} yourself",
                file=sys.stderr,
            )
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from .experiments import build_outputs

    out = Path(args.directory)
    if not (out / "manifest.json").exists():
        raise ConfigError(
            "directory", str(out), "a folder written by quadblf reproduce (with manifest.json)"
        )
    from .files import rewritten_folder

    # drawn into a copy of the folder (its files hard-linked) that replaces it at once when
    # complete: an interruption at any point leaves the folder as it was
    with rewritten_folder(out, field="directory") as stage:
        info = build_outputs(stage, progress=lambda line: print(line.replace(str(stage), str(out))))
    _print_study_summary(info)
    return 0


def _cmd_animate(args: argparse.Namespace) -> int:
    import time

    from .animation import check_animation, write_animation
    from .results.result import load_result

    run_dir = Path(args.run_dir)
    has_series = any((run_dir / f"timeseries.{x}").exists() for x in ("csv", "parquet"))
    if not has_series or not (run_dir / "metrics.json").exists():
        raise ConfigError(
            "run_dir",
            str(run_dir),
            "a run folder with timeseries.csv (or .parquet) and metrics.json",
        )
    out = Path(args.out) if args.out is not None else run_dir / "flight.mp4"
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise ConfigError("--out", str(out), "a file ending in .mp4 or .gif")
    result = load_result(run_dir)
    # the frames counted (and a GIF's memory) before any is drawn, naming the flags
    check_animation(
        result.t_end if result.t.size else 0.0,
        fps=args.fps,
        speed=args.speed,
        gif=out.suffix.lower() == ".gif",
        dpi=args.dpi,
        fields=("--fps", "--speed", "--dpi"),
    )
    tic = time.perf_counter()
    step = [0]

    def progress(n: int, total: int) -> None:
        if n == total or n >= step[0]:
            print(f"\r  frame {n}/{total}", end="" if n < total else "\n", flush=True)
            step[0] = n + max(1, total // 20)

    write_animation(result, out, fps=args.fps, speed=args.speed, dpi=args.dpi, progress=progress)
    size = out.stat().st_size
    print(
        f"quadblf animate: {out} ({size / 1e6:.2f} MB, {result.t_end:g} s of flight) "
        f"in {time.perf_counter() - tic:.1f} s"
    )
    return 0


def _print_study_summary(info: dict[str, Any]) -> None:
    rows = []
    for r in info["runs"]:
        rows.append(
            [
                r["run"],
                r["status"],
                r["rmse_x"],
                r["rmse_y"],
                r["rmse_z"],
                r["u1_peak"],
                r["convergence_time"],
                r["violations"],
            ]
        )
    print(
        format_table(
            ["run", "status", "rmse x", "rmse y", "rmse z", "U1 peak", "conv. (s)", "violations"],
            rows,
        )
    )
    print()
    print(
        format_table(
            ["variant", "claim", "verdict"],
            [[c.variant, c.claim[:60], c.verdict] for c in info["claims"]],
        )
    )


def _cmd_sweep(args: argparse.Namespace) -> int:
    import time

    from .sweep import load_sweep, report, run_sweep
    from .sweep.run import check_resumable, check_scheduler

    spec = load_sweep(args.sweep, runs=args.runs, seed=args.seed)
    out = check_output_dir(args.out)
    scheduler = check_scheduler(None if args.scheduler in (None, "none") else args.scheduler)
    check_resumable(spec, out, resume=args.resume, backend=args.backend)
    if args.backend == "cuda":
        from .sim.gpu import require_cuda

        if scheduler is not None:
            raise ConfigError("--scheduler", scheduler, "none with --backend cuda")
        require_cuda()
        backend = "this machine's GPU (CUDA)"
    else:
        backend = "this machine's cores" if scheduler is None else f"Dask at {scheduler}"
    print(
        f"quadblf sweep {spec.name!r}: {spec.runs} runs x {len(spec.controllers)} controllers "
        f"({', '.join(c.name for c in spec.controllers)}), seed {spec.seed}, on {backend} -> {out}"
    )
    from ._compile.warmup import warm_announced

    # compiled before the sweep starts, so that its rates and ETA exclude the compile
    warm_announced([c.controller for c in spec.controllers], batch=True, backend=args.backend)
    tic = time.perf_counter()
    try:
        table = run_sweep(spec, out, scheduler=scheduler, resume=args.resume, backend=args.backend)
    except KeyboardInterrupt:
        print(
            f"interrupted: finished chunks are kept in {out / 'chunks'}; rerun with --resume",
            file=sys.stderr,
        )
        return 130
    s = report(table, out, title=f"Sweep {spec.name}")
    wall = time.perf_counter() - tic
    rows = [
        [
            c,
            e["clean_rate"],
            e["success_rate"],
            e["violation_rate"],
            e["quantiles"]["rmse_z"]["q50"],
            e["quantiles"]["u1_peak"]["q50"],
        ]
        for c, e in s["per_controller"].items()
    ]
    headers = ["controller", "clean", "completed", "violated", "median rmse z", "median U1 peak"]
    print(format_table(headers, rows))
    print("clean: completed without violating a bound")
    print("ranking: " + " > ".join(s["ranking"]))
    print(
        f"{len(table)} rows in {wall:.1f} s; wrote {out / 'results.parquet'}, "
        "summary.md/json, figures/"
    )
    return 0


def _cmd_certify(args: argparse.Namespace) -> int:
    import time

    from .certify import certify, load_certify
    from .sweep.run import check_resumable, check_scheduler

    spec = load_certify(args.config, runs=args.runs, seed=args.seed)
    out = check_output_dir(args.out)
    scheduler = check_scheduler(None if args.scheduler in (None, "none") else args.scheduler)
    if args.backend == "cuda":
        from .sim.gpu import require_cuda

        if scheduler is not None:
            raise ConfigError("--scheduler", scheduler, "none with --backend cuda")
        require_cuda()
    from .certify import check_certify_folders

    check_certify_folders(spec, out)  # before anything is written
    for band in spec.bands:
        check_resumable(spec.band_spec(band), out / band, resume=args.resume, backend=args.backend)
    names = ", ".join(c.name for c in spec.sweep.controllers)
    print(
        f"quadblf certify {spec.sweep.name!r}: {spec.sweep.runs} starts x "
        f"{len(spec.bands)} band(s) ({', '.join(spec.bands)}) x {len(spec.sweep.controllers)} "
        f"controllers ({names}), seed {spec.sweep.seed} -> {out}"
    )
    from ._compile.warmup import warm_announced

    warm_announced([c.controller for c in spec.sweep.controllers], batch=True, backend=args.backend)
    tic = time.perf_counter()
    try:
        result = certify(
            spec, out, resume=args.resume, scheduler=scheduler, backend=args.backend, progress=True
        )
    except KeyboardInterrupt:
        print(
            f"interrupted: finished chunks are kept in {out}/inside|outside/chunks; "
            "rerun with --resume",
            file=sys.stderr,
        )
        return 130
    s = result.summary
    pct = f"{100 * spec.confidence:g}%"
    rows = [
        [
            r.band,
            r.controller,
            r.flown,
            r.refused,
            r.left,
            r.rate,
            r.upper,
            r.ended,
            r.worst_ratio,
        ]
        for r in s.itertuples(index=False)
    ]
    headers = ["band", "controller", "flown", "refused", "left", "rate", f"{pct} upper"]
    print(format_table(headers + ["ended early", "worst |e|/bound"], rows))
    print(
        "left: a bound left (a violation, or the BLF's run ended at its barrier); upper: exact "
        "one-sided Clopper-Pearson bound on the rate; ended early: tilt limit or non-finite"
    )
    print(
        f"{len(result.table)} runs in {time.perf_counter() - tic:.1f} s; wrote "
        f"{out / 'summary.md'}, certify.parquet, figures/outcomes.png, series/"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for documentation and tests)."""
    parser = _Parser(
        prog="quadblf",
        description="Backstepping, adaptive and barrier-Lyapunov control of a Parrot Mambo.",
    )
    parser.add_argument(
        "--plugin",
        action="append",
        default=[],
        metavar="FILE|MODULE",
        help="import a .py file or module that registers controllers or references of "
        "your own (docs/controllers.md, docs/references.md); may be repeated; before the "
        "command's name",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"quadblf {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_gains_parser(sub)
    _add_simulate_parser(sub)
    _add_reproduce_parser(sub)
    _add_plot_parser(sub)
    _add_animate_parser(sub)
    _add_sweep_parser(sub)
    _add_certify_parser(sub)
    from .tune.cli import add_parser as add_tune_parser

    add_tune_parser(sub)
    _add_bench_parser(sub)
    return parser


def _add_gains_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    """``quadblf gains``: the gain presets of every controller."""
    from .control import registry

    gns = sub.add_parser("gains", help="list every controller's gain presets and their values")
    gns.add_argument("controller", nargs="?", choices=registry.names(), help="only this controller")
    gns.set_defaults(func=_cmd_gains)


def _add_simulate_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    """``quadblf simulate``: one closed-loop run."""
    from .control import registry
    from .references import REFERENCES

    sim = sub.add_parser(
        "simulate", help="simulate one closed-loop run and write its time series and metrics"
    )
    sim.add_argument(
        "--controller", choices=registry.names(), default=None, help="default: backstepping"
    )
    sim.add_argument(
        "--trajectory", choices=sorted(REFERENCES), default=None, help="default: paper (eqs. 48-49)"
    )
    sim.add_argument(
        "--trajectory-file",
        type=Path,
        default=None,
        metavar="CSV",
        help="fly samples from a CSV file (columns t, x, y, z [, yaw, vx, ...]; the table "
        "reference, README)",
    )
    sim.add_argument(
        "--gains",
        default=None,
        metavar="NAME|FILE",
        help="a gain preset of the controller (quadblf gains lists them) or a preset file "
        "(TOML); default: the controller's recommended preset",
    )
    sim.add_argument(
        "--start",
        choices=("auto", "origin", "reference"),
        default=None,
        help="initial state: at the origin, or on the reference at t = 0; default auto: "
        "origin for the paper trajectory (its start is part of the scenario), else reference",
    )
    sim.add_argument(
        "--timeseries",
        choices=("csv", "parquet", "compact", "none"),
        default="csv",
        help="how to save the time series: csv (every sample, each float64 in the shortest "
        "text that reads back exactly; the default), parquet (every sample, float64, a third "
        "of the size), compact (at most 3001 float32 samples for plotting, in "
        "timeseries.parquet; metrics.json from every sample) or none",
    )
    sim.add_argument("--duration", type=float, default=None, help="final time in s (default 30)")
    sim.add_argument("--dt", type=float, default=None, help="RK4 step in s (default 0.001)")
    sim.add_argument(
        "--config", type=Path, default=None, help="TOML file with gains, parameters, reference, ..."
    )
    sim.add_argument(
        "--out",
        type=Path,
        default=Path("quadblf-out"),
        help="output folder (default ./quadblf-out)",
    )
    sim.set_defaults(func=_cmd_simulate)


def _add_reproduce_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    """``quadblf reproduce``: the paper's comparison study."""
    rep = sub.add_parser(
        "reproduce", help="run the paper's comparison study: figures, Table II, claims, report.html"
    )
    rep.add_argument(
        "--out",
        type=Path,
        default=Path("quadblf-reproduction"),
        help="output folder (default ./quadblf-reproduction)",
    )
    rep.add_argument(
        "--variant",
        choices=("paper", "mambo", "all"),
        default="all",
        help="paper: the model as printed; mambo: real rotor limits (default: both)",
    )
    rep.add_argument("--open", action="store_true", help="open report.html in a browser when done")
    rep.add_argument(
        "--timeseries",
        choices=("compact", "parquet", "csv"),
        default="compact",
        help="every run's saved time series: compact (the default; at most 3001 float32 "
        "samples per run for the figures, the tables' numbers computed from every sample and "
        "kept in metrics.json: a folder of about 25 MB), parquet (every sample, float64, ~12 MB "
        "per 30-s run) or csv (every sample, ~33 MB per 30-s run); only parquet and csv let the "
        "claims be measured again against other bounds",
    )
    rep.add_argument(
        "--duration",
        type=float,
        default=30.0,
        help="simulated time per run in s (the paper's is 30; shorter only for quick checks)",
    )
    rep.add_argument(
        "--animations",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="one GIF per controller of the first variant in the report (3-D flight, about "
        "200 kB and a few seconds each); default on, --no-animations to leave them out",
    )
    rep.add_argument(
        "--certify-runs",
        type=int,
        default=None,
        metavar="N",
        help="starts per variant of the table 'How often the bounds hold' (quadblf certify on "
        "the study's variants; default 100, 0 to leave it out; docs/certify.md)",
    )
    rep.add_argument(
        "--bounds-draws",
        type=int,
        default=None,
        metavar="N",
        help="perturbed Mambo scenarios of the section 'Keeping inside the bounds' (BLF, MPC, "
        "CBF filters on the same draws; default 4, 0 for the nominal runs only; "
        "docs/constraints.md)",
    )
    rep.set_defaults(func=_cmd_reproduce)


def _add_plot_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    """``quadblf plot``: the figures, tables and report again, from saved data."""
    plo = sub.add_parser(
        "plot", help="regenerate figures, tables and report.html from a reproduce folder"
    )
    plo.add_argument("directory", type=Path, help="folder written by quadblf reproduce")
    plo.set_defaults(func=_cmd_plot)


def _add_animate_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    """``quadblf animate``: a run's flight in 3-D."""
    ani = sub.add_parser(
        "animate",
        help="the flight in 3-D: body frame, reference, trace, position bounds (MP4 or GIF)",
    )
    ani.add_argument("run_dir", type=Path, help="a run folder (timeseries.csv, metrics.json)")
    ani.add_argument(
        "--out",
        type=Path,
        default=None,
        help="FILE.mp4 (needs imageio-ffmpeg: pip install 'quadblf[video]') or FILE.gif; "
        "default RUN_DIR/flight.mp4",
    )
    ani.add_argument("--fps", type=int, default=15, help="frames per second (default 15)")
    ani.add_argument(
        "--speed", type=float, default=1.0, help="simulated seconds per video second (default 1)"
    )
    ani.add_argument("--dpi", type=int, default=100, help="pixels per inch of the 9.6x5.4-in frame")
    ani.set_defaults(func=_cmd_animate)


def _add_sweep_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    """``quadblf sweep``: a Monte Carlo sweep."""
    swp = sub.add_parser("sweep", help="Monte Carlo sweep over uncertainty, wind, noise and limits")
    swp.add_argument("sweep", type=Path, help="sweep file (TOML)")
    swp.add_argument("--runs", type=int, default=None, help="number of runs (overrides the file)")
    swp.add_argument("--seed", type=int, default=None, help="random seed (overrides the file)")
    swp.add_argument(
        "--out",
        type=Path,
        default=Path("quadblf-sweep"),
        help="output folder (default ./quadblf-sweep)",
    )
    swp.add_argument(
        "--scheduler",
        default=None,
        help="'local' for a Dask LocalCluster, or a scheduler address tcp://host:8786; "
        "default: the batch kernel on this machine",
    )
    swp.add_argument("--resume", action="store_true", help="finish an interrupted sweep in --out")
    swp.add_argument(
        "--backend",
        choices=("cpu", "cuda"),
        default="cpu",
        help="where the batch kernel runs: this machine's cores (default) or its NVIDIA GPU "
        "(needs pip install 'quadblf[cuda]'; see docs/gpu.md)",
    )
    swp.set_defaults(func=_cmd_sweep)


def _add_certify_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    """``quadblf certify``: how often the bounds hold."""
    cer = sub.add_parser(
        "certify",
        help="how often each controller leaves a bound from starts inside the barriers, with "
        "an exact confidence bound",
    )
    cer.add_argument("config", type=Path, help="certify file (a sweep file with [certify])")
    cer.add_argument("--runs", type=int, default=None, help="starts per band (overrides the file)")
    cer.add_argument("--seed", type=int, default=None, help="random seed (overrides the file)")
    cer.add_argument(
        "--out",
        type=Path,
        default=Path("quadblf-certify"),
        help="output folder (default ./quadblf-certify)",
    )
    cer.add_argument(
        "--scheduler",
        default=None,
        help="'local' for a Dask LocalCluster, or a scheduler address; default this machine",
    )
    cer.add_argument("--resume", action="store_true", help="finish an interrupted certify in --out")
    cer.add_argument(
        "--backend",
        choices=("cpu", "cuda"),
        default="cpu",
        help="where the batch kernel runs (as quadblf sweep --backend)",
    )
    cer.set_defaults(func=_cmd_certify)


def _add_bench_parser(sub: argparse._SubParsersAction[_Parser]) -> None:
    """``quadblf bench``: the benchmarks."""
    bench = sub.add_parser(
        "bench",
        help="run the benchmarks (benchmarks/suite.py): print a table, write docs/performance.md",
    )
    bench.add_argument(
        "--quick",
        action="store_true",
        help="a minute: this machine's figures beside the docs' reference figures, as ratios",
    )
    bench.add_argument(
        "--record",
        action="store_true",
        help="with --quick: write this machine's figures as the reference (maintainers)",
    )
    bench.add_argument(
        "--out", type=Path, default=None, help="default docs/performance.md (--quick: a JSON file)"
    )
    bench.add_argument("--repeats", type=int, default=21, help="warm runs per controller (>= 5)")
    bench.add_argument("--sizes", default="1,100,10000", help="batch sizes, comma separated")
    bench.add_argument("--rotorpy-python", default=None, help="a Python that imports rotorpy")
    bench.add_argument("--rotorpy-repeats", type=int, default=1, help="30-s RotorPy runs")
    bench.add_argument("--rotorpy-batched", action="store_true", help="also RotorPy's torch batch")
    bench.add_argument("--no-rotorpy", action="store_true", help="skip RotorPy")
    bench.add_argument("--no-install", action="store_true", help="never pip-install RotorPy")
    bench.add_argument("--simd", action="store_true", help="also the vectorisation options")
    bench.add_argument("--smoke", action="store_true", help="tiny sizes: check that it runs")
    bench.add_argument("--benchmarks-dir", type=Path, default=None, help="default ./benchmarks")
    bench.add_argument(
        "--ab", default=None, metavar="REV", help="also time warm runs against git revision REV"
    )
    bench.add_argument(
        "--ab-only", action="store_true", help="with --ab: only the A/B section of --out"
    )
    bench.add_argument(
        "--envs-only", action="store_true", help="only the Gymnasium environments' steps/s"
    )
    bench.set_defaults(func=_cmd_bench)


def _plugins_first(argv: Sequence[str]) -> list[str]:
    """The ``--plugin`` values given before the command (loaded before the parser is
    built, so that their controllers are among ``--controller``'s choices)."""
    out = []
    for i, a in enumerate(argv):
        if not a.startswith("-"):
            break
        if a == "--plugin" and i + 1 < len(argv):
            out.append(argv[i + 1])
        elif a.startswith("--plugin="):
            out.append(a.split("=", 1)[1])
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``quadblf`` command. Returns the exit status."""
    from . import interrupts

    console = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    with warnings.catch_warnings():  # put back as they were when the command returns
        warnings.showwarning = _one_line_warning
        with interrupts.counted():
            rc = _main(argv)
            if console:  # the work is over: a Ctrl-C from here on has nothing to interrupt
                signal.signal(signal.SIGINT, signal.SIG_IGN)
            if rc == 0 and interrupts.received():
                # a Ctrl-C a library swallowed (a finaliser, a callback): never a success
                print("quadblf: interrupted", file=sys.stderr)
                rc = 130
        return rc


def _one_line_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    """A warning as one line of the user's terminal (``quadblf: warning: ...``), without
    the library's file name and source line that Python's own format shows."""
    text = str(message).strip().splitlines()[0] if str(message).strip() else category.__name__
    print(f"quadblf: warning: {escape(text)}", file=sys.stderr if file is None else file)


def _main(argv: list[str]) -> int:
    try:
        from .plugins import load_plugin

        for spec in _plugins_first(argv):
            load_plugin(spec, field="--plugin")
        parser = build_parser()
        args = parser.parse_args(argv)
        return int(args.func(args))
    except OutputFolderError as exc:  # a bad output folder: as a permission refused
        print(f"quadblf: error: {exc}", file=sys.stderr)
        return 1
    except ConfigError as exc:
        print(f"quadblf: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("quadblf: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our output went away (quadblf ... | head): say nothing more, and
        # keep Python from complaining when it flushes stdout at exit
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except OSError as exc:  # a full disk, a permission refused, a folder gone
        print(f"quadblf: error: {_os_error_text(exc)}", file=sys.stderr)
        return 1


def _os_error_text(exc: OSError) -> str:
    """One line: what failed and on which path (``[Errno 28] No space left ...: 'x'``)."""
    what = exc.strerror or type(exc).__name__
    paths = [p for p in (exc.filename, exc.filename2) if p is not None]
    if not paths:
        return escape(f"{what} ({exc})" if str(exc) and str(exc) != what else what)
    # a file descriptor (an int) is no path: the message must not end in a traceback
    names = (os.fsdecode(p) if isinstance(p, str | bytes | os.PathLike) else str(p) for p in paths)
    return escape(what + ": " + " -> ".join(names))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
