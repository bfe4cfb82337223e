"""Ctrl-C at random times on the real commands: ``reproduce``, ``plot`` and ``tune``.

Issue 30 asks for >= 100 random interruptions of these commands with 0 mixes
and 0 lost interrupts (``docs/reliability.md``, "Interrupted at random"). Each
trial starts the command as the terminal would (its own process group), sends
SIGINT to the whole group at a random time drawn uniformly over 1.1 x the
command's uninterrupted wall time (measured first), and checks:

* **exit 130**: one line on stderr (no traceback), the output folder exactly as
  it was before (every file's bytes; for a fresh ``tune``, no result file), and
  nothing left beside it;
* **exit 0**: the new output complete (``reproduce``: the study loads and is not
  the old one; ``plot``: every figure's digest written again; ``tune``: its
  outputs equal an uninterrupted tune's);
* **lost interrupt**: exit 0 although the signal was sent before the command
  printed its last line (with 50 ms to spare for the pipe);
* **no process left** in the group 10 s after the command ended.

An interrupted ``tune`` is resumed (``--resume``) and must give the outputs of
the uninterrupted tune. Usage::

    python tools/interrupt_campaign.py --reproduce 40 --plot 35 --tune 30 --seed 1 \\
        --work /tmp/campaign [--reproduce-redraw 6]

It prints a line per trial and a summary table (Markdown) at the end; exit 1
if any trial failed. A quadblf source checkout is assumed (``quadblf`` on PATH
or ``--quadblf``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

TUNE = """
[tune]
name = "campaign"
controllers = ["blf"]
optimizer = "cma"
budget = 15
population = 5
seed = 3
runs = 2

[controllers.blf]
start = "mambo"
tune = ["k1", "k2", "k7", "k8"]
range = 4.0

[objective]
rmse = { x = 1.0, y = 1.0, z = 2.0, phi = 0.01 }
effort = 0.01
saturation = 0.5

[scenario]
references = [{ type = "paper" }]
duration = 2.0
dt = 0.001
controller_rate = 200.0
rotor_saturation = true

[uncertainty]
m = { dist = "uniform", low = -0.2, high = 0.2 }

[validation]
references = [{ type = "helix" }]
runs = 2
seed = 99
"""

TUNE_RESULTS = ("blf.toml", "validation.csv", "validation.md", "history.parquet")


def tree(d: Path) -> dict[str, str]:
    """Every file under ``d`` (links included, not followed): relative path -> SHA-256."""
    out: dict[str, str] = {}
    if not d.exists():
        return out
    for p in sorted(d.rglob("*")):
        if p.is_symlink():
            out[str(p.relative_to(d))] = "link:" + os.readlink(p)
        elif p.is_file():
            out[str(p.relative_to(d))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def beside(out: Path) -> list[str]:
    """What lies beside ``out`` in its parent (staging or old folders left behind)."""
    return sorted(p.name for p in out.parent.iterdir() if p.name != out.name)


class Trial:
    """One run of a command, interrupted (or not) at ``delay`` seconds."""

    def __init__(self, argv: list[str], delay: float | None, cwd: Path):
        self.argv, self.delay, self.cwd = argv, delay, cwd
        self.lines: list[tuple[float, str]] = []
        self.sent: float | None = None

    def run(self, timeout: float = 900.0) -> tuple[int, str]:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        proc = subprocess.Popen(
            self.argv,
            cwd=self.cwd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,  # a process group of its own, as a terminal's job
            env=env,
        )
        self.start = time.perf_counter()
        err: list[str] = []

        def read_out() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                self.lines.append((time.perf_counter(), line.rstrip("\n")))

        def read_err() -> None:
            assert proc.stderr is not None
            err.append(proc.stderr.read())

        readers = [threading.Thread(target=f, daemon=True) for f in (read_out, read_err)]
        for r in readers:
            r.start()
        if self.delay is not None:
            try:
                proc.wait(self.delay)
            except subprocess.TimeoutExpired:
                self.sent = time.perf_counter()
                try:
                    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole group
                except ProcessLookupError:
                    self.sent = None
        rc = proc.wait(timeout)
        self.end = time.perf_counter()
        for r in readers:
            r.join(30)
        self.group_left = _group_alive(proc.pid, 10.0)
        return rc, "".join(err)

    @property
    def wall(self) -> float:
        return self.end - self.start

    def lost(self, rc: int) -> bool:
        """Exit 0 although the signal was sent 50 ms or more before the last line."""
        if rc != 0 or self.sent is None or not self.lines:
            return False
        return self.sent < self.lines[-1][0] - 0.05


def _group_alive(pgid: int, wait: float) -> bool:
    deadline = time.monotonic() + wait
    while True:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        if time.monotonic() > deadline:
            os.killpg(pgid, signal.SIGKILL)
            return True
        time.sleep(0.1)


def one_line(err: str) -> bool:
    lines = [x for x in err.splitlines() if x.strip()]
    return "Traceback" not in err and len(lines) <= 1


class Campaign:
    def __init__(self, quadblf: list[str], work: Path, rng: random.Random):
        self.q, self.work, self.rng = quadblf, work, rng
        self.rows: list[dict[str, Any]] = []

    def record(self, command: str, trial: Trial, rc: int, outcome: str, ok: bool, why: str) -> None:
        row = {
            "command": command,
            "delay": trial.delay,
            "sent": trial.sent is not None,
            "rc": rc,
            "outcome": outcome,
            "ok": ok,
            "why": why,
            "wall": round(trial.wall, 2),
        }
        self.rows.append(row)
        d = "-" if trial.delay is None else f"{trial.delay:.2f}"
        mark = "ok  " if ok else "FAIL"
        print(f"{mark} {command:9s} at {d:>6s} s: rc {rc}, {outcome} {why}", flush=True)

    # -- reproduce -------------------------------------------------------------------
    def reproduce(self, n: int, redraw: int) -> None:
        """``redraw``: figure digests removed before each trial (0: every figure is kept,
        and the drawing workers are not started)."""
        out = self.work / "reproduce" / "study"
        out.parent.mkdir(parents=True, exist_ok=True)
        base = Trial(self._reproduce_argv(out), None, self.work)
        rc, err = base.run()
        assert rc == 0, err
        digests = sorted(str(p.relative_to(out)) for p in out.glob("*/figures/*.digest"))

        def forget() -> None:
            for d in self.rng.sample(digests, min(redraw, len(digests))):
                (out / d).unlink(missing_ok=True)

        forget()
        full = Trial(self._reproduce_argv(out), None, self.work)  # warm, over its own output
        rc, err = full.run()
        assert rc == 0, err
        t_full = full.wall
        print(
            f"reproduce: uninterrupted {t_full:.1f} s (warm, over its own output, "
            f"{redraw} figures drawn again)"
        )
        for _ in range(n):
            forget()
            old = tree(out)
            created = json.loads((out / "manifest.json").read_text())["created"]
            trial = Trial(self._reproduce_argv(out), self.rng.uniform(0, 1.1 * t_full), self.work)
            rc, err = trial.run()
            self._judge_study("reproduce", trial, rc, err, out, old, created)

    def _reproduce_argv(self, out: Path) -> list[str]:
        return [
            *self.q,
            "reproduce",
            "--variant",
            "paper",
            "--duration",
            "3",
            "--bounds-draws",
            "0",
            "--certify-runs",
            "0",
            "--out",
            str(out),
        ]

    def _judge_study(
        self,
        command: str,
        trial: Trial,
        rc: int,
        err: str,
        out: Path,
        old: dict[str, str],
        created: str,
        *,
        digests: list[str] | None = None,
    ) -> None:
        why = []
        if beside(out):
            why.append(f"left beside: {beside(out)}")
        if trial.group_left:
            why.append("processes left in the group")
        if not one_line(err):
            why.append("stderr: " + err.strip().replace("\n", " | ")[:300])
        now = tree(out)
        if rc == 130:
            outcome = "old" if now == old else "MIX"
            if now != old:
                changed = sorted(k for k in set(now) | set(old) if now.get(k) != old.get(k))
                why.append(f"changed: {changed[:5]}")
        elif rc == 0:
            outcome = "new"
            if trial.lost(rc):
                outcome = "LOST"
                why.append(f"signal {trial.lines[-1][0] - trial.sent:.2f} s before the last line")  # type: ignore[operator]
            why += self._study_complete(out, old, created, digests)
        else:
            outcome = f"exit {rc}"
            why.append("stderr: " + err.strip()[-300:])
        ok = not why and outcome in ("old", "new")
        self.record(command, trial, rc, outcome, ok, "; ".join(why))

    def _study_complete(
        self, out: Path, old: dict[str, str], created: str, digests: list[str] | None
    ) -> list[str]:
        from quadblf.experiments import load_study

        why = []
        try:
            load_study(out)
        except Exception as exc:  # noqa: BLE001 - the finding is reported, not raised
            why.append(f"load_study: {exc!r}")
        if not (out / "report.html").is_file():
            why.append("no report.html")
        if digests is None:  # reproduce: a new study
            if json.loads((out / "manifest.json").read_text())["created"] == created:
                why.append("the old manifest")
        else:  # plot: every digest removed before is written again
            missing = [d for d in digests if not (out / d).is_file()]
            if missing:
                why.append(f"digests not written: {missing[:3]}")
        return why

    # -- plot ------------------------------------------------------------------------
    def plot(self, n: int, redraw: int) -> None:
        out = self.work / "plot" / "study"
        out.parent.mkdir(parents=True, exist_ok=True)
        rc, err = Trial(self._reproduce_argv(out), None, self.work).run()
        assert rc == 0, err
        all_digests = sorted(str(p.relative_to(out)) for p in out.glob("*/figures/*.digest"))
        assert all_digests, "no figure digests"

        def forget() -> list[str]:
            chosen = self.rng.sample(all_digests, min(redraw, len(all_digests)))
            for d in chosen:
                (out / d).unlink(missing_ok=True)
            return chosen

        chosen = forget()
        full = Trial([*self.q, "plot", str(out)], None, self.work)
        rc, err = full.run()
        assert rc == 0, err
        t_full = full.wall
        print(f"plot: uninterrupted {t_full:.1f} s ({redraw} figures drawn again)")
        for _ in range(n):
            chosen = forget()
            old = tree(out)
            created = json.loads((out / "manifest.json").read_text())["created"]
            trial = Trial([*self.q, "plot", str(out)], self.rng.uniform(0, 1.1 * t_full), self.work)
            rc, err = trial.run()
            self._judge_study("plot", trial, rc, err, out, old, created, digests=chosen)

    # -- tune ------------------------------------------------------------------------
    def tune(self, n: int) -> None:
        base = self.work / "tune"
        base.mkdir(parents=True, exist_ok=True)
        spec = base / "campaign.toml"
        spec.write_text(TUNE)
        ref = base / "reference"
        shutil.rmtree(ref, ignore_errors=True)
        full = Trial([*self.q, "tune", str(spec), "--out", str(ref)], None, base)
        rc, err = full.run()
        assert rc == 0, err
        t_fresh = full.wall
        again = Trial([*self.q, "tune", str(spec), "--out", str(ref), "--resume"], None, base)
        rc, err = again.run()
        assert rc == 0, err
        t_resume = again.wall
        want = self._tune_outputs(ref)
        print(f"tune: uninterrupted {t_fresh:.1f} s fresh, {t_resume:.1f} s resumed when done")
        for i in range(n):
            out = base / f"t{i}" / "out"
            shutil.rmtree(out.parent, ignore_errors=True)
            out.parent.mkdir(parents=True)
            fresh = i % 2 == 0
            argv = [*self.q, "tune", str(spec), "--out", str(out)]
            if fresh:
                old: dict[str, str] = {}
                t_full = t_fresh
            else:  # over a finished tune's folder, resumed: rewrites its outputs
                shutil.copytree(ref, out)
                argv.append("--resume")
                old = tree(out)
                t_full = t_resume
            trial = Trial(argv, self.rng.uniform(0, 1.1 * t_full), base)
            rc, err = trial.run()
            why = []
            if beside(out):
                why.append(f"left beside: {beside(out)}")
            if trial.group_left:
                why.append("processes left in the group")
            if not _tune_stderr_ok(err, rc):
                why.append("stderr: " + err.strip()[-300:].replace("\n", " | "))
            now = tree(out)
            if rc == 130:
                if fresh:
                    results = [k for k in now if k in TUNE_RESULTS or k.endswith(".png")]
                    outcome = "none" if not results else "MIX"
                    if results:
                        why.append(f"results after an interrupt: {results}")
                else:
                    outcome = "old" if now == old else "MIX"
                # resumed, it must finish as the uninterrupted tune
                res = Trial([*self.q, "tune", str(spec), "--out", str(out), "--resume"], None, base)
                rc2, err2 = res.run()
                if rc2 != 0:
                    why.append(f"resume: exit {rc2} {err2.strip()[-200:]}")
                elif self._tune_outputs(out) != want:
                    why.append("resumed outputs differ from the uninterrupted tune's")
            elif rc == 0:
                outcome = "new"
                if trial.lost(rc):
                    outcome = "LOST"
                    why.append("signal before the last line")
                if self._tune_outputs(out) != want:
                    why.append("outputs differ from the uninterrupted tune's")
            else:
                outcome = f"exit {rc}"
                why.append(err.strip()[-300:])
            ok = not why and outcome in ("old", "new", "none")
            self.record(
                "tune",
                trial,
                rc,
                outcome + (" (fresh)" if fresh else " (over a tune)"),
                ok,
                "; ".join(why),
            )
            if ok:
                shutil.rmtree(out.parent, ignore_errors=True)

    @staticmethod
    def _tune_outputs(out: Path) -> dict[str, Any]:
        import pandas as pd

        got: dict[str, Any] = {}
        for name in TUNE_RESULTS:
            p = out / name
            if not p.is_file():
                got[name] = None
            elif name.endswith(".parquet"):
                df = pd.read_parquet(p)
                df = df[[c for c in df.columns if "time" not in c and "wall" not in c]]
                got[name] = df.to_csv(index=False)
            else:
                got[name] = p.read_text()
        info = json.loads((out / "tune.json").read_text()) if (out / "tune.json").is_file() else {}
        for c in info.get("controllers", {}).values():
            c.pop("wall_time", None)
        got["tune.json"] = info
        return got

    def summary(self) -> str:
        lines = [
            "| command | interruptions sent | exit 130 (output as before) | exit 0 (new output) "
            "| mixes | lost | failures |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ]
        for command in ("reproduce", "plot", "tune"):
            rows = [r for r in self.rows if r["command"] == command]
            if not rows:
                continue
            sent = sum(r["sent"] for r in rows)
            r130 = sum(r["rc"] == 130 for r in rows)
            r0 = sum(r["rc"] == 0 for r in rows)
            mixes = sum("MIX" in r["outcome"] for r in rows)
            lost = sum("LOST" in r["outcome"] for r in rows)
            fails = sum(not r["ok"] for r in rows)
            lines.append(
                f"| `{command}` | {sent} of {len(rows)} | {r130} | {r0} | {mixes} | {lost} "
                f"| {fails} |"
            )
        return "\n".join(lines)


def _tune_stderr_ok(err: str, rc: int) -> bool:
    """tune prints its progress on stderr: no traceback, and interrupted, one last line."""
    lines = [x for x in err.splitlines() if x.strip()]
    if "Traceback" in err:
        return False
    return (
        rc != 130 or bool(lines) and lines[-1].startswith(("interrupted", "quadblf: interrupted"))
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reproduce", type=int, default=0)
    parser.add_argument("--plot", type=int, default=0)
    parser.add_argument("--tune", type=int, default=0)
    parser.add_argument("--redraw", type=int, default=6, help="figures plot draws again")
    parser.add_argument(
        "--reproduce-redraw", type=int, default=0, help="figures reproduce draws again"
    )
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--work", type=Path, default=Path("/tmp/quadblf-campaign"))
    parser.add_argument("--quadblf", default=shutil.which("quadblf") or "quadblf")
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    c = Campaign([args.quadblf], args.work.resolve(), random.Random(args.seed))
    tic = time.perf_counter()
    if args.tune:
        c.tune(args.tune)
    if args.plot:
        c.plot(args.plot, args.redraw)
    if args.reproduce:
        c.reproduce(args.reproduce, args.reproduce_redraw)
    print()
    print(c.summary())
    print(f"\n{len(c.rows)} trials in {time.perf_counter() - tic:.0f} s; seed {args.seed}")
    (args.work / "trials.json").write_text(json.dumps(c.rows, indent=1))
    return 0 if all(r["ok"] for r in c.rows) else 1


if __name__ == "__main__":
    sys.exit(main())
