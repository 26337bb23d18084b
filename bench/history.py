"""What the policy needs to see through the vision noise: the station's estimate, the last
k frames and moves, or both (default joint, vision noise 0.1 mm against a 0.15 mm
tolerance).

    .venv/bin/python bench/history.py [--steps 20000] [--seeds 0] [--ks 1 2 4]
                                      [--eval-episodes 200]

For each observation layout (``history`` k, with or without the Kalman estimate) the
model-driven MAPPO trains ``--steps`` env steps and its deterministic policy plays the
held-out episodes of ``agent.train`` (``EVAL_SEED_BASE + j``); the geometric controller
plays the same episodes acting on the estimate or on the newest frame alone. Without the
estimate the model prior acts on the newest frame, so what the network makes of the k
frames and moves is all the filtering there is. Writes ``bench/results/history.json``
(``{"layouts": {LABEL: {"history", "estimate", "mappo": {...}, ...}}, "geometric":
{"estimate": {...}, "frame": {...}}}``) and prints a table; finished runs are kept.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import torch

from agent.runfiles import write_text

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "results" / "history.json"
RUNS = ROOT / "runs" / "bench-history"
SCENARIO = ROOT / "scenarios" / "default.yaml"


def _summary(ev: dict[str, float]) -> dict[str, float]:
    return {"success_rate": ev["eval/success_rate"], "mean_moves": ev["eval/mean_steps"],
            "final_offset_mm": ev["eval/final_offset_mm"],
            "final_tilt_deg": ev["eval/final_tilt_deg"]}


def run_mappo(k: int, estimate: bool, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    from agent.train import train

    run_dir = RUNS / f"mappo-k{k}-{'est' if estimate else 'raw'}-s{seed}-{args.steps // 1000}k"
    result = train(SCENARIO, "mappo", args.steps, seed=seed, run_dir=run_dir,
                   num_envs=args.envs, eval_every=args.steps, eval_episodes=args.eval_episodes,
                   progress=False, history=k, estimate=estimate,
                   resume=(run_dir / "checkpoint.pt").exists())
    return {"start": _summary(result.evals[0]), "end": _summary(result.evals[-1]),
            "steps": result.global_step}


def run_geometric(estimate: bool, args: argparse.Namespace) -> dict[str, float]:
    from agent.train import evaluate, make_twin_env
    from twin.controllers import control
    from twin.scenario import load_scenario

    env = make_twin_env(load_scenario(SCENARIO), "tree", "fmu", estimate=estimate)

    class Acting:
        def act(self, obs: Any, deterministic: bool = True) -> Any:
            return control("geometric", obs, env.layout)

    ev = evaluate(Acting(), env, args.eval_episodes)
    env.close()
    return _summary(ev)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--ks", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--envs", type=int, default=8)
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    saved = json.loads(args.out.read_text()) if args.out.exists() else {}
    layouts: dict[str, Any] = saved.get("layouts", {})
    geometric = saved.get("geometric") or {"estimate": run_geometric(True, args),
                                           "frame": run_geometric(False, args)}

    def save() -> None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        data = {"layouts": layouts, "geometric": geometric, "budget_steps": args.steps,
                "eval_episodes": args.eval_episodes,
                "command": f"python bench/history.py --steps {args.steps} --seeds "
                           f"{' '.join(map(str, args.seeds))} --ks {' '.join(map(str, args.ks))}"}
        write_text(args.out, json.dumps(data, indent=2) + "\n")

    save()
    for estimate in (True, False):
        for k in args.ks:
            label = f"k={k}, {'estimate' if estimate else 'frames only'}"
            entry = layouts.setdefault(label, {"history": k, "estimate": estimate, "seeds": {}})
            for seed in args.seeds:
                if str(seed) not in entry["seeds"]:
                    print(f"running {label} seed {seed} ...", flush=True)
                    entry["seeds"][str(seed)] = run_mappo(k, estimate, seed, args)
                    save()
    print(f"{'observation':24} {'start succ':>10} {'moves':>6} {'end succ':>9} {'moves':>6}")
    for label, entry in layouts.items():
        for seed, r in entry["seeds"].items():
            print(f"{label:24} {r['start']['success_rate']:10.3f} "
                  f"{r['start']['mean_moves']:6.2f} {r['end']['success_rate']:9.3f} "
                  f"{r['end']['mean_moves']:6.2f}   (seed {seed})")
    for what, r in geometric.items():
        print(f"geometric on the {what:9} {r['success_rate']:10.3f} {r['mean_moves']:6.2f}")


if __name__ == "__main__":
    main()
