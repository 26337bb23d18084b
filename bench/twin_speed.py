"""Environment speed: full FMU co-simulation vs the same models in-process, and the
training throughput on top of it.

    .venv/bin/python bench/twin_speed.py [--episodes 20] [--train-steps 20000]
                                         [--train-rounds 3]
                                         [--out bench/results/twin_speed.json]
                                         [--clock wall|cpu]

Both plants run the same episodes (same seeds, same policy) interleaved in one process,
so the ratio is measured side by side. Three workloads: the prior-knowledge ``rule``
policy (the headline), the contact-aware ``geometric`` controller (what a station does:
pivots at the wall, translations) and uniform ``random`` tree actions (hard pushes). The
per-layer split times the servo (FMU calls, or the Python reference model in-process), the
Exudyn model (its steps and its output computation), the rest of the bolt FMU's calls (the
pythonfmu/FMPy wrapper), the contact-aware joint model that turns rotation and
translation actions into shaft moves, the station's Kalman filter; "env + master" is what
remains of ``env.step``.

Training: ``bolttwin train`` (``agent.train.train``) with MAPPO on the default scenario,
no evaluation, for ``--train-steps`` env steps in a temporary run folder, in three layouts
interleaved over ``--train-rounds`` rounds (medians reported, every round kept): MAPPO's 8
envs in 2 workers of 4 (``train_env_steps_per_s``, ``train_agent_share``: what ``bolttwin
train`` does on 2 CPUs), 2 envs of one worker each (``one_env_per_process``) and 8 envs of
one worker each (``8_env_processes``, the layout of ``bolttwin train`` before envs shared a
worker). Env steps per second are over the training loop's wall time (prior training and
worker start-up excluded, as ``bolttwin train`` prints it); the agent's share is its PPO
forward passes and updates. ``--train-steps 0`` skips it.

``--clock cpu`` times the workloads by this process's CPU time instead of wall time: on a
machine shared with other jobs it moves far less with their load (the figures then include
about 1 us per timed call for reading that clock), for comparing commits side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import twin  # noqa: F401
from twin import bolt_model, servo
from twin.compiled_kinematics import CompiledKinematics
from twin.controllers import control
from twin.env import BoltPostureEnv
from twin.estimator import PoseEstimator
from twin.kinematics import JointKinematics
from twin.scenario import default_scenario_path

OUT = Path(__file__).resolve().parent / "results" / "twin_speed.json"


#: The workloads' clock: wall time, or the process's CPU time (``--clock cpu``).
CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}
clock = CLOCKS["wall"]


class Timers:
    """Accumulates wall time of wrapped callables by name."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                self.total[name] += clock() - t0

        return timed


def instrument(env: BoltPostureEnv, timers: Timers) -> None:
    """Time each FMU's per-step calls: doStep, get and set (FMU plant; call after the first
    reset has bound them). The bolt FMU computes its outputs when they are read."""
    plant = env.plant
    if hasattr(plant, "sim"):
        for name, fmu in plant.sim.components.items():
            for call in ("do_step", "read", "write"):
                setattr(fmu, call, timers.wrap(f"{name}_fmu", getattr(fmu, call)))


def policy_for(workload: str, env: BoltPostureEnv, rng: np.random.Generator
               ) -> Callable[[np.ndarray], Any]:
    if workload in ("rule", "geometric"):
        return lambda obs: control(workload, obs, env.layout)
    return lambda obs: {"path": int(rng.integers(4)),
                        "magnitude": rng.uniform(-1, 1, 2).astype(np.float32)}


def run_episode(env: BoltPostureEnv, workload: str, seed: int, stats: dict[str, float],
                timers: Timers) -> None:
    rng = np.random.default_rng(seed)
    policy = policy_for(workload, env, rng)
    outside_steps = dict(timers.total)  # the layers count time inside env.step only
    t0 = clock()
    obs, _ = env.reset(seed=seed)
    stats["reset_s"] += clock() - t0
    timers.total.clear()
    timers.total.update(outside_steps)
    stats["resets"] += 1
    while True:  # the env ends every episode
        action = policy(obs)
        t0 = clock()
        obs, _, terminated, truncated, info = env.step(action)
        stats["step_s"] += clock() - t0
        stats["steps"] += 1
        stats["success"] += info["success"]
        if terminated or truncated:
            break


def class_timers(timers: Timers) -> Callable[[], None]:
    """Time the models' own step methods everywhere in this process (the FMU's copy of the
    bolt model included: pythonfmu runs it in this interpreter). Returns the undo."""
    targets = [(bolt_model.BoltModel, "advance_to", "exudyn_model"),
               (bolt_model.BoltModel, "_compute_outputs", "exudyn_model"),
               (servo.ServoXY, "step", "servo_model"),
               # the Python reference and the compiled model the environment uses
               *((cls, attr, "joint_model") for cls in (JointKinematics, CompiledKinematics)
                 for attr in ("rotation_move", "translation_move")),
               (PoseEstimator, "update", "estimator")]
    originals = [getattr(cls, attr) for cls, attr, _ in targets]
    for (cls, attr, name), fn in zip(targets, originals, strict=True):
        setattr(cls, attr, timers.wrap(name, fn))

    def undo() -> None:
        for (cls, attr, _), fn in zip(targets, originals, strict=True):
            setattr(cls, attr, fn)

    return undo


def measure(workload: str, episodes: int) -> dict[str, Any]:
    envs = {kind: BoltPostureEnv(action_type="tree", plant=kind) for kind in ("fmu", "inprocess")}
    timers = {kind: Timers() for kind in envs}
    stats: dict[str, dict[str, float]] = {kind: defaultdict(float) for kind in envs}
    for kind, env in envs.items():
        env.reset(seed=0)  # instantiates the FMUs (which binds their fast call paths)
        instrument(env, timers[kind])
    for episode in range(episodes):  # interleaved: machine noise hits both alike
        for kind, env in envs.items():
            undo = class_timers(timers[kind])
            try:
                run_episode(env, workload, 1000 + episode, stats[kind], timers[kind])
            finally:
                undo()
    out: dict[str, Any] = {}
    for kind, st in stats.items():
        t, n = timers[kind].total, st["steps"]
        per = {k: 1e6 * v / n for k, v in t.items()}
        if kind == "fmu":
            layers = {"servo_fmu": per["servo_fmu"], "exudyn_model": per["exudyn_model"],
                      "bolt_fmu_wrapper": per["bolt_fmu"] - per["exudyn_model"]}
        else:
            layers = {"servo_model": per["servo_model"], "exudyn_model": per["exudyn_model"]}
        layers["joint_model"] = per.get("joint_model", 0.0)  # the actions' contact model
        layers["estimator"] = per.get("estimator", 0.0)  # the station's Kalman filter
        layers["env_and_master"] = 1e6 * st["step_s"] / n - sum(layers.values())
        out[kind] = {"env_steps_per_s": n / st["step_s"], "steps": int(n),
                     "episodes": int(st["resets"]), "success_rate": st["success"] / st["resets"],
                     "reset_s": st["reset_s"] / st["resets"],
                     "layers_us_per_step": {k: round(v, 1) for k, v in layers.items()}}
        envs[kind].close()
    out["overhead_ratio"] = out["inprocess"]["env_steps_per_s"] / out["fmu"]["env_steps_per_s"]
    return out


def measure_training(steps: int, num_envs: int, envs_per_worker: int) -> dict[str, Any]:
    """``bolttwin train --algo mappo --envs N --envs-per-worker K --eval-episodes 0`` on the
    default scenario."""
    from agent.train import train  # torch: imported only when training is measured

    with tempfile.TemporaryDirectory(prefix="twin-speed-train-") as tmp:
        result = train(default_scenario_path(), "mappo", steps, num_envs=num_envs,
                       envs_per_worker=envs_per_worker, eval_episodes=0, progress=False,
                       run_dir=Path(tmp) / "run")
    return {"env_steps_per_s": result.global_step / result.wall_s,
            "agent_share": result.agent_share, "env_share": result.env_s / result.wall_s,
            "env_steps": result.global_step, "wall_s": result.wall_s, "num_envs": num_envs,
            "env_processes": -(-num_envs // envs_per_worker), "algo": "mappo",
            "command": f"bolttwin train --scenario scenarios/default.yaml --algo mappo "
                       f"--envs {num_envs} --envs-per-worker {envs_per_worker} --steps {steps} "
                       "--eval-episodes 0 --no-progress"}


#: The training layouts compared: (envs, envs per worker process).
LAYOUTS = {"8_envs_in_2_workers": (8, 4), "one_env_per_process": (2, 1),
           "8_env_processes": (8, 1)}


def measure_layouts(steps: int, rounds: int) -> dict[str, Any]:
    """``measure_training`` of every layout, interleaved over ``rounds`` (the machine's
    load moves between rounds; each layout sees every phase), with per-layout medians."""
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in LAYOUTS}
    for _ in range(rounds):
        for name, (envs, per_worker) in LAYOUTS.items():
            runs[name].append(measure_training(steps, envs, per_worker))
    layouts = {}
    for name, rows in runs.items():
        layouts[name] = {**{k: rows[0][k] for k in ("num_envs", "env_processes", "env_steps",
                                                    "algo", "command")},
                         "env_steps_per_s": statistics.median(r["env_steps_per_s"] for r in rows),
                         "agent_share": statistics.median(r["agent_share"] for r in rows),
                         "rounds": rows}
    return {"rounds": rounds, "layouts": layouts}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--train-steps", type=int, default=20_000,
                        help="env steps of each training measurement (0: skip them)")
    parser.add_argument("--train-rounds", type=int, default=3,
                        help="interleaved rounds of the three training layouts")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--clock", choices=tuple(CLOCKS), default="wall",
                        help="time the workloads by wall time or by this process's CPU time")
    args = parser.parse_args()
    if args.train_rounds < 1:
        parser.error(f"--train-rounds {args.train_rounds}: expected at least 1")
    global clock
    clock = CLOCKS[args.clock]
    load_before = os.getloadavg()[0]
    results = {w: measure(w, args.episodes) for w in ("rule", "geometric", "random")}
    training = measure_layouts(args.train_steps, args.train_rounds) \
        if args.train_steps > 0 else None
    rule = results["rule"]
    summary = {
        "env_steps_per_s_fmu": rule["fmu"]["env_steps_per_s"],
        "env_steps_per_s_inprocess": rule["inprocess"]["env_steps_per_s"],
        "overhead_ratio": rule["overhead_ratio"],
        "reset_s": rule["fmu"]["reset_s"],
        "reset_s_inprocess": rule["inprocess"]["reset_s"],
        "layers_us_per_step_fmu": rule["fmu"]["layers_us_per_step"],
        "layers_us_per_step_inprocess": rule["inprocess"]["layers_us_per_step"],
        "env_steps_per_s_fmu_random": results["random"]["fmu"]["env_steps_per_s"],
        "env_steps_per_s_fmu_geometric": results["geometric"]["fmu"]["env_steps_per_s"],
        "train_env_steps_per_s": None if training is None
        else training["layouts"]["8_envs_in_2_workers"]["env_steps_per_s"],
        "train_agent_share": None if training is None
        else training["layouts"]["8_envs_in_2_workers"]["agent_share"],
        "headline_workload": "rule",
        "workloads": results,
        "training": training,
        "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform(),
                    "load_average_1min": [load_before, os.getloadavg()[0]]},
        "clock": args.clock,
        "command": f"python bench/twin_speed.py --episodes {args.episodes} "
                   f"--train-steps {args.train_steps} --train-rounds {args.train_rounds}"
                   + ("" if args.clock == "wall" else f" --clock {args.clock}"),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=2) + "\n")
    print(f"{'workload':9} {'plant':10} {'steps/s':>8} {'reset ms':>9} {'success':>8}  "
          "layers (us/step)")
    for w, res in results.items():
        for kind in ("fmu", "inprocess"):
            r = res[kind]
            layers = ", ".join(f"{k} {v:.0f}" for k, v in r["layers_us_per_step"].items())
            print(f"{w:9} {kind:10} {r['env_steps_per_s']:8.1f} {1e3 * r['reset_s']:9.2f} "
                  f"{r['success_rate']:8.2f}  {layers}")
        print(f"{w:9} overhead_ratio (inprocess/fmu) = {res['overhead_ratio']:.3f}")
    for t in (training or {"layouts": {}})["layouts"].values():
        rounds = ", ".join(f"{r['env_steps_per_s']:.0f}" for r in t["rounds"])
        print(f"training (MAPPO, {t['num_envs']} envs in {t['env_processes']} env processes, "
              f"{t['env_steps']} steps): median {t['env_steps_per_s']:.0f} env steps/s "
              f"(rounds: {rounds}), agent {t['agent_share']:.1%} of the loop")
    print(f"load average (1 min) before / after: {load_before:.2f} / {os.getloadavg()[0]:.2f}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
