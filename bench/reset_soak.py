"""Reset soak: many episode resets of the FMU co-simulation, watching memory.

    .venv/bin/python bench/reset_soak.py [--resets 10000] [--steps-per-episode 1]

Peers' users report FMUs that leak or crash after ~1,000 runs. This resets the full
co-simulation (servo FMU + bolt FMU: fmi2Reset, parameters, initialisation) again and
again, with a step or more after each reset, and records the process's resident memory
(RSS) along the way. Writes ``bench/results/reset_soak.json`` with ``rss_growth_mb``
(end minus the value after a warm-up of 200 resets) and ``resets_per_s``.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

import twin  # noqa: F401
from twin.env import BoltPostureEnv

OUT = Path(__file__).resolve().parent / "results" / "reset_soak.json"
WARMUP = 200


def rss_mb() -> float:
    """Current resident set size of this process (Linux /proc)."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--resets", type=int, default=10_000)
    parser.add_argument("--steps-per-episode", type=int, default=1)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    env = BoltPostureEnv(action_type="shaft", plant="fmu")
    action = np.array([0.2, -0.1], np.float32)
    samples: list[tuple[int, float]] = []
    rss_start = rss_mb()
    reset_time = 0.0
    for i in tqdm(range(args.resets), desc="resets (and their steps)", unit="reset"):
        t0 = time.perf_counter()
        env.reset(seed=i)
        reset_time += time.perf_counter() - t0
        for _ in range(args.steps_per_episode):
            env.step(action)
        if i == WARMUP - 1:
            rss_warm = rss_mb()
        if i % 500 == 0 or i == args.resets - 1:
            samples.append((i + 1, rss_mb()))
    env.close()
    rss_end = rss_mb()
    base = rss_warm if args.resets >= WARMUP else rss_start
    result = {
        "resets": args.resets, "steps_per_episode": args.steps_per_episode,
        "rss_start_mb": rss_start, "rss_after_warmup_mb": base, "rss_end_mb": rss_end,
        "rss_growth_mb": rss_end - base, "resets_per_s": args.resets / reset_time,
        "rss_samples": samples,
        "command": f"python bench/reset_soak.py --resets {args.resets} "
                   f"--steps-per-episode {args.steps_per_episode}",
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'resets':>8} {'resets/s':>9} {'RSS start':>10} {'after warm-up':>14} "
          f"{'end':>8} {'growth':>8}")
    print(f"{args.resets:8d} {result['resets_per_s']:9.1f} {rss_start:9.1f}M {base:13.1f}M "
          f"{rss_end:7.1f}M {result['rss_growth_mb']:7.2f}M")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
