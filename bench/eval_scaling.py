"""Evaluation throughput: episodes/s of ``bolttwin evaluate`` by backend and worker count.

    .venv/bin/python bench/eval_scaling.py [--episodes 100] [--out bench/results/eval_scaling.json]

The ``rule`` policy on the default scenario through the FMU co-simulation (``make fmus``
first), for 1, 2 and all local worker processes (``ProcessPoolExecutor``, spawn) and on a
local Ray with all local CPUs. Each configuration plays the same episodes into a fresh
folder (tasks of ``--chunk`` episodes, each part file written as in a real run).

``episodes_per_s`` is episodes / wall time of the whole run, starting the workers (or
Ray) included; ``steady_episodes_per_s`` counts only the episodes after the first task
came back, over the time since then (the rate a long evaluation approaches);
``backend_start_s`` is Ray's start-up (a process pool starts its workers inside the run).
The
development machine has 2 cores, so "all" is 2 there and the scaling stops at 2 workers;
the whole benchmark takes about a minute there (well under 3). The 1-minute load average
before and after is recorded: other work on the machine skews the comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from agent.evaluate import (
    Backend,
    EvalConfig,
    EvalTask,
    ProcessBackend,
    RayBackend,
    TaskResult,
    plan_evaluation,
    run_plan,
)
from twin.plant import fmu_dir
from twin.scenario import default_scenario_path

OUT = Path(__file__).resolve().parent / "results" / "eval_scaling.json"


class TimedBackend:
    """Wraps a backend and records when each task's result arrived."""

    def __init__(self, inner: Backend) -> None:
        self.inner = inner
        self.name = inner.name
        self.arrivals: list[tuple[float, int]] = []

    def map(self, fn: Callable[[EvalTask], TaskResult], tasks: Sequence[EvalTask]
            ) -> Iterator[TaskResult]:
        for result in self.inner.map(fn, tasks):
            self.arrivals.append((time.perf_counter(), len(result.task)))
            yield result

    def close(self) -> None:
        self.inner.close()


def measure(make: Callable[[], Backend], episodes: int, chunk: int) -> dict[str, float]:
    """Play ``episodes`` into a fresh folder on the backend ``make`` starts."""
    with tempfile.TemporaryDirectory(prefix="eval_scaling_") as tmp:
        cfg = EvalConfig(["rule"], [str(default_scenario_path())], episodes, Path(tmp),
                         plant="fmu", chunk=chunk)
        plan = plan_evaluation(cfg)
        t0 = time.perf_counter()
        backend = TimedBackend(make())
        started = time.perf_counter()
        try:
            run = run_plan(plan, backend, progress=False)
        finally:
            backend.close()
        wall = time.perf_counter() - t0
    first, _ = backend.arrivals[0]
    later = sum(n for _, n in backend.arrivals[1:])
    span = backend.arrivals[-1][0] - first
    return {"episodes": episodes, "wall_s": wall, "backend_start_s": started - t0,
            "episodes_per_s": episodes / wall,
            "steady_episodes_per_s": later / span if span > 0 else float("nan"),
            "success_rate": float(run.results["success"].mean()),
            "env_steps": int(run.results["steps"].sum())}


def fmus_missing() -> bool:
    """True, after saying so on stderr, if the built FMUs are not there."""
    if (fmu_dir() / "BoltExudyn.fmu").is_file():
        return False
    print(f"error: {fmu_dir()}/BoltExudyn.fmu not found; expected the built FMUs "
          "(make fmus)", file=sys.stderr)
    return True


def check_out(parser: argparse.ArgumentParser, out: Path) -> None:
    """``parser.error`` (exit 2) before any work if the JSON cannot be written to ``out``."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        parser.error(f"--out {out}: cannot make its folder ({err.strerror})")
    if out.is_dir():
        parser.error(f"--out {out}: expected a file path in a writable folder")
    existed = out.exists()
    try:  # a read-only file or file system, /proc, ...: found now, not after the work
        with out.open("a"):
            pass
    except OSError as err:
        parser.error(f"--out {out}: cannot be written ({err.strerror})")
    if not existed:
        out.unlink()


def worker_counts() -> list[int]:
    cores = os.cpu_count() or 1
    return sorted({1, min(2, cores), cores})


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--chunk", type=int, default=2, help="episodes per task")
    parser.add_argument("--no-ray", action="store_true", help="process pool only")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    if fmus_missing():
        return 2
    load_before = os.getloadavg()
    runs: dict[str, dict[str, dict[str, float]]] = {"process": {}, "ray": {}}
    for workers in worker_counts():
        runs["process"][str(workers)] = measure(lambda w=workers: ProcessBackend(w),
                                                args.episodes, args.chunk)
    cores = os.cpu_count() or 1
    if not args.no_ray:
        try:
            import ray  # noqa: F401
        except ImportError:
            print("note: ray is not installed (pip install 'bolttwin[ray]'); Ray skipped")
        else:
            runs["ray"][str(cores)] = measure(lambda: RayBackend(None, cores), args.episodes,
                                              args.chunk)
    result: dict[str, Any] = {
        "scenario": "default", "policy": "rule", "plant": "fmu", "episodes": args.episodes,
        "chunk": args.chunk, "cpu_count": cores, "machine": platform.platform(),
        "python": platform.python_version(),
        # Other work on the machine skews the scaling; a load above the cores says so.
        "load_average_1m": {"before": load_before[0], "after": os.getloadavg()[0]},
        "episodes_per_s": {b: {w: r["episodes_per_s"] for w, r in rs.items()}
                           for b, rs in runs.items() if rs},
        "steady_episodes_per_s": {b: {w: r["steady_episodes_per_s"] for w, r in rs.items()}
                                  for b, rs in runs.items() if rs},
        "runs": runs,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"{'backend':8} {'workers':>7} {'episodes/s':>10} {'steady/s':>9} {'wall s':>7} "
          f"{'start s':>7} {'speed-up':>8}")
    base = runs["process"]["1"]["episodes_per_s"]
    for backend, rs in runs.items():
        for workers, r in rs.items():
            print(f"{backend:8} {workers:>7} {r['episodes_per_s']:10.2f} "
                  f"{r['steady_episodes_per_s']:9.2f} {r['wall_s']:7.1f} "
                  f"{r['backend_start_s']:7.1f} {r['episodes_per_s'] / base:7.2f}x")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
