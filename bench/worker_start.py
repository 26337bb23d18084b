"""What an env worker process costs to start: wall time to the first observations, memory.

    .venv/bin/python bench/worker_start.py [--workers 2] [--rounds 5]
        [--out bench/results/worker_start.json]

``bolttwin train`` hands each worker process the env factories of ``agent.envs``; a
spawned worker unpickles them and imports what they are defined in, the twin without
torch. Side by side, interleaved over ``--rounds`` rounds (the order alternating; medians
reported), the same factories wrapped so that the worker imports ``agent.train`` first,
which imports torch for the learner: what a worker cost when the factories lived there.
For each variant: ``ProcessVectorEnv`` of ``--workers`` processes, one default-scenario env
each (FMU co-simulation: ``make fmus`` first), timed from the start of the processes to
the reset observations; then each worker's resident memory (``VmRSS``) and the part of it
that is its own (``RssAnon``: shared library pages count in every process's ``VmRSS``).
A spawned worker also runs the main module's imports: ``bolttwin``'s import no torch
(``agent.train`` is imported when a command needs it), nor do this script's.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym

from agent.envs import make_twin_env, worker_env
from twin.scenario import default_scenario_path, load_scenario
from twin.vector import EnvFactory, ProcessVectorEnv

OUT = Path(__file__).resolve().parent / "results" / "worker_start.json"
VARIANTS = ("agent.envs", "agent.train imported first")
MEMORY = {"rss_mb": "VmRSS:", "rss_anon_mb": "RssAnon:"}


def train_module_first(factory: EnvFactory) -> gym.Env[Any, Any]:
    """The factory's env, in a worker that has imported ``agent.train`` (and so torch);
    module level, so it pickles."""
    import agent.train  # noqa: F401

    return factory()


def factories(variant: str, workers: int) -> list[EnvFactory]:
    """``train``'s factories for ``workers`` envs of the default scenario (MAPPO's)."""
    base = functools.partial(make_twin_env, [load_scenario(default_scenario_path())], "tree",
                             "fmu", 1, True)
    made = [functools.partial(worker_env, base, 0, i) for i in range(workers)]
    if variant == VARIANTS[0]:
        return made
    return [functools.partial(train_module_first, f) for f in made]


def memory_mb(pid: int) -> dict[str, float]:
    """``MEMORY``'s figures of process ``pid`` (MB), from /proc."""
    fields = {line.split()[0]: int(line.split()[1]) / 1024
              for line in Path(f"/proc/{pid}/status").read_text().splitlines()
              if line.split() and line.split()[0] in MEMORY.values()}
    return {key: fields[field] for key, field in MEMORY.items()}


def measure(variant: str, workers: int) -> dict[str, float]:
    """Start the workers, reset them; the time it took and the workers' memory."""
    start = time.perf_counter()
    envs = ProcessVectorEnv(factories(variant, workers), envs_per_worker=1)
    try:
        envs.reset(seed=0)
        start_s = time.perf_counter() - start
        memory = [memory_mb(pid) for pid in envs.worker_pids()]
        return {"start_s": start_s} | {key: statistics.mean(m[key] for m in memory)
                                       for key in MEMORY}
    finally:
        envs.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    for name in ("workers", "rounds"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} {getattr(args, name)}: expected at least 1")
    # Here, not at the top: a spawned worker runs this module's imports, and this one's
    # (agent.evaluate, pandas) would count in its memory.
    from eval_scaling import check_out, fmus_missing  # bench/ is the script's folder

    check_out(parser, args.out)
    if fmus_missing():
        return 1
    rounds: dict[str, list[dict[str, float]]] = {v: [] for v in VARIANTS}
    for r in range(args.rounds):
        for variant in VARIANTS if r % 2 == 0 else VARIANTS[::-1]:
            rounds[variant].append(measure(variant, args.workers))
    result: dict[str, Any] = {
        "variants": {v: {key: statistics.median(r[key] for r in rows)
                         for key in ("start_s", *MEMORY)} | {"rounds": rows}
                     for v, rows in rounds.items()},
        "settings": {"workers": args.workers, "rounds": args.rounds,
                     "cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0]},
        "command": " ".join(["python", "bench/worker_start.py", *sys.argv[1:]]),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'worker factories':28} {'start s':>8} {'RSS MB':>7} {'own MB':>7}   "
          f"({args.workers} workers, median of {args.rounds} rounds)")
    for variant, row in result["variants"].items():
        print(f"{variant:28} {row['start_s']:8.2f} {row['rss_mb']:7.0f} "
              f"{row['rss_anon_mb']:7.0f}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
