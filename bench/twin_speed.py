"""Environment speed: full FMU co-simulation vs the same models in-process, and the
training throughput on top of it.

    .venv/bin/python bench/twin_speed.py [--episodes 20] [--train-steps 20000]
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
2 env processes, no evaluation, for ``--train-steps`` env steps in a temporary run folder:
``train_env_steps_per_s`` is env steps over the training loop's wall time (prior training
and worker start-up excluded, as ``bolttwin train`` prints it), ``train_agent_share`` the
agent's part (PPO forward passes and updates). ``--train-steps 0`` skips it.

``--clock cpu`` times the workloads by this process's CPU time instead of wall time: on a
machine shared with other jobs it moves far less with their load (the figures then include
about 1 us per timed call for reading that clock), for comparing commits side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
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


def measure_training(steps: int, num_envs: int = 2) -> dict[str, Any]:
    """``bolttwin train --algo mappo --envs 2 --eval-episodes 0`` on the default scenario."""
    from agent.train import train  # torch: imported only when training is measured

    with tempfile.TemporaryDirectory(prefix="twin-speed-train-") as tmp:
        result = train(default_scenario_path(), "mappo", steps, num_envs=num_envs,
                       eval_episodes=0, progress=False, run_dir=Path(tmp) / "run")
    return {"env_steps_per_s": result.global_step / result.wall_s,
            "agent_share": result.agent_share, "env_share": result.env_s / result.wall_s,
            "env_steps": result.global_step, "wall_s": result.wall_s, "num_envs": num_envs,
            "algo": "mappo",
            "command": f"bolttwin train --scenario scenarios/default.yaml --algo mappo "
                       f"--envs {num_envs} --steps {steps} --eval-episodes 0 --no-progress"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--train-steps", type=int, default=20_000,
                        help="env steps of the training measurement (0: skip it)")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--clock", choices=tuple(CLOCKS), default="wall",
                        help="time the workloads by wall time or by this process's CPU time")
    args = parser.parse_args()
    global clock
    clock = CLOCKS[args.clock]
    load_before = os.getloadavg()[0]
    results = {w: measure(w, args.episodes) for w in ("rule", "geometric", "random")}
    training = measure_training(args.train_steps) if args.train_steps > 0 else None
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
        "train_env_steps_per_s": None if training is None else training["env_steps_per_s"],
        "train_agent_share": None if training is None else training["agent_share"],
        "headline_workload": "rule",
        "workloads": results,
        "training": training,
        "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform(),
                    "load_average_1min": [load_before, os.getloadavg()[0]]},
        "clock": args.clock,
        "command": f"python bench/twin_speed.py --episodes {args.episodes} "
                   f"--train-steps {args.train_steps}"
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
    if training is not None:
        print(f"training (MAPPO, {training['num_envs']} env processes, {training['env_steps']} "
              f"steps): {training['env_steps_per_s']:.0f} env steps/s, agent "
              f"{training['agent_share']:.1%}, env {training['env_share']:.1%} of the loop")
    print(f"load average (1 min) before / after: {load_before:.2f} / {os.getloadavg()[0]:.2f}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
