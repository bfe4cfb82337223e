"""Property-based fuzzing of the inputs (issue 16): configs, sweep files, CLI arguments.

The promise checked: whatever the input, the CLI exits 0, or exits 2 with
exactly one printable line on stderr and nothing written; the library raises
nothing but :class:`~quadblf.errors.ConfigError` for a bad input. Plus fault
injection: a sweep interrupted after any chunk, with symbolic links planted
among its outputs, resumes to the table of an uninterrupted run and writes
nothing outside its folder.

The example budgets fit CI; ``QUADBLF_FUZZ_SCALE=20`` multiplies them for the
longer run documented in docs/reliability.md.
"""

import contextlib
import datetime as dt
import io
import json
import math
import os
import tempfile
from dataclasses import fields
from pathlib import Path
from unittest import mock

import pandas as pd
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from quadblf import PlantSettings, SimSettings, VehicleParams
from quadblf._names import STATE_NAMES
from quadblf.cli import main
from quadblf.config import TABLES, build_config, read_toml
from quadblf.control import OuterLoopSettings
from quadblf.errors import ConfigError
from quadblf.references import REFERENCES
from quadblf.results.result import load_result
from quadblf.results.status import Status
from quadblf.sweep import draw_run, load_sweep, parse_sweep, run_sweep
from quadblf.sweep.batch_runs import chunk_winds
from quadblf.sweep.run import sweep_fingerprint

SCALE = int(os.environ.get("QUADBLF_FUZZ_SCALE", "1"))


def budget(n: int) -> settings:
    return settings(
        max_examples=n * SCALE,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
        derandomize=SCALE == 1,  # CI: the same examples every run
    )


# -- a TOML writer for generated data (the standard library only reads TOML) -------


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dt.datetime | dt.date):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def toml_document(data: dict) -> str:
    head = [
        f"{json.dumps(k)} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)
    ]
    tables = []
    for k, v in data.items():
        if isinstance(v, dict):
            body = "".join(f"{json.dumps(k2)} = {toml_value(x)}\n" for k2, x in v.items())
            tables.append(f"[{json.dumps(k)}]\n{body}")
    return "\n".join(head) + "\n" + "\n".join(tables)


# -- the grammar, valid and hostile ---------------------------------------------------

hostile_text = st.text(
    alphabet=st.characters(blacklist_categories=("Cs",)), max_size=12
) | st.sampled_from(["", "30", "0.07", "\n", "\x1b[2J", "nan", "paper", "blf", "1e300"])
hostile_scalar = st.one_of(
    st.integers(min_value=-(10**400), max_value=10**400),
    st.integers(min_value=-3, max_value=3),
    st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
    st.sampled_from([0.0, -0.0, 5e-324, 1e-300, 1e300, 1e-9, 1e5, 0.001, 30.0]),
    st.booleans(),
    hostile_text,
    st.datetimes(min_value=dt.datetime(1900, 1, 1), max_value=dt.datetime(2100, 1, 1)),
)
hostile = st.recursive(
    hostile_scalar,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(hostile_text.filter(bool), inner, max_size=3)
    ),
    max_leaves=6,
)
plausible_number = st.floats(min_value=1e-4, max_value=10.0) | st.integers(0, 5)


def value_for(name: str, hostile_ok: bool = True):
    """A plausible value for the key, or (``hostile_ok``) sometimes a hostile one."""
    if name in ("type", "model", "derivatives", "attitude_source", "preset", "dist"):
        names = ["paper", "rigid_body", "hover", "circle", "blf", "adaptive", "backstepping"]
        names += ["filter", "none", "uniform", "normal", "constant", "mambo", "step", "helix"]
        plausible = st.sampled_from(names)
    elif name in ("position", "center", "start", "end", "b_interval", "noise_std"):
        plausible = st.lists(plausible_number, min_size=1, max_size=4)
    elif name in ("rotor_saturation", "normalize", "turbulence"):
        plausible = st.booleans()
    elif name in ("max_steps", "record_every", "noise_seed", "runs", "seed", "chunk_size"):
        plausible = st.integers(0, 10**9)
    else:
        plausible = plausible_number
    return plausible | hostile if hostile_ok else plausible


def table_of(keys: list[str], hostile_ok: bool = True):
    key = st.sampled_from(keys) | hostile_text.filter(bool) if hostile_ok else st.sampled_from(keys)
    return st.dictionaries(key, st.just(None), max_size=4).flatmap(
        lambda d: st.fixed_dictionaries({k: value_for(k, hostile_ok) for k in d})
    )


CONFIG_KEYS = {
    "controller": ["type", "gamma", "normalize", "gammas", "b_interval", "boundary_layer"],
    "gains": ["preset", *(f"k{i}" for i in range(1, 13))],
    "outer_loop": [f.name for f in fields(OuterLoopSettings)],
    "reference": ["type", *sorted({f.name for c in REFERENCES.values() for f in fields(c)})],
    "vehicle": [f.name for f in fields(VehicleParams)],
    "nominal": [f.name for f in fields(VehicleParams)],
    "plant": [f.name for f in fields(PlantSettings)],
    "simulation": [f.name for f in fields(SimSettings)],
    "initial_state": list(STATE_NAMES),
    "constraints": ["phi", "theta", "psi", "x", "y", "z"],
}
hostile_config = st.dictionaries(
    st.sampled_from(list(TABLES)) | hostile_text.filter(bool), st.just(None), max_size=4
).flatmap(
    lambda d: st.fixed_dictionaries(
        {k: table_of(CONFIG_KEYS[k]) if k in CONFIG_KEYS else hostile for k in d}
    )
)
# known keys with plausible values only: many are accepted, so the runs are fuzzed too
plausible_config = st.dictionaries(
    st.sampled_from(list(TABLES)), st.just(None), max_size=3
).flatmap(
    lambda d: st.fixed_dictionaries({k: table_of(CONFIG_KEYS[k], hostile_ok=False) for k in d})
)
config_data = hostile_config | plausible_config


def _one_line_error(err: str) -> None:
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("quadblf") and ": error: " in lines[0], err
    assert lines[0].isprintable(), repr(lines[0])


def _run_cli(argv: list[str]) -> tuple[int, str]:
    """``main(argv)``'s exit status and stderr (argparse's errors exit through SystemExit)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 1
    return rc, err.getvalue()


# -- properties -------------------------------------------------------------------------


@budget(200)
@given(config_data)
def test_build_config_accepts_or_raises_config_error(data):
    try:
        build_config(data)
        event("accepted")
    except ConfigError as exc:
        event("refused")
        assert len(str(exc).splitlines()) == 1 and str(exc).isprintable()


@budget(60)
@given(config_data, st.sampled_from(["backstepping", "adaptive", "blf"]))
def test_cli_simulate_exits_0_or_2_with_one_line_and_nothing_written(data, controller):
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "c.toml"
        cfg.write_text(toml_document(data), encoding="utf-8")
        out = Path(tmp) / "out"
        argv = ["simulate", "--config", str(cfg), "--duration", "0.02", "--out", str(out)]
        if "controller" not in data:
            argv += ["--controller", controller]
        rc, err = _run_cli(argv)
        event(f"exit {rc}")
        # 3 (EXIT_RUN_FAILED): the run ran, its files are written, and it ended early or
        # diverged (docs/reliability.md's exit statuses)
        assert rc in (0, 2, 3), err
        if rc == 2:
            _one_line_error(err)
            assert not out.exists()
        else:
            assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "timeseries.csv"]
            assert load_result(out).t.size >= 1
            meta = json.loads((out / "metrics.json").read_text())
            failed = meta["status"] != "completed" or meta["tracking"] == "diverged"
            assert rc == (3 if failed else 0), (rc, meta["status"], meta["tracking"])


SWEEP_KEYS = {
    "sweep": ["name", "runs", "seed", "chunk_size", "max_steps"],
    "scenario": ["duration", "dt", "controller_rate", "rotor_saturation", "model", "reference"],
    "uncertainty": ["m", "Ix", "Iy", "Iz", "l", "Jr", "b", "d"],
    "initial_state": list(STATE_NAMES),
    "wind": ["drag_area", "mean_speed", "direction", "turbulence", "gust_amplitude"]
    + ["gust_start", "gust_duration"],
    "noise": list(STATE_NAMES),
    "metrics": ["convergence_tol", "constraints"],
}
distribution = st.fixed_dictionaries(
    {"dist": st.sampled_from(["constant", "uniform", "normal", "truncnormal"]) | hostile},
    optional={k: plausible_number | hostile for k in ("value", "low", "high", "mean", "std")},
)
controller_entry = st.sampled_from(["backstepping", "adaptive", "blf"]) | st.fixed_dictionaries(
    {"type": st.sampled_from(["backstepping", "adaptive", "blf"]) | hostile},
    optional={
        "name": hostile_text,
        "gain_set": st.sampled_from(["paper", "mambo"]) | hostile,
        "gains": table_of([f"k{i}" for i in range(1, 13)]) | hostile,
        "constraints": table_of(["phi", "z", "x"]) | hostile,
        "gamma": plausible_number | hostile,
    },
)


def sweep_table(name: str):
    if name in ("uncertainty", "initial_state", "wind"):
        keys = SWEEP_KEYS[name]
        return st.dictionaries(
            st.sampled_from(keys), distribution | plausible_number | hostile, max_size=3
        )
    return table_of(SWEEP_KEYS[name])


hostile_sweep = st.fixed_dictionaries(
    {},
    optional={
        **{k: sweep_table(k) | hostile for k in SWEEP_KEYS},
        "controllers": st.lists(controller_entry, max_size=3) | hostile,
    },
)
plausible_distribution = st.fixed_dictionaries(
    {"dist": st.just("uniform"), "low": st.floats(-0.5, 0.0), "high": st.floats(0.0, 0.5)}
)
plausible_sweep = st.fixed_dictionaries(
    {},
    optional={
        "sweep": st.fixed_dictionaries({}, optional={"chunk_size": st.integers(1, 3)}),
        "controllers": st.lists(
            st.sampled_from(["backstepping", "adaptive", "blf"]),
            min_size=1,
            max_size=3,
            unique=True,
        ),
        "scenario": st.fixed_dictionaries(
            {}, optional={"duration": st.floats(0.01, 30.0), "rotor_saturation": st.booleans()}
        ),
        "uncertainty": st.dictionaries(
            st.sampled_from(SWEEP_KEYS["uncertainty"]), plausible_distribution, max_size=3
        ),
        "wind": st.fixed_dictionaries(
            {},
            optional={
                "mean_speed": st.floats(0.0, 10.0),
                "turbulence": st.booleans(),
                "gust_amplitude": st.floats(0.0, 5.0),
            },
        ),
        "noise": st.dictionaries(st.sampled_from(STATE_NAMES), st.floats(0.0, 0.01), max_size=3),
    },
)
sweep_data = hostile_sweep | plausible_sweep


@budget(200)
@given(sweep_data)
def test_sweep_grammar_accepts_or_raises_config_error(data):
    try:
        spec = parse_sweep(data, runs=2)
    except ConfigError as exc:
        event("refused")
        assert len(str(exc).splitlines()) == 1 and str(exc).isprintable()
        return
    event("accepted")
    # accepted: what the sweep does before its first kernel works too
    sweep_fingerprint(spec)  # the file is JSON-serialisable (it goes into sweep.json)
    draws = [draw_run(spec, 0)]
    assert all(math.isfinite(v) for v in draws[0].values())
    if spec.settings.duration <= 60:
        chunk_winds(spec, draws)


def _small_sweep(data: dict) -> dict | None:
    """The same sweep, made small enough to run: 20 ms of simulated time (None: no
    scenario table to shrink, the grammar test covers it)."""
    import copy

    d = copy.deepcopy(data)
    sc = d.setdefault("scenario", {})
    if not isinstance(sc, dict):
        return None
    sc["duration"] = 0.02
    return d


@budget(25)
@given(st.one_of(plausible_sweep, plausible_sweep, hostile_sweep))  # most accepted, some hostile
def test_accepted_sweeps_run_to_a_complete_table(data):
    """The run path fuzzed too (issue 16): an accepted sweep, shrunk to 2 runs of 20 ms,
    runs in this process to a table of runs x controllers rows whose statuses are known,
    whose metrics are finite for completed runs (NaN never cast into an integer
    column), that is the table saved in results.parquet, with no temporary file left;
    or it is refused in one line (a ConfigError) before anything is written."""
    small = _small_sweep(data)
    if small is None:
        return
    try:
        spec = parse_sweep(small, runs=2)
    except ConfigError:
        event("refused when shrunk")
        return
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out"
        try:
            table = run_sweep(spec, out, progress=False)
        except ConfigError as exc:
            event("refused at run time")
            assert len(str(exc).splitlines()) == 1 and str(exc).isprintable()
            assert not (out / "results.parquet").exists()
            return
        event("ran")
        assert len(table) == spec.runs * len(spec.controllers)
        assert set(table["status"]) <= {s.value for s in Status}, table["status"]
        done = table["status"] == "completed"
        for col in [c for c in table.columns if c.startswith("rmse_")]:
            assert table.loc[done, col].notna().all() and (table.loc[done, col] >= 0).all(), col
        for col in table.columns:
            if pd.api.types.is_integer_dtype(table[col]):
                assert (table[col].dropna() > -(2**62)).all(), col  # never a cast NaN
        saved = pd.read_parquet(out / "results.parquet")
        pd.testing.assert_frame_equal(saved.reset_index(drop=True), table.reset_index(drop=True))
        assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


@budget(40)
@given(sweep_data)
def test_cli_sweep_refusals_are_one_line_and_write_nothing(data):
    try:
        parse_sweep(data)
    except ConfigError:
        pass
    else:
        return  # an accepted sweep would run: the grammar test above covers it
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "s.toml"
        f.write_text(toml_document(data), encoding="utf-8")
        out = Path(tmp) / "out"
        rc, err = _run_cli(["sweep", str(f), "--out", str(out)])
        assert rc == 2, err
        _one_line_error(err)
        assert not out.exists()


class Reached(Exception):
    """The command got past its checks to its computation."""


def _reached(*args, **kwargs):
    raise Reached


arg_value = hostile_text | st.sampled_from(
    ["0.01", "-1", "nan", "inf", "1e300", "5e-324", "0", "10", "x", "--out", "local"]
)
argv_strategy = st.tuples(
    st.sampled_from(["simulate", "reproduce", "plot", "sweep", "bench", "nonsense", ""]),
    st.lists(
        st.tuples(
            st.sampled_from(
                ["--controller", "--trajectory", "--duration", "--dt", "--config", "--out"]
                + ["--variant", "--runs", "--seed", "--scheduler", "--resume", "--repeats"]
                + ["--sizes", "-h"]  # not --plugin: it imports what it is given
            )
            | hostile_text,
            arg_value,
        ),
        max_size=4,
    ),
)


@budget(150)
@given(argv_strategy)
def test_cli_arguments_exit_2_or_1_with_one_line_or_reach_the_work(argv_parts):
    command, pairs = argv_parts
    if any(flag in ("-h", "--help") for flag, _ in pairs):
        return  # help prints many lines and exits 0, as argparse does
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        argv = [command] + [x for pair in pairs for x in pair]
        if command == "sweep":  # a real sweep file, so that the arguments are what is tested
            Path("s.toml").write_text("[sweep]\nruns = 2\n[scenario]\nduration = 0.1\n")
            argv.insert(1, "s.toml")
        before = sorted(os.listdir("."))
        # imported before the patches: a module first imported under them would keep the
        # stand-in (experiments/paper.py binds simulate at import) for every later test
        import quadblf.experiments
        import quadblf.sweep  # noqa: F401

        with (
            mock.patch("quadblf.sim.single.simulate", _reached),
            mock.patch("quadblf.experiments.run_study", _reached),
            mock.patch("quadblf.experiments.build_outputs", _reached),
            mock.patch("quadblf.sweep.run_sweep", _reached),
            mock.patch("runpy.run_path", _reached),
        ):
            try:
                rc, err = _run_cli(argv)
            except Reached:
                event("reached the work")
                return
        event(f"exit {rc}")
        # an unusable --out is status 1 (a bad folder), every other refusal status 2
        assert rc == 2 or (rc == 1 and "--out" in err), (argv, err)
        _one_line_error(err)
        assert sorted(os.listdir(".")) == before


# -- fault injection: interrupt a sweep anywhere, with symlinks planted in its output -----

SWEEP = """
[sweep]
runs = 6
seed = 5
chunk_size = 1
[[controllers]]
type = "backstepping"
[[controllers]]
type = "blf"
[scenario]
duration = 0.2
[uncertainty]
m = { dist = "uniform", low = -0.2, high = 0.2 }
"""
_REFERENCE: dict[str, pd.DataFrame] = {}


def _reference(spec_path: Path) -> pd.DataFrame:
    if "t" not in _REFERENCE:
        with tempfile.TemporaryDirectory() as tmp:
            _REFERENCE["t"] = run_sweep(load_sweep(spec_path), Path(tmp), progress=False)
    return _REFERENCE["t"]


OUTPUTS = ["results.parquet", "sweep.json", "summary.md", "summary.json"]
OUTPUTS += ["figures/failure_map.png", "figures/violation_rate.svg"]


@budget(6)
@given(
    st.lists(st.integers(1, 5), min_size=1, max_size=3),
    st.sampled_from([1, 2, 4]),
    st.sets(st.sampled_from(OUTPUTS), max_size=3),
)
def test_interrupted_sweeps_resume_to_the_same_table_and_never_write_through_links(
    stops, chunk_size, planted
):
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        spec_path = root / "s.toml"
        spec_path.write_text(SWEEP)
        reference = _reference(spec_path)
        spec = load_sweep(spec_path)
        out = root / "out"
        outside = root / "outside.txt"
        outside.write_text("precious")
        for rel in planted:
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            (out / rel).symlink_to(outside)

        def interrupt_at(stop):
            def on_chunk(n):
                if n == stop:
                    raise KeyboardInterrupt

            return on_chunk

        resume = False
        interruptions = 0
        for stop in stops:
            try:
                run_sweep(
                    spec,
                    out,
                    resume=resume or any(out.glob("chunks/runs-*.parquet")),
                    chunk_size=chunk_size,
                    progress=False,
                    on_chunk=interrupt_at(stop),
                )
                break
            except KeyboardInterrupt:
                resume = True
                interruptions += 1
                assert not list((out / "chunks").glob(".*tmp"))
        table = run_sweep(spec, out, resume=True, chunk_size=chunk_size, progress=False)
        pd.testing.assert_frame_equal(table, reference)
        event(f"{interruptions} interruptions")
        from quadblf.sweep import report

        report(table, out)
        assert outside.read_text() == "precious"
        for rel in planted:
            assert not (out / rel).is_symlink()  # replaced by the file, never followed


def test_the_toml_writer_round_trips():
    data = {"a": {"x": 1, "y": [1.5, "s\n"], "z": {"q": True}}, "b": 10**30}
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "c.toml"
        p.write_text(toml_document(data))
        assert read_toml(p, field="config") == data
