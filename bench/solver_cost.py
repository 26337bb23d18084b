"""Where the Exudyn model's time goes: Newton iterations per solver step, free and in
contact, Exudyn's own timers, and what one Newton iteration's calls cost.

    .venv/bin/python bench/solver_cost.py [--episodes 30] [--out bench/results/solver_cost.json]

In-process plant (the bolt FMU runs the same ``BoltModel``), default scenario, the
``rule`` workload and uniform ``random`` tree actions, one solver step per communication
step of 10 ms. ``newton_per_step`` splits the steps by whether the bolt touches the wall
or the bearing at the step's end. ``timers_us_per_step`` are Exudyn's solver timers
(``solver.timer``, switched on after each episode's first step, which they leave out;
they cost time of their own, so read them as shares). ``call_costs_us`` times the
solver's Jacobian and residual at one contact state (the fastest of 5 runs of 2000
calls each): as shipped, with the contact's user functions replaced by ones that return
zeros at once (the Python crossing alone), without them, and without the socket
connector too.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from twin import bolt_model
from twin.controllers import control
from twin.env import BoltPostureEnv

OUT = Path(__file__).resolve().parent / "results" / "solver_cost.json"
TIMERS = ("ODE2RHS", "jacobianODE2", "massMatrix", "factorization", "newtonIncrement",
          "integrationFormula", "python", "overhead")


def _harvest(model: Any, acc: dict[str, float]) -> None:
    timer = model._solver.timer
    if timer.useTimer:
        for name in TIMERS:
            acc[name] += getattr(timer, name)


class NewtonCounter:
    """Counts Newton iterations of every solver step (``BoltModel._solve`` wrapped while
    in use), into ``steps[key]``, the key "contact" or "free" by the state at the step's
    end; ``tag`` prefixes the key (one counter for several envs)."""

    def __init__(self) -> None:
        self.steps: dict[str, list[int]] = defaultdict(list)
        self.tag = ""
        self._original = bolt_model.BoltModel._solve

    def __enter__(self) -> NewtonCounter:
        original, counter = self._original, self

        def solve(model: bolt_model.BoltModel, t_end_s: float, n: int) -> str:
            before = 0 if model._fresh else model._solver.it.newtonStepsCount
            error = original(model, t_end_s, n)
            out = model.outputs()
            touching = out.wall_force_n > 0.0 or out.bearing_force_n > 0.0
            counter.steps[counter.tag + ("contact" if touching else "free")].append(
                model._solver.it.newtonStepsCount - before)
            model._solver.timer.useTimer = True
            return error

        bolt_model.BoltModel._solve = solve  # type: ignore[method-assign]
        return self

    def __exit__(self, *exc: object) -> None:
        bolt_model.BoltModel._solve = self._original  # type: ignore[method-assign]

    def per_step(self, tag: str = "") -> dict[str, float]:
        free, contact = self.steps[tag + "free"], self.steps[tag + "contact"]
        return {"free": statistics.fmean(free) if free else 0.0,
                "contact": statistics.fmean(contact) if contact else 0.0,
                "all": statistics.fmean(free + contact),
                "share_in_contact": len(contact) / len(free + contact),
                "solver_steps": len(free + contact)}


def _action(workload: str, obs: np.ndarray, env: BoltPostureEnv, rng: np.random.Generator
            ) -> Any:
    if workload == "random":
        return {"path": int(rng.integers(4)), "magnitude": rng.uniform(-1, 1, 2).astype(np.float32)}
    return control(workload, obs, env.layout)


def iteration_profile(workload: str, episodes: int) -> dict[str, Any]:
    """Newton iterations per solver step (free / in contact) and Exudyn's timers."""
    timers: dict[str, float] = defaultdict(float)
    env = BoltPostureEnv(action_type="tree", plant="inprocess")
    with NewtonCounter() as counter:
        for episode in range(episodes):
            rng = np.random.default_rng(episode)
            obs, _ = env.reset(seed=1000 + episode)
            while True:
                obs, _, terminated, truncated, _ = env.step(_action(workload, obs, env, rng))
                if terminated or truncated:
                    break
            model = env.plant.bolt  # type: ignore[attr-defined]
            _harvest(model, timers)  # before the next episode's initialisation resets them
            model._solver.timer.Reset(True)
    env.close()
    newton = counter.per_step()
    return {"newton_per_step": newton,
            "timers_us_per_step": {k: round(1e6 * v / newton["solver_steps"], 1)
                                   for k, v in timers.items()}}


def tolerance_effect(workload: str, episodes: int, tolerances: tuple[float, ...]
                     ) -> dict[str, Any]:
    """The same episodes under other Newton relative tolerances (one env each, the
    episodes interleaved so that each timing is side by side): Newton iterations, CPU
    time per env step, success, moves, and how far the pose after the first move parts
    from the first tolerance's (the same action from the same observation)."""
    envs = {tol: BoltPostureEnv(action_type="tree", plant="inprocess") for tol in tolerances}
    stats: dict[float, dict[str, float]] = {tol: defaultdict(float) for tol in tolerances}
    first_pose: dict[float, list[np.ndarray]] = {tol: [] for tol in tolerances}
    for tol, env in envs.items():
        env.reset(seed=0)
        newton = env.plant.bolt._settings.timeIntegration.newton  # type: ignore[attr-defined]
        newton.relativeTolerance = tol
    with NewtonCounter() as counter:
        for episode in range(episodes):
            for tol in tolerances if episode % 2 == 0 else tolerances[::-1]:
                env, st, rng = envs[tol], stats[tol], np.random.default_rng(episode)
                counter.tag = f"{tol:g}:"
                obs, _ = env.reset(seed=1000 + episode)
                while True:
                    t0 = time.process_time()
                    obs, _, terminated, truncated, info = env.step(
                        _action(workload, obs, env, rng))
                    st["cpu_s"] += time.process_time() - t0
                    st["moves"] += 1
                    if len(first_pose[tol]) == episode:
                        first_pose[tol].append(np.array(info["pose"]))
                    if terminated or truncated:
                        break
                st["success"] += bool(info["success"])
    reference = np.array(first_pose[tolerances[0]])
    out = {}
    for tol in tolerances:
        st = stats[tol]
        out[f"{tol:g}"] = {
            "newton_per_step": counter.per_step(f"{tol:g}:"),
            "cpu_us_per_env_step": round(1e6 * st["cpu_s"] / st["moves"], 1),
            "success_rate": st["success"] / episodes, "mean_moves": st["moves"] / episodes,
            "first_move_pose_difference_max": float(
                np.abs(np.array(first_pose[tol]) - reference).max())}
        envs[tol].close()
    return out


def _per_call_us(fn: Any, calls: int = 2000, repeats: int = 5) -> float:
    """The fastest of ``repeats`` runs of ``calls`` calls (the least disturbed by the
    machine's other work), per call."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / calls


def call_costs() -> dict[str, Any]:
    """The solver's Jacobian and residual at one contact state, with parts taken away."""
    env = BoltPostureEnv(action_type="tree", plant="inprocess")
    obs, _ = env.reset(seed=1003)
    model = env.plant.bolt  # type: ignore[attr-defined]
    for _ in range(5):  # into contact with the wall
        obs, *_ = env.step(control("geometric", obs, env.layout))
        if model.outputs().wall_force_n > 0.0:
            break
    mbs, solver, settings, handles = model._mbs, model._solver, model._settings, model._handles
    out: dict[str, Any] = {"wall_force_n": model.outputs().wall_force_n}

    def measure(label: str) -> None:
        out[label] = {
            "jacobian": round(_per_call_us(lambda: solver.ComputeNewtonJacobian(mbs, settings)), 2),
            "residual": round(_per_call_us(lambda: solver.ComputeNewtonResidual(mbs, settings)), 2)}

    measure("shipped")
    zeros, zero_force = np.zeros((6, 6)), [0.0] * 6
    mbs.SetObjectParameter(handles.contact, "jacobianUserFunction",
                           lambda mbs, t, item, q, q_t, f, f_t: zeros)
    mbs.SetObjectParameter(handles.contact, "forceUserFunction",
                           lambda mbs, t, item, q, q_t: zero_force)
    measure("contact_functions_returning_zeros")
    for name in ("jacobianUserFunction", "forceUserFunction"):
        mbs.SetObjectParameter(handles.contact, name, 0)
    measure("no_contact_functions")
    mbs.SetObjectParameter(handles.socket, "activeConnector", False)
    measure("no_contact_functions_no_socket")
    env.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--tolerances", type=float, nargs="+", default=[1e-5, 1e-6, 1e-4, 1e-3],
                        help="Newton relative tolerances to compare (the first: the reference)")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    workloads = ("rule", "random")
    result: dict[str, Any] = {
        "workloads": {w: iteration_profile(w, args.episodes) for w in workloads},
        "call_costs_us": call_costs(),
        "relative_tolerance": {w: tolerance_effect(w, args.episodes, tuple(args.tolerances))
                               for w in workloads},
        "shipped_relative_tolerance": 1e-5,
        "command": f"python bench/solver_cost.py --episodes {args.episodes} --tolerances "
                   + " ".join(f"{t:g}" for t in args.tolerances)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'workload':9} {'steps':>6} {'contact':>8} {'Newton free':>12} {'in contact':>11}"
          "  Exudyn timers (us per solver step)")
    for name, w in result["workloads"].items():
        n, t = w["newton_per_step"], w["timers_us_per_step"]
        print(f"{name:9} {n['solver_steps']:6d} {n['share_in_contact']:8.0%} {n['free']:12.2f} "
              f"{n['contact']:11.2f}  " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()
                                                   if v >= 0.5))
    print(f"\none Newton iteration's calls at a contact state "
          f"({result['call_costs_us']['wall_force_n']:.1f} N on the wall), us per call:")
    for label, c in result["call_costs_us"].items():
        if isinstance(c, dict):
            print(f"  {label:34} Jacobian {c['jacobian']:6.1f}  residual {c['residual']:6.1f}")
    print(f"\n{'workload':9} {'rel. tol':>8} {'Newton':>7} {'in contact':>11} {'CPU us/step':>12} "
          f"{'success':>8} {'moves':>6} {'1st-move pose diff':>19}")
    for name, by_tol in result["relative_tolerance"].items():
        for tol, r in by_tol.items():
            n = r["newton_per_step"]
            print(f"{name:9} {tol:>8} {n['all']:7.2f} {n['contact']:11.2f} "
                  f"{r['cpu_us_per_env_step']:12.0f} {r['success_rate']:8.0%} "
                  f"{r['mean_moves']:6.2f} {r['first_move_pose_difference_max']:19.2g}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
