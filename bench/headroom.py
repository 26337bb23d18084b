"""How much room the geometric controller leaves, and why PPO's residual does not find it
(default joint, vision noise on, true-state acceptance).

    .venv/bin/python bench/headroom.py [--episodes 1000] [--ppo-steps 20000]
                                       [--ppo-episodes 400] [--seeds 0] [--variants ...]
                                       [--no-ppo] [--out bench/results/headroom.json]

Every figure is played on tuning episodes (seeds ``TUNING_SEED_BASE + j``), disjoint from
the training seeds and from the held-out episodes that judge the learners
(``agent.train.EVAL_SEED_BASE``), so nothing here tunes on the evaluation set.

1. **Controller variants, paired**: the geometric controller as shipped (acting on the
   station's estimate; with the share of each move sequence it plays), the same fed the
   *true* pose (an oracle no station has: what perfect sensing would give), and the
   controller with its rotations shortened by a factor (``--gains``; the asymmetry it
   exploits: going past upright tips the bolt about the short top lever). Each variant
   plays the same episodes; the paired difference of moves against the shipped controller
   comes with its standard error.
2. **What a critic can know**: the moves still to go, regressed (an MLP the size of PPO's
   critic, 64-64 tanh) on what the policy observes, and on that plus the true state (pose,
   socket deflection, wall force), from the controller's episodes with a residual policy's
   exploration noise. R^2 on held-back steps: the share of the return's spread that any
   value function, privileged or not, could take out of PPO's advantages. From the same
   steps, the joint model's error on each rotation (true tilt after it minus the tilt the
   model predicts from the estimate) regressed the same way: how much of it a learned
   correction of the model could remove, from what the station sees or given the true
   state.
3. **PPO variants** (``--no-ppo`` skips them): the model-driven MAPPO as shipped and with
   the levers a residual policy offers: less exploration noise, a cost of one per move
   (the return is then minus the moves), four times the batch. Each trains ``--ppo-steps``
   (2 envs, in-process plant) per seed of ``--seeds`` and its deterministic policy plays
   ``--ppo-episodes`` of the tuning episodes, paired with the shipped controller (over
   several seeds: each episode's moves averaged over the seeds, then paired).

Writes ``bench/results/headroom.json`` and prints tables; finished PPO runs in
``runs/bench-headroom/`` are read back, not retrained.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shlex
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "results" / "headroom.json"
RUNS = ROOT / "runs" / "bench-headroom"
SCENARIO = ROOT / "scenarios" / "default.yaml"
#: Tuning episodes: below agent.train.EVAL_SEED_BASE (10 000) and far below the training
#: seeds ([2**62, 2**63)).
TUNING_SEED_BASE = 7000
#: Exploration noise of the residual policy (std, share of full scale) for the critic data.
EXPLORATION_STD = 0.05
#: Fewer steps than this of critic data and the MLP overfits (R^2 can go negative).
MIN_CRITIC_STEPS = 2000
#: PPO variants: name -> changes to ``mappo`` (AlgoConfig fields; "ppo": PPOConfig fields).
PPO_VARIANTS: dict[str, dict[str, Any]] = {
    "mappo": {},
    "std_0.05": {"ppo": {"init_log_std": -3.0}},
    "move_cost_1": {"move_cost": 1.0, "ppo": {"init_log_std": -3.0}},
    "batch_x4": {"move_cost": 1.0, "ppo": {"init_log_std": -3.0, "num_steps": 512,
                                            "minibatch_size": 512, "lr": 1e-4}},
}

Act = Callable[[np.ndarray, dict[str, Any]], dict[str, Any]]


def _env() -> Any:
    from twin.env import make_env

    return make_env(str(SCENARIO), plant="inprocess")


def play(env: Any, act: Act, episodes: int, paths: Counter[str] | None = None
         ) -> tuple[np.ndarray, np.ndarray]:
    """Moves and success per tuning episode of the deterministic ``act(obs, info)``;
    ``paths`` counts the episodes' move sequences (R: rotate both, T: translate both, the
    other two tree paths by number)."""
    from twin.actions import ROTATE, TRANSLATE

    letter = {ROTATE: "R", TRANSLATE: "T"}
    moves, success = np.zeros(episodes), np.zeros(episodes, dtype=bool)
    for j in range(episodes):
        obs, info = env.reset(seed=TUNING_SEED_BASE + j)
        done, sequence = False, ""
        while not done:
            action = act(obs, info)
            sequence += letter.get(int(action["path"]), str(int(action["path"])))
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        moves[j], success[j] = len(sequence), bool(info["success"])
        if paths is not None:
            paths[sequence] += 1
    return moves, success


def controller(env: Any, gain: float = 1.0, oracle: bool = False) -> Act:
    """The geometric controller on the estimate (or the true pose), rotations x ``gain``."""
    from twin.actions import ROTATE
    from twin.controllers import geometric_action

    layout = env.unwrapped.layout

    def act(obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        context = layout.context(obs)
        pose = tuple(info["pose"]) if oracle else layout.best_estimate(obs, context)
        action = geometric_action(pose, context)
        if action["path"] == ROTATE:
            action["magnitude"] = (action["magnitude"] * gain).astype(np.float32)
        return action

    return act


def paired(moves: np.ndarray, success: np.ndarray, base: np.ndarray) -> dict[str, float]:
    diff = moves - base[: len(moves)]
    return {"mean_moves": float(moves.mean()), "success_rate": float(success.mean()),
            "moves_minus_geometric": float(diff.mean()),
            "paired_se": float(diff.std(ddof=1) / math.sqrt(len(diff)))}


# --------------------------------------------------------------------------- critic
def critic_data(env: Any, episodes: int, seed: int = 0
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Observations, true-state features and moves to go per step of the controller with
    exploration noise on its magnitudes (episodes after the tuning ones), and per rotation
    the joint model's error: [step index, shaft move (2), true tilt after minus the tilt
    the model predicts from the estimate (2)]."""
    from twin.actions import ROTATE, shaft_move
    from twin.controllers import geometric_action

    rng = np.random.default_rng(seed)
    layout = env.unwrapped.layout
    obs_rows, state_rows, to_go, rotations = [], [], [], []
    for j in range(episodes):
        obs, info = env.reset(seed=TUNING_SEED_BASE + 100_000 + j)
        context = layout.context(obs)
        scale = np.array([context.max_tilt_deg] * 2 + [context.clearance_mm] * 2)
        start, done = len(obs_rows), False
        kin = context.kinematics()
        while not done:
            estimate = layout.best_estimate(obs, context)
            action = geometric_action(estimate, context)
            noise = rng.normal(0.0, EXPLORATION_STD, 2)
            action["magnitude"] = np.clip(action["magnitude"] + noise, -1, 1).astype(np.float32)
            move = shaft_move(action, "tree", estimate, context)
            predicted = kin.predict(estimate, (float(move[0]), float(move[1]))).pose
            pose = np.asarray(info["pose"], dtype=float)
            deflection = (np.asarray(info["shaft_mm"]) - pose[2:]) / context.clearance_mm
            obs_rows.append(np.asarray(obs, dtype=float))
            state_rows.append(np.concatenate([pose / scale, deflection,
                                              [info["wall_force_n"] / 60.0]]))
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            if action["path"] == ROTATE:
                error = np.asarray(info["pose"][:2]) - np.asarray(predicted[:2])
                rotations.append([len(obs_rows) - 1, *move, *error])
        n = len(obs_rows) - start
        to_go += list(range(n, 0, -1))
    return (np.array(obs_rows), np.array(state_rows), np.array(to_go, dtype=float),
            np.array(rotations))


def r2(features: np.ndarray, target: np.ndarray, seed: int = 0, iters: int = 3000) -> float:
    """R^2 on a held-back fifth of an MLP (64-64 tanh, PPO's critic) fit to ``target``
    ([N], or [N, k]: the mean of the k outputs' R^2)."""
    import torch

    x = (features - features.mean(0)) / (features.std(0) + 1e-6)
    order = np.random.default_rng(seed).permutation(len(x))
    train, test = order[: int(0.8 * len(x))], order[int(0.8 * len(x)):]
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 64), torch.nn.Tanh(),
                              torch.nn.Linear(64, 64), torch.nn.Tanh(),
                              torch.nn.Linear(64, 1 if target.ndim == 1 else target.shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    xt = torch.tensor(x, dtype=torch.float32)
    yt = torch.tensor(target, dtype=torch.float32)
    rng = np.random.default_rng(seed)
    for _ in range(iters):
        batch = torch.as_tensor(rng.choice(train, 256))
        out = net(xt[batch])
        loss = (((out.squeeze(-1) if target.ndim == 1 else out) - yt[batch]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        pred = net(xt[test]).numpy()
    if target.ndim == 1:
        pred = pred[:, 0]
    return float(np.mean(1.0 - np.mean((pred - target[test]) ** 2, axis=0)
                         / np.var(target[test], axis=0)))


# --------------------------------------------------------------------------- PPO
def ppo_variant(name: str, changes: dict[str, Any], steps: int, seed: int
                ) -> tuple[Path, str]:
    """Train (or read back) ``mappo`` with ``changes``; returns its run folder and algo."""
    from agent import mappo
    from agent.train import train

    base = mappo.ALGORITHMS["mappo"]
    changes = dict(changes)
    ppo = dataclasses.replace(base.ppo, **changes.pop("ppo", {}))
    algo = f"headroom_{name}"
    mappo.ALGORITHMS.setdefault(algo, dataclasses.replace(base, name=algo, ppo=ppo, **changes))
    run_dir = RUNS / f"{name}-{steps}-s{seed}"
    if not (run_dir / "model.pt").exists() or (run_dir / "checkpoint.pt").exists():
        train(SCENARIO, algo, steps, seed=seed, run_dir=run_dir, num_envs=2, plant="inprocess",
              eval_every=steps, eval_episodes=1, progress=False,
              resume=(run_dir / "checkpoint.pt").exists())
    return run_dir, algo


def training_diagnostics(run_dir: Path) -> dict[str, float]:
    """Critic's explained variance and the stochastic policy's episode length in training."""
    import pandas as pd

    m = pd.read_csv(run_dir / "metrics.csv")
    return {"explained_variance": float(m["losses/explained_variance"].mean()),
            "train_episode_moves": float(m["rollout/ep_length_mean"].mean())}


def ppo_act(run_dir: Path) -> Act:
    from agent.trained import load_trained

    agent, _ = load_trained(run_dir)
    return lambda obs, info: agent.act(obs, deterministic=True)


def ppo_result(env: Any, name: str, args: argparse.Namespace, base: np.ndarray
               ) -> dict[str, Any]:
    """One PPO variant over ``args.seeds``: per seed and over the seeds (moves averaged over
    the seeds per episode, then paired with the controller's)."""
    per_seed, moves, success = {}, [], []
    for seed in args.seeds:
        run_dir, _ = ppo_variant(name, PPO_VARIANTS[name], args.ppo_steps, seed)
        m, ok = play(env, ppo_act(run_dir), args.ppo_episodes)
        per_seed[seed] = {**paired(m, ok, base), **training_diagnostics(run_dir)}
        moves.append(m)
        success.append(ok)
        r = per_seed[seed]
        print(f"PPO {name:12s} seed {seed} {r['success_rate']:7.1%} {r['mean_moves']:6.2f} "
              f"{r['moves_minus_geometric']:+7.2f} +/- {r['paired_se']:.2f}  critic EV "
              f"{r['explained_variance']:.2f}, training episodes "
              f"{r['train_episode_moves']:.2f} moves", flush=True)
    overall = paired(np.mean(moves, axis=0), np.mean(success, axis=0), base)
    keys = ("explained_variance", "train_episode_moves")
    result = {**overall, **{k: float(np.mean([r[k] for r in per_seed.values()])) for k in keys},
              "changes": PPO_VARIANTS[name], "per_seed": per_seed}
    if len(args.seeds) > 1:
        print(f"PPO {name:12s} {len(args.seeds)} seeds {overall['mean_moves']:6.2f} "
              f"{overall['moves_minus_geometric']:+7.2f} +/- {overall['paired_se']:.2f}")
    return result


# --------------------------------------------------------------------------- main
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=1000,
                        help="tuning episodes per controller variant")
    parser.add_argument("--gains", type=float, nargs="+", default=[0.9, 0.8],
                        help="factors the controller's rotations are shortened by")
    parser.add_argument("--critic-episodes", type=int, default=1500,
                        help="episodes of data for the critic's R^2 (a few hundred at least)")
    parser.add_argument("--ppo-steps", type=int, default=20_000,
                        help="env steps each PPO variant trains per seed")
    parser.add_argument("--ppo-episodes", type=int, default=400,
                        help="tuning episodes each trained variant plays (<= --episodes)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0],
                        help="training seeds of each PPO variant")
    parser.add_argument("--variants", nargs="+", choices=list(PPO_VARIANTS),
                        default=list(PPO_VARIANTS), help="PPO variants to train")
    parser.add_argument("--no-ppo", action="store_true", help="skip the PPO variants")
    parser.add_argument("--out", type=Path, default=OUT,
                        help="result file (default: the committed bench/results/headroom.json)")
    args = parser.parse_args()
    if not args.no_ppo and not 0 < args.ppo_episodes <= args.episodes:
        parser.error(f"--ppo-episodes = {args.ppo_episodes}: expected 1..--episodes "
                     f"({args.episodes}): the variants are paired with the controller")
    env = _env()
    sequences: Counter[str] = Counter()
    base, base_ok = play(env, controller(env), args.episodes, sequences)
    variants = {"geometric": paired(base, base_ok, base)}
    variants["geometric_true_pose"] = paired(*play(env, controller(env, oracle=True),
                                                   args.episodes), base)
    for gain in args.gains:
        variants[f"geometric_gain_{gain:g}"] = paired(*play(env, controller(env, gain),
                                                            args.episodes), base)
    print(f"{'controller (tuning episodes)':34s} {'success':>8s} {'moves':>6s} "
          f"{'vs geometric':>14s}")
    for name, v in variants.items():
        print(f"{name:34s} {v['success_rate']:8.1%} {v['mean_moves']:6.2f} "
              f"{v['moves_minus_geometric']:+7.2f} +/- {v['paired_se']:.2f}")
    common = {seq: n / args.episodes for seq, n in sequences.most_common(6)}
    print("the controller's move sequences: " + ", ".join(f"{seq} {share:.0%}"
                                                         for seq, share in common.items()))

    obs, state, to_go, rotations = critic_data(env, args.critic_episodes)
    critic = {"steps": len(to_go), "r2_observation": r2(obs, to_go),
              "r2_observation_and_true_state": r2(np.hstack([obs, state]), to_go)}
    print(f"moves to go, R^2 of a critic: observation {critic['r2_observation']:.2f}, "
          f"+ true state {critic['r2_observation_and_true_state']:.2f} "
          f"({critic['steps']} steps)")
    at, moves, error = rotations[:, 0].astype(int), rotations[:, 1:3], rotations[:, 3:5]
    seen = np.hstack([obs[at], moves])
    model_error = {"rotations": len(at), "error_sd_deg": error.std(axis=0).tolist(),
                   "r2_observation": r2(seen, error),
                   "r2_observation_and_true_state": r2(np.hstack([seen, state[at]]), error)}
    critic["rotation_model_error"] = model_error
    print(f"the joint model's rotation error (sd {np.mean(model_error['error_sd_deg']):.2f} "
          f"deg, {len(at)} rotations), R^2 of a learned correction: observation and move "
          f"{model_error['r2_observation']:.2f}, + true state "
          f"{model_error['r2_observation_and_true_state']:.2f}")
    if critic["steps"] < MIN_CRITIC_STEPS:
        print(f"  (only {critic['steps']} steps: the fit overfits below about "
              f"{MIN_CRITIC_STEPS}; R^2 < 0 then means too little data, not a finding)")

    ppo: dict[str, Any] = {}
    if not args.no_ppo:
        for name in args.variants:
            ppo[name] = ppo_result(env, name, args, base)
    out = {"episodes": args.episodes, "tuning_seed_base": TUNING_SEED_BASE,
           "controllers": variants, "geometric_sequences": common, "critic": critic, "ppo": ppo,
           "ppo_steps": args.ppo_steps, "ppo_episodes": args.ppo_episodes,
           "seeds": args.seeds, "command": shlex.join(["python", *sys.argv])}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
