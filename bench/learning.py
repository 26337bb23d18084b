"""Learning benchmark on the default joint: MAPPO vs our plain PPO (``flat`` actions) vs
SB3 PPO, with the scripted ``geometric`` and ``rule`` controllers on the same episodes.

    .venv/bin/python bench/learning.py [--steps 50000] [--seeds 0 1 2] [--envs 8]
                                       [--eval-every 5000] [--eval-episodes 200]

Same scenario (default), seeds, env-step budget and held-out evaluation for every learner:
every ``--eval-every`` steps the deterministic policy plays ``--eval-episodes`` episodes
with the fixed evaluation seeds of ``agent.train`` (``EVAL_SEED_BASE + j``, disjoint from
training seeds). The scripted controllers play exactly those episodes once. Methods:

* ``mappo``: the model-driven MAPPO (contact-aware prior, residual warm start, adaptive
  reward), true-state acceptance;
* ``mappo_measured``: the same trained and judged under measured acceptance (the station
  accepts on its own estimate; a false accept is a failure);
* ``ppo_flat``: our PPO on the six flat primitives, linear reward (the paper's PPO);
* ``sb3_ppo``: Stable-Baselines3 PPO (2.9.2, default hyper-parameters, 8 subprocess
  envs, ``shaft`` actions, adaptive reward): an off-the-shelf learner;
* ``geometric``, ``rule`` (and ``geometric_measured``, ``rule_measured``): the scripted
  controllers, no training.

Per learner: ``steps_to_90`` / ``steps_to_95`` (median over seeds of the env steps at which
held-out success first reached 90 % / 95 %; null unless most seeds got there),
``wall_s_to_95``, and at the end of the budget ``final_success_rate``, ``mean_moves``,
``final_tilt_deg``, ``final_offset_mm``, ``false_accept_rate`` (seed means); the learning
curves per seed. Each finished (method, seed) is saved to ``bench/results/learning.json``
at once, so an interrupted benchmark keeps what it did; a rerun skips finished runs. Run
folders go to ``runs/bench-learning/``.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agent.runfiles import write_text

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "results" / "learning.json"
RUNS = ROOT / "runs" / "bench-learning"
SCENARIO = ROOT / "scenarios" / "default.yaml"
#: method -> (algorithm, acceptance)
OURS = {"mappo": ("mappo", "true_state"), "mappo_measured": ("mappo", "measured"),
        "ppo_flat": ("ppo", "true_state")}
SCRIPTED = {"geometric": ("geometric", "true_state"), "rule": ("rule", "true_state"),
            "geometric_measured": ("geometric", "measured"),
            "rule_measured": ("rule", "measured")}
#: Curve rows: (env steps, success, wall s, final tilt, final offset, mean moves, false acc.)
COLUMNS = ("step", "success", "wall_s", "tilt_deg", "offset_mm", "moves", "false_accept")


def _row(step: int, ev: dict[str, float], wall: float) -> list[float]:
    return [step, ev["eval/success_rate"], wall, ev["eval/final_tilt_deg"],
            ev["eval/final_offset_mm"], ev["eval/mean_steps"], ev["eval/false_accept_rate"]]


def run_ours(method: str, seed: int, args: argparse.Namespace) -> dict[str, Any]:
    from agent.train import train

    algo, acceptance = OURS[method]
    run_dir = RUNS / f"{method}-s{seed}-{args.steps // 1000}k"
    result = train(SCENARIO, algo, args.steps, seed=seed, run_dir=run_dir,
                   num_envs=args.envs, plant=args.plant, eval_every=args.eval_every,
                   eval_episodes=args.eval_episodes, progress=False, acceptance=acceptance,
                   resume=(run_dir / "checkpoint.pt").exists())  # an interrupted run goes on
    wall_at = {int(r["global_step"]): float(r["wall_s"]) for r in result.metrics}
    curve = [_row(int(e["global_step"]), e, wall_at.get(int(e["global_step"]), 0.0))
             for e in result.evals]
    return {"curve": curve, "wall_s": result.wall_s, "agent_share": result.agent_share}


class _Acting:
    """``evaluate`` wants ``act(obs, deterministic)``."""

    def __init__(self, fn: Any) -> None:
        self.fn = fn

    def act(self, obs: np.ndarray, deterministic: bool = True) -> Any:
        return self.fn(obs)


def _scenario(acceptance: str) -> Any:
    from twin.scenario import load_scenario

    scenario = load_scenario(SCENARIO)
    return scenario.model_copy(update={"episode": scenario.episode.model_copy(
        update={"acceptance": acceptance})})


def run_scripted(method: str, args: argparse.Namespace) -> dict[str, Any]:
    from agent.train import evaluate, make_twin_env
    from twin.controllers import control

    name, acceptance = SCRIPTED[method]
    env = make_twin_env(_scenario(acceptance), "tree", args.plant)
    ev = evaluate(_Acting(lambda obs: control(name, obs, env.layout)), env, args.eval_episodes)
    env.close()
    return {"curve": [_row(0, ev, 0.0)], "wall_s": 0.0, "agent_share": None}


def run_sb3(seed: int, args: argparse.Namespace) -> dict[str, Any]:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from agent.train import evaluate, make_twin_env

    scenario = _scenario("true_state")
    factory = functools.partial(make_twin_env, scenario, "shaft", args.plant)
    envs = SubprocVecEnv([factory] * args.envs, start_method="spawn")
    envs.seed(seed)
    model = PPO("MlpPolicy", envs, seed=seed, device="cpu", verbose=0)
    eval_env = make_twin_env(scenario, "shaft", args.plant)
    policy = _Acting(lambda obs: model.predict(obs, deterministic=True)[0])
    curve: list[list[float]] = [_row(0, evaluate(policy, eval_env, args.eval_episodes), 0.0)]
    clock = {"start": time.perf_counter(), "paused": 0.0}

    class Check(BaseCallback):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__()
            self.next = args.eval_every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next:
                t0 = time.perf_counter()
                ev = evaluate(policy, eval_env, args.eval_episodes)
                clock["paused"] += time.perf_counter() - t0
                wall = time.perf_counter() - clock["start"] - clock["paused"]
                curve.append(_row(self.num_timesteps, ev, wall))
                self.next += args.eval_every
            return True

    model.learn(args.steps, callback=Check())
    wall = time.perf_counter() - clock["start"] - clock["paused"]
    envs.close()
    eval_env.close()
    return {"curve": curve, "wall_s": wall, "agent_share": None}


def first(curve: list[list[float]], rate: float, column: int) -> float | None:
    return next((row[column] for row in curve if row[1] >= rate), None)


def median_or_null(values: list[float | None]) -> float | None:
    """Median over seeds; null unless more than half the seeds have a value."""
    have = sorted(v for v in values if v is not None)
    if len(have) * 2 <= len(values):
        return None
    padded = have + [float("inf")] * (len(values) - len(have))  # a miss counts as late
    return float(statistics.median(padded))


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def summarise(runs: dict[str, dict[str, Any]], budget: int) -> dict[str, Any]:
    out = {}
    for method, by_seed in runs.items():
        curves = [r["curve"] for r in by_seed.values()]
        finals = [c[-1] for c in curves if c]
        out[method] = {
            "steps_to_90": median_or_null([first(c, 0.90, 0) for c in curves]),
            "steps_to_95": median_or_null([first(c, 0.95, 0) for c in curves]),
            "wall_s_to_95": median_or_null([first(c, 0.95, 2) for c in curves]),
            "final_success_rate": _mean([f[1] for f in finals]),
            "mean_moves": _mean([f[5] for f in finals]),
            "final_tilt_deg": _mean([f[3] for f in finals]),
            "final_offset_mm": _mean([f[4] for f in finals]),
            "false_accept_rate": _mean([f[6] for f in finals]),
            "seeds": sorted(int(s) for s in by_seed),
            "budget_steps": 0 if method in SCRIPTED else budget,
            "curves": {s: r["curve"] for s, r in by_seed.items()},
            "wall_s": {s: r["wall_s"] for s, r in by_seed.items()},
            "agent_share": {s: r["agent_share"] for s, r in by_seed.items()},
        }
    return out


def _fmt(v: float | None, spec: str) -> str:
    return "never" if v is None else format(v, spec)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--methods", nargs="+",
                        default=[*SCRIPTED, "mappo", "mappo_measured", "ppo_flat", "sb3_ppo"])
    parser.add_argument("--envs", type=int, default=8)
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--plant", choices=["fmu", "inprocess"], default="fmu")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    saved = json.loads(args.out.read_text()) if args.out.exists() else {}
    runs: dict[str, dict[str, Any]] = saved.get("_runs", {})
    old = saved.get("_settings", {})
    for key in ("steps", "eval_episodes", "eval_every"):
        if old.get(key) not in (None, getattr(args, key)):
            raise SystemExit(f"{args.out} holds runs with another {key} ({old[key]}); move it "
                             "away first")
    for method in args.methods:
        for seed in ([0] if method in SCRIPTED else args.seeds):
            if str(seed) in runs.get(method, {}):
                continue
            print(f"running {method} seed {seed} ({args.steps} steps) ...", flush=True)
            if method in SCRIPTED:
                res = run_scripted(method, args)
            elif method == "sb3_ppo":
                res = run_sb3(seed, args)
            else:
                res = run_ours(method, seed, args)
            runs.setdefault(method, {})[str(seed)] = res
            result = {**summarise(runs, args.steps), "_runs": runs, "_columns": COLUMNS,
                      "_settings": {**vars(args), "out": str(args.out)},
                      "command": "python bench/learning.py"}
            args.out.parent.mkdir(parents=True, exist_ok=True)
            write_text(args.out, json.dumps(result, indent=2, default=str) + "\n")
    summary = summarise(runs, args.steps)
    print(f"{'method':20} {'to 90 %':>8} {'to 95 %':>8} {'final succ':>10} {'moves':>6} "
          f"{'false acc':>9} {'tilt deg':>8} {'offset mm':>9}")
    for method, s in summary.items():
        print(f"{method:20} {_fmt(s['steps_to_90'], '8.0f'):>8} "
              f"{_fmt(s['steps_to_95'], '8.0f'):>8} "
              f"{_fmt(s['final_success_rate'], '10.3f'):>10} {_fmt(s['mean_moves'], '6.2f'):>6} "
              f"{_fmt(s['false_accept_rate'], '9.3f'):>9} {_fmt(s['final_tilt_deg'], '8.3f'):>8} "
              f"{_fmt(s['final_offset_mm'], '9.3f'):>9}")


if __name__ == "__main__":
    main()
