"""Does keeping the best evaluation's policy undo the late drift? MAPPO trained long on the
default joint; its final ``model.pt`` and its ``best.pt`` judged on episodes that chose
neither, against the geometric controller on the same episodes.

    .venv/bin/python bench/best_policy.py [--steps 60000] [--seeds 0 1 2] [--eval-every 5000]
                                          [--eval-episodes 60] [--episodes 200]
                                          [--out bench/results/best_policy.json]

Training: ``bolttwin train --algo mappo`` (8 envs, FMU plant), its periodic evaluation on
``--eval-episodes`` episodes (seeds ``EVAL_SEED_BASE + j``) every ``--eval-every`` steps:
they pick ``best.pt`` (``agent.train.is_best``). Judging: ``bolttwin evaluate`` of
``model.pt``, ``best.pt`` and ``geometric`` on ``--episodes`` episodes with seeds 0..N-1
(disjoint from the training and the selection episodes), true-state acceptance. Runs and
evaluations live in ``runs/bench-best-policy/``, one folder per setting, and resume.

Writes ``--out``: ``{"seeds": {SEED: {"best_step", "best_selection": {"success_rate",
"mean_moves"}, "final": {...}, "best": {...}, "geometric": {...}}}, "mean": {"final",
"best", "geometric"}, "paired_moves": {"best_minus_final", "best_minus_geometric"}`` (mean
over seeds and the standard error of the per-episode differences, all seeds pooled),
``"settings", "command"}``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from agent.runfiles import write_text

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "results" / "best_policy.json"
RUNS = ROOT / "runs" / "bench-best-policy"
SCENARIO = ROOT / "scenarios" / "default.yaml"


def rates(g: pd.DataFrame) -> dict[str, float]:
    return {"success_rate": float(g["success"].mean()), "mean_moves": float(g["steps"].mean())}


def paired(results: pd.DataFrame, a: str, b: str) -> dict[str, float]:
    """Mean and standard error of ``a``'s moves minus ``b``'s on the same episodes."""
    wide = results.pivot_table(index=["seed_run", "episode"], columns="role", values="steps")
    diff = (wide[a] - wide[b]).to_numpy(float)
    return {"mean": float(diff.mean()), "se": float(diff.std(ddof=1) / np.sqrt(len(diff)))}


def run_seed(seed: int, args: argparse.Namespace) -> tuple[dict[str, Any], pd.DataFrame]:
    from agent.evaluate import EvalConfig, evaluate, make_backend, policy_keys
    from agent.train import train

    # every setting that makes it another run is in the folder's name (a resume must match)
    tag = f"s{seed}-{args.steps}st-every{args.eval_every}x{args.eval_episodes}"
    run_dir = RUNS / f"mappo-{tag}"
    result = train(SCENARIO, "mappo", args.steps, seed=seed, run_dir=run_dir, num_envs=8,
                   eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                   progress=not args.no_progress, resume=(run_dir / "checkpoint.pt").exists())
    best = result.best_eval
    assert best is not None  # evaluations ran: --eval-episodes >= 1
    roles = {str(run_dir): "final", str(run_dir / "best.pt"): "best", "geometric": "geometric"}
    cfg = EvalConfig(list(roles), [str(SCENARIO)], args.episodes,
                     RUNS / f"eval-{tag}-{args.episodes}ep", seed=0)
    backend = make_backend(None, None)
    try:
        results = evaluate(cfg, backend, progress=not args.no_progress).results
    finally:
        backend.close()
    keys = {key: roles[spec] for spec, key in policy_keys(list(roles)).items()}
    results = results.assign(role=results["policy"].map(keys), seed_run=seed)
    entry = {"best_step": int(best["global_step"]),
             "best_selection": {"success_rate": best["eval/success_rate"],
                                "mean_moves": best["eval/mean_steps"]},
             "curve": [[int(e["global_step"]), e["eval/success_rate"], e["eval/mean_steps"]]
                       for e in result.evals],
             **{role: rates(g) for role, g in results.groupby("role")}}
    return entry, results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--eval-every", type=int, default=5000)
    parser.add_argument("--eval-episodes", type=int, default=60)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    for name in ("steps", "eval_every", "eval_episodes", "episodes"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} {getattr(args, name)}: expected >= 1")
    if args.out.is_dir():
        parser.error(f"--out {args.out}: is a folder; expected a .json file to write")
    by_seed, frames = {}, []
    for seed in args.seeds:
        by_seed[str(seed)], results = run_seed(seed, args)
        frames.append(results)
        e = by_seed[str(seed)]
        print(f"seed {seed}: best at step {e['best_step']}; on {args.episodes} test episodes "
              + ", ".join(f"{r} {e[r]['success_rate']:.1%} {e[r]['mean_moves']:.2f} mv"
                          for r in ("final", "best", "geometric")), flush=True)
    pooled = pd.concat(frames, ignore_index=True)
    out = {"seeds": by_seed,
           "mean": {r: {k: statistics.fmean(s[r][k] for s in by_seed.values())
                        for k in ("success_rate", "mean_moves")}
                    for r in ("final", "best", "geometric")},
           "paired_moves": {"best_minus_final": paired(pooled, "best", "final"),
                            "best_minus_geometric": paired(pooled, "best", "geometric")},
           "settings": {k: (os.path.relpath(v, ROOT) if isinstance(v, Path) else v)
                        for k, v in vars(args).items()},
           "command": shlex.join(["python", "bench/best_policy.py", *(
               a for a in (sys.argv[1:] if argv is None else argv) if a != "--no-progress")])}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text(args.out, json.dumps(out, indent=2) + "\n")
    pm = out["paired_moves"]
    print("mean over seeds: " + ", ".join(
        f"{r} {m['success_rate']:.1%} {m['mean_moves']:.2f} mv" for r, m in out["mean"].items())
        + f"; best - final {pm['best_minus_final']['mean']:+.2f} +/- "
          f"{pm['best_minus_final']['se']:.2f} moves, best - geometric "
          f"{pm['best_minus_geometric']['mean']:+.2f} +/- {pm['best_minus_geometric']['se']:.2f}"
        + f"; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
