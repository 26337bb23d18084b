"""Training throughput by worker backend: env steps/s and agent share of ``train``.

    .venv/bin/python bench/train_scaling.py [--steps 4096] [--workers 1 2] [--rounds 2]
        [--algo mappo] [--ray-address ADDRESS] [--leak-runs 20]
        [--out bench/results/train_scaling.json]

For every worker count, ``agent.train.train`` runs ``--steps`` env steps on the default
scenario through the FMU co-simulation (``make fmus`` first) with the env workers as
processes (``ProcessVectorEnv``) and as Ray actors (``RayVectorEnv``, one env each), one
env per worker, no evaluation. The configurations run interleaved, ``--rounds`` times
(process, Ray, process, Ray, ...), and the median of the rounds is reported, so both
backends see the same load on a noisy machine. ``steps_per_s`` is env steps / the
training loop's wall time (``TrainResult``: start-up, i.e. starting the workers and
training the prior, is not counted); ``agent_share`` the learner's part of it (PPO
forward passes and updates); ``ray_vs_process`` the ratio of the two at each worker count.

Ray is started once for the whole benchmark (a local Ray with as many CPUs as the largest
worker count, or ``--ray-address``: a cluster, e.g. ``--ray-address HEAD_HOST:6379
--workers 1 2 4 8 16 32`` after ``ray start --head`` there and ``ray start --address``
on the other nodes; the learner then runs on this machine).

``--leak-runs N``: a fresh run and N resumed runs of 64 steps each on Ray (the FMU
co-simulation, ``ppo``); after the last one the benchmark counts the Ray actors not
``DEAD`` and the FMU extraction folders the actors left in their temp dir (a local Ray
only: its workers get a temp dir of their own).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

from eval_scaling import fmus_missing  # bench/ is the script's folder

from agent.train import train
from twin.ray_vector import connect_ray, import_ray
from twin.scenario import default_scenario_path

OUT = Path(__file__).resolve().parent / "results" / "train_scaling.json"
BACKENDS = ("process", "ray")
#: A small prior network training: it does not change the speed of a step, only start-up.
PRIOR_SIZES = (400, 100, 5)
LEAK_CHUNK = 64


def run_once(backend: str, workers: int, steps: int, algo: str, ray_address: str,
             tmp: Path) -> dict[str, float]:
    """One training run; its throughput and agent share."""
    run_dir = Path(tempfile.mkdtemp(prefix=f"{backend}-{workers}-", dir=tmp)) / "run"
    result = train(default_scenario_path(), algo, steps, seed=0, run_dir=run_dir,
                   num_envs=workers, envs_per_worker=1, eval_episodes=0, progress=False,
                   prior_sizes=PRIOR_SIZES,
                   ray_address=ray_address if backend == "ray" else None)
    return {"steps": result.global_step, "wall_s": result.wall_s,
            "steps_per_s": result.global_step / result.wall_s,
            "agent_share": result.agent_share, "env_s": result.env_s}


def scaling(args: argparse.Namespace, tmp: Path) -> dict[str, dict[str, list[dict[str, float]]]]:
    runs: dict[str, dict[str, list[dict[str, float]]]] = {b: {} for b in BACKENDS}
    for r in range(args.rounds):
        for workers in args.workers:
            for backend in BACKENDS:
                row = run_once(backend, workers, args.steps, args.algo, args.ray_address, tmp)
                runs[backend].setdefault(str(workers), []).append(row)
                print(f"round {r + 1}: {backend:7} {workers:>2} workers "
                      f"{row['steps_per_s']:7.0f} env steps/s, agent {row['agent_share']:.0%}",
                      flush=True)
    return runs


def median(rows: list[dict[str, float]], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def leak_check(runs: int, ray_address: str, worker_tmp: Path | None, tmp: Path
               ) -> dict[str, Any]:
    """A fresh run and ``runs`` resumes on Ray; what is left afterwards."""
    ray = import_ray()
    run_dir = tmp / "leak" / "run"
    for k in range(runs + 1):
        train(default_scenario_path(), "ppo", LEAK_CHUNK * (runs + 1), seed=1, run_dir=run_dir,
              num_envs=2, num_steps=LEAK_CHUNK // 2, eval_episodes=0, progress=False,
              resume=k > 0, stop_after=LEAK_CHUNK * (k + 1), ray_address=ray_address)
    alive = sum(a["State"] != "DEAD" for a in ray._private.state.actors().values())
    folders = None if worker_tmp is None else len(list(worker_tmp.glob("bolttwin-fmu-*")))
    return {"resumed_runs": runs, "alive_actors": alive, "fmu_folders_left": folders}


def start_ray(address: str, workers: int, tmp: Path) -> Path | None:
    """Ray for the whole benchmark; the workers' own temp dir for a local Ray."""
    if address:
        connect_ray(address)
        return None
    worker_tmp = tmp / "worker-tmp"
    worker_tmp.mkdir()
    import_ray().init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                      runtime_env={"env_vars": {"TMPDIR": str(worker_tmp)}})
    return worker_tmp


def summary(args: argparse.Namespace, runs: dict[str, Any], leak: dict[str, Any] | None,
            load_before: float) -> dict[str, Any]:
    sps = {b: {w: median(rs, "steps_per_s") for w, rs in runs[b].items()} for b in BACKENDS}
    share = {b: {w: median(rs, "agent_share") for w, rs in runs[b].items()} for b in BACKENDS}
    return {**sps, "agent_share": share,
            "ray_vs_process": {w: sps["ray"][w] / sps["process"][w] for w in sps["process"]},
            "steps_per_config": args.steps, "rounds": args.rounds, "algo": args.algo,
            "scenario": "default", "plant": "fmu",
            "ray_cluster": args.ray_address or "local", "cpu_count": os.cpu_count(),
            "machine": platform.platform(), "python": platform.python_version(),
            # other work on the machine skews every figure; a load above the cores says so
            "load_average_1m": {"before": load_before, "after": os.getloadavg()[0]},
            "leak_check": leak, "runs": runs}


def print_table(result: dict[str, Any]) -> None:
    print(f"{'workers':>7} {'process steps/s':>15} {'ray steps/s':>11} {'ray/process':>11} "
          f"{'agent share p/r':>15}")
    for w in result["process"]:
        share = result["agent_share"]
        print(f"{w:>7} {result['process'][w]:15.0f} {result['ray'][w]:11.0f} "
              f"{result['ray_vs_process'][w]:11.2f} "
              f"{share['process'][w]:7.0%}/{share['ray'][w]:.0%}")
    if result["leak_check"]:
        print("leak check: {resumed_runs} resumed runs leave {alive_actors} Ray actors and "
              "{fmu_folders_left} FMU folders".format(**result["leak_check"]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=4096, help="env steps per configuration")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--algo", default="mappo")
    parser.add_argument("--ray-address", default="", help="a Ray cluster (default: local)")
    parser.add_argument("--leak-runs", type=int, default=0)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    if fmus_missing():
        return 2
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="train_scaling_") as name:
        tmp = Path(name)
        worker_tmp = start_ray(args.ray_address, max(args.workers), tmp)
        try:
            runs = scaling(args, tmp)
            leak = (leak_check(args.leak_runs, args.ray_address, worker_tmp, tmp)
                    if args.leak_runs else None)
        finally:
            import_ray().shutdown()
    result = summary(args, runs, leak, load_before)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print_table(result)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
