"""The ``quadblf tune`` subcommand (its parser and its command function)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from ..errors import ConfigError

__all__ = ["add_parser", "cmd_tune"]


def add_parser(sub: Any) -> None:
    """Add ``tune`` to the subparsers ``sub`` of ``quadblf``'s parser."""
    p = sub.add_parser(
        "tune", help="tune controller gains by optimisation on a scenario set (docs/tuning.md)"
    )
    p.add_argument("tune", type=Path, help="tune file (TOML), e.g. examples/tune_blf_mambo.toml")
    p.add_argument("--controller", default=None, help="tune only this controller")
    p.add_argument("--budget", type=int, default=None, help="evaluations per controller")
    p.add_argument("--seed", type=int, default=None, help="random seed (overrides the file)")
    p.add_argument(
        "--out",
        type=Path,
        default=Path("quadblf-tune"),
        help="output folder (default ./quadblf-tune)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        help="'local' for a Dask LocalCluster, or a scheduler address tcp://host:8786; "
        "default: the batch kernel on this machine",
    )
    p.add_argument("--workers", type=int, default=2, help="workers of --scheduler local")
    p.add_argument("--resume", action="store_true", help="continue an interrupted tuning in --out")
    p.add_argument(
        "--backend",
        default="cpu",
        help="batch backend: cpu (this machine's cores, the default) or cuda (one GPU thread "
        "per run; needs pip install 'quadblf[cuda]' and a GPU, docs/gpu.md)",
    )
    p.set_defaults(func=cmd_tune)


def cmd_tune(args: argparse.Namespace) -> int:
    """Run ``quadblf tune``; every check happens before anything is written."""
    from .._compile.warmup import warm_announced
    from .._text import format_table
    from ..files import check_output_dir
    from ..sweep.batch_runs import BACKENDS
    from ..sweep.run import check_scheduler
    from .run import check_resumable, run_tune
    from .spec import load_tune

    if args.backend not in BACKENDS:
        raise ConfigError("--backend", args.backend, "one of " + ", ".join(BACKENDS))
    if args.workers < 1:
        raise ConfigError("--workers", args.workers, "an integer >= 1")
    spec = load_tune(args.tune, controller=args.controller, budget=args.budget, seed=args.seed)
    out = check_output_dir(args.out)
    if args.backend == "cuda":
        from ..sim.gpu import require_cuda

        if args.scheduler not in (None, "none"):
            raise ConfigError("--scheduler", args.scheduler, "none with --backend cuda")
        require_cuda()  # one line naming what this machine lacks
    scheduler = check_scheduler(None if args.scheduler in (None, "none") else args.scheduler)
    check_resumable(spec, out, resume=args.resume)
    where = "this machine's cores" if scheduler is None else f"Dask at {scheduler}"
    n_runs = spec.runs * len(spec.scenarios)
    print(
        f"quadblf tune {spec.name!r}: {', '.join(s.name for s in spec.searches)} with "
        f"{spec.optimizer}, {spec.generations} generations x {spec.population} candidates x "
        f"{n_runs} runs each, seed {spec.seed}, on {where} -> {out}"
    )
    warm_announced([s.base for s in spec.searches], batch=True, backend=args.backend)
    tic = time.perf_counter()
    try:
        results = run_tune(
            spec,
            out,
            scheduler=scheduler,
            resume=args.resume,
            backend=args.backend,
            n_workers=args.workers,
        )
    except KeyboardInterrupt:
        print(
            f"interrupted: checkpoints are kept in {out / 'checkpoints'}; rerun with --resume",
            file=sys.stderr,
        )
        return 130
    import pandas as pd

    val = pd.read_csv(out / "validation.csv")
    held = val[(val["set"] == "held-out") & (val["reference"] == "all")]
    rows = [
        [
            r["controller"],
            r["gains"],
            r["infeasible"],
            r["barrier_left"],
            r["score"],
            r["objective"],
        ]
        for _, r in held.iterrows()
    ]
    print("held-out scenarios (" + ", ".join(s.reference.name for s in spec.validation) + "):")
    print(
        format_table(
            ["controller", "gains", "infeasible", "barrier left", "score", "objective"], rows
        )
    )
    wall = time.perf_counter() - tic
    times = ", ".join(f"{r.controller} {r.wall_time:.1f} s" for r in results)
    print(
        f"done in {wall:.1f} s ({times}); "
        f"wrote {', '.join(f'{r.controller}.toml' for r in results)}, history.parquet, "
        "convergence.png, tradeoff.png, validation.csv/md, tune.json"
    )
    return 0
