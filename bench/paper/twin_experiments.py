"""Paper experiments 1 and 2 on the twin (Figs 12-16).

    .venv/bin/python bench/paper/twin_experiments.py tree    [--steps 50000] [--seeds 0 1 2]
    .venv/bin/python bench/paper/twin_experiments.py rewards [--steps 50000] [--seeds 0 1 2]
                                                             [--scenarios default m8_fine ...]

* ``tree``: the probabilistic tree on/off, all else equal: the paper's MAPPO
  (``mappo_paper``: tree actions + the prior network + adaptive reward) with the
  contact-aware meaning of ``M`` (approach the wall, pivot) and with the earlier lever-only
  meaning (``rotation_model: lever``), vs ``ppo_adaptive`` (the six flat primitives, same
  contact-aware model, adaptive reward), on the default scenario; the model-driven
  ``mappo`` for reference. Curves: held-out posture loss and episode length vs env steps.
* ``rewards``: the paper's MAPPO with the adaptive, hierarchical, sparse and linear reward,
  in ``--scenarios`` (default: default, m8_fine, m20_friction_noisy). Curves: held-out posture loss
  and the accumulated (training) reward per episode.

The held-out loss is the clearance-normalised posture loss of the mean final errors,
``hypot(tilt / max_tilt, offset / radial_clearance)``, so all reward variants are judged
on the same scale (their returns are not comparable). Every finished (variant, seed) is
stored at once in ``bench/results/paper_<experiment>.json`` (a rerun skips it) and a plot
is written beside it. Same budget and seeds for every variant.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "bench" / "results"
RUNS = ROOT / "runs" / "bench-paper"
REWARD_SCENARIOS = ("default", "m8_fine", "m20_friction_noisy")
REWARDS = ("adaptive", "hierarchical", "sparse", "linear")


def variants(experiment: str, scenarios: tuple[str, ...] = REWARD_SCENARIOS
             ) -> list[tuple[str, str, str]]:
    """(label, algorithm, scenario stem) triples of an experiment; ``default-lever`` is the
    default scenario with lever-only rotations (written to the runs folder)."""
    if experiment == "tree":
        return [("tree, contact M (mappo_paper)", "mappo_paper", "default"),
                ("tree, lever M (mappo_paper)", "mappo_paper", "default-lever"),
                ("no tree (ppo_adaptive)", "ppo_adaptive", "default"),
                ("model-driven (mappo)", "mappo", "default")]
    return [(f"{reward} / {scn}", f"mappo_paper_{reward}", scn)
            for scn in scenarios for reward in REWARDS]


def register_reward_variants() -> None:
    """``mappo_paper_<reward>``: the paper's MAPPO with another reward (all else equal)."""
    from agent import mappo

    for reward in REWARDS:
        mappo.ALGORITHMS.setdefault(f"mappo_paper_{reward}", dataclasses.replace(
            mappo.ALGORITHMS["mappo_paper"], name=f"mappo_paper_{reward}", reward=reward))


def scenario_path(stem: str) -> Path:
    if stem != "default-lever":
        return ROOT / "scenarios" / f"{stem}.yaml"
    path = RUNS / "default-lever.yaml"  # the default joint, every other field as shipped
    RUNS.mkdir(parents=True, exist_ok=True)
    path.write_text("name: default-lever\nepisode:\n  rotation_model: lever\n")
    return path


def run(label: str, algo: str, scenario: str, seed: int, args: argparse.Namespace
        ) -> dict[str, Any]:
    from agent.train import train
    from twin.scenario import load_scenario

    path = scenario_path(scenario)
    geo = load_scenario(path).geometry()
    # The budget is in the folder name so runs of another budget never collide; a run
    # interrupted mid-way resumes from its checkpoint instead of starting over.
    run_dir = RUNS / f"{algo}-{scenario}-s{seed}-{args.steps // 1000}k"
    result = train(path, algo, args.steps, seed=seed, num_envs=args.envs, plant=args.plant,
                   run_dir=run_dir, eval_every=args.eval_every,
                   eval_episodes=args.eval_episodes, progress=False,
                   resume=(run_dir / "checkpoint.pt").exists())
    evals = [{"step": int(e["global_step"]),
              "loss": math.hypot(e["eval/final_tilt_deg"] / geo.max_tilt_deg,
                                 e["eval/final_offset_mm"] / geo.radial_clearance_mm),
              "success_rate": float(e["eval/success_rate"]),
              "episode_length": float(e["eval/mean_steps"])} for e in result.evals]
    train_curve = [{"step": int(m["global_step"]),
                    "ep_return": float(m.get("rollout/ep_return_mean", math.nan)),
                    "ep_length": float(m.get("rollout/ep_length_mean", math.nan))}
                   for m in result.metrics]
    return {"label": label, "algo": algo, "scenario": scenario, "seed": seed,
            "eval": evals, "train": train_curve, "wall_s": result.wall_s}


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for label in dict.fromkeys(r["label"] for r in runs):
        rs = [r for r in runs if r["label"] == label]
        finals = [r["eval"][-1] for r in rs if r["eval"]]
        out[label] = {"seeds": [r["seed"] for r in rs],
                      "final_loss_mean": float(np.mean([f["loss"] for f in finals])),
                      "final_loss_std": float(np.std([f["loss"] for f in finals], ddof=1))
                      if len(finals) > 1 else 0.0,
                      "final_success_mean": float(np.mean([f["success_rate"] for f in finals])),
                      "final_episode_length_mean": float(np.mean([f["episode_length"]
                                                                  for f in finals]))}
    return out


def _band(ax: Any, curves: list[list[tuple[int, float]]], **kw: Any) -> None:
    """Mean over seeds as a line, their min..max as a shaded band."""
    n = min(len(c) for c in curves)
    if n == 0:
        return
    steps = np.array([p[0] for p in curves[0][:n]])
    values = np.array([[p[1] for p in c[:n]] for c in curves])
    ax.plot(steps, values.mean(axis=0), **kw)
    ax.fill_between(steps, values.min(axis=0), values.max(axis=0), color=kw["color"],
                    alpha=0.15, lw=0)


def plot(runs: list[dict[str, Any]], experiment: str, path: Path) -> None:
    """One column per scenario: held-out loss (top) and, below, the held-out episode
    length (tree) or the training return per episode (rewards); mean and range of seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def column(r: dict[str, Any]) -> str:  # the tree variants share one column
        return "default" if experiment == "tree" else r["scenario"]

    scenarios = list(dict.fromkeys(column(r) for r in runs))
    fig, axes = plt.subplots(2, len(scenarios), figsize=(4.2 * len(scenarios) + 1, 6.5),
                             squeeze=False, sharex=True)
    for col, scenario in enumerate(scenarios):
        labels = list(dict.fromkeys(r["label"] for r in runs if column(r) == scenario))
        for k, label in enumerate(labels):
            rs = [r for r in runs if r["label"] == label]
            kw = {"color": f"C{k % 10}", "label": f"{label.split(' / ')[0]} ({len(rs)} seeds)"}
            _band(axes[0, col], [[(e["step"], e["loss"]) for e in r["eval"]] for r in rs], **kw)
            lower = ([[(e["step"], e["episode_length"]) for e in r["eval"]] for r in rs]
                     if experiment == "tree" else
                     [[(t["step"], t["ep_return"]) for t in r["train"]] for r in rs])
            _band(axes[1, col], lower, **kw)
        axes[0, col].set(title=scenario, ylabel="held-out posture loss" if col == 0 else None)
        axes[1, col].set(xlabel="env steps", ylabel=None if col else (
            "held-out episode length" if experiment == "tree"
            else "training return per episode (own reward)"))
        axes[0, col].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _command(args: argparse.Namespace) -> str:
    extra = f" --scenarios {' '.join(args.scenarios)}" if args.experiment == "rewards" else ""
    return (f"python bench/paper/twin_experiments.py {args.experiment} --steps {args.steps} "
            f"--eval-episodes {args.eval_episodes}{extra}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("experiment", choices=["tree", "rewards"])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--envs", type=int, default=8)
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--plant", choices=["fmu", "inprocess"], default="fmu")
    parser.add_argument("--scenarios", nargs="+", default=list(REWARD_SCENARIOS),
                        help="rewards: the scenario stems to run")
    args = parser.parse_args()
    torch.set_num_threads(1)
    register_reward_variants()
    out = RESULTS / f"paper_{args.experiment}.json"
    saved = json.loads(out.read_text()) if out.exists() else {}
    if saved.get("steps") not in (None, args.steps):
        raise SystemExit(f"{out} holds runs with another budget; move it away first")
    runs: list[dict[str, Any]] = saved.get("runs", [])
    for label, algo, scenario in variants(args.experiment, tuple(args.scenarios)):
        for seed in args.seeds:
            if any(r["label"] == label and r["seed"] == seed for r in runs):
                continue
            print(f"running {label} seed {seed} ...", flush=True)
            runs.append(run(label, algo, scenario, seed, args))
            result = {"experiment": args.experiment, "steps": args.steps,
                      "eval_episodes": args.eval_episodes, "runs": runs,
                      "summary": summarise(runs),
                      "command": _command(args)}
            out.parent.mkdir(parents=True, exist_ok=True)
            tmp = out.with_suffix(".tmp")
            tmp.write_text(json.dumps(result, indent=2) + "\n")
            tmp.replace(out)
    plot(runs, args.experiment, out.with_suffix(".png"))
    for label, s in summarise(runs).items():
        print(f"{label:32} loss {s['final_loss_mean']:.3f} +/- {s['final_loss_std']:.3f}  "
              f"success {s['final_success_mean']:.2f}  length "
              f"{s['final_episode_length_mean']:.1f}  seeds {s['seeds']}")


if __name__ == "__main__":
    main()
