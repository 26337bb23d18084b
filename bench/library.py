"""One policy for every joint: MAPPO trained on the whole shipped library, judged on every
shipped scenario and on joints it never saw, against the ``rule`` and ``geometric``
controllers on the same episodes.

    .venv/bin/python bench/library.py [--steps 300000] [--seed 0] [--envs 8]
                                      [--episodes 200] [--plant fmu]
                                      [--weight-moment as_placed|every_pose]
                                      [--plan-within-travel]

Training: ``bolttwin train --scenario 'scenarios/*.yaml' --algo mappo`` (each episode
draws one of the shipped scenarios), resumed from its checkpoint if interrupted, in
``runs/bench-library/mappo-s<seed>-<steps/1000>k[-MODE]``. Evaluation: ``bolttwin
evaluate`` of the trained policy, ``rule`` and ``geometric`` on every shipped scenario and
on the held-out joints of ``scenarios/heldout/`` (never trained on), ``--episodes``
episodes each with seeds 0..N-1 (the same episodes for every policy; disjoint from the
training seeds), resumable.

Writes ``bench/results/library.json``::

    {"scenarios": {NAME: {"mappo_library": {"success_rate", "mean_moves", "jam_rate",
                                            "travel_limited_rate", "episodes"},
                          "rule": {...}, "geometric": {...}}},
     "heldout": {NAME: {...}}, "budget_steps", "seeds", "episodes", "train": {...},
     "weight_moment", "plan_within_travel", "anneal_lr", "command"}

and prints the table. The run folder is named by the seed and budget (and the plant, the
envs and the evaluations where they are not the defaults); a bad option or a run folder
that holds another run is one error line (exit 2) before any training.

A seed other than 0 writes ``bench/results/library_s<seed>.json`` by default.
``--weight-moment MODE`` trains and judges on copies of every scenario with
``station.weight_moment: MODE`` (in ``build/library-MODE/``, named as the originals in the
JSON), in run folders and a default ``--out`` (``bench/results/library_MODE[_s<seed>].json``)
of their own. ``--plan-within-travel`` does the same with ``episode.plan_within_travel:
true`` (alone or beside ``--weight-moment``: ``build/library-every_pose-planned/``,
``library_every_pose_planned[_s<seed>].json``). ``--anneal-lr`` trains MAPPO with its
learning rate falling linearly to 0 over the run (PPO's ``anneal_lr``; run folders and
``--out`` tagged ``anneal``).
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from agent.runfiles import write_text

if TYPE_CHECKING:
    from agent.mappo import AlgoConfig

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "results" / "library.json"
RUNS = ROOT / "runs" / "bench-library"
BUILD = ROOT / "build"  # the scenario copies of --weight-moment / --plan-within-travel
LIBRARY = sorted(glob.glob(str(ROOT / "scenarios" / "*.yaml")))
HELDOUT = sorted(glob.glob(str(ROOT / "scenarios" / "heldout" / "*.yaml")))
POLICIES = ("mappo_library", "rule", "geometric")


def _settings_tag(args: argparse.Namespace) -> str:
    """Seed, budget (``100k``, or the exact steps where they are not whole thousands), and
    plant, envs and evaluations where not the defaults: a run with other settings never
    lands in (and fails to resume) another's folder."""
    budget = f"{args.steps // 1000}k" if args.steps % 1000 == 0 else f"{args.steps}"
    return (f"s{args.seed}-{budget}"
            + ("" if args.plant == "fmu" else f"-{args.plant}")
            + ("" if args.envs == 8 else f"-e{args.envs}")
            + ("" if (args.eval_every, args.eval_episodes) == (50_000, 60)
               else f"-ev{args.eval_every}x{args.eval_episodes}"))


def run_name(args: argparse.Namespace) -> str:
    """The run folder's name: ``mappo-``, the settings, the switches."""
    return f"mappo-{_settings_tag(args)}{args.tag}"


def mappo_config(anneal_lr: bool) -> AlgoConfig:
    """``mappo``, or the same with its learning rate falling linearly to 0 over the run
    (``--anneal-lr``)."""
    from agent.mappo import get_algorithm  # here: the env workers re-import this script

    mappo = get_algorithm("mappo")
    return dataclasses.replace(mappo, ppo=dataclasses.replace(mappo.ppo, anneal_lr=True)
                               ) if anneal_lr else mappo


def train_library(args: argparse.Namespace) -> dict[str, Any]:
    from agent.train import train

    run_dir = RUNS / run_name(args)
    result = train(args.library, mappo_config(args.anneal_lr), args.steps, seed=args.seed,
                   run_dir=run_dir, num_envs=args.envs, plant=args.plant,
                   eval_every=args.eval_every,
                   eval_episodes=args.eval_episodes, progress=not args.no_progress,
                   resume=(run_dir / "checkpoint.pt").exists())
    return {"run_dir": str(run_dir), "env_steps": result.global_step,
            "wall_s": result.wall_s, "env_steps_per_s": result.global_step / result.wall_s,
            "agent_share": result.agent_share,
            "held_out_curve": [(int(e["global_step"]), e["eval/success_rate"],
                                e["eval/mean_steps"]) for e in result.evals]}


def evaluate_on(files: list[str], run_dir: str, out: Path, args: argparse.Namespace
                ) -> pd.DataFrame:
    from agent.evaluate import EvalConfig, evaluate, make_backend

    cfg = EvalConfig([run_dir, "rule", "geometric"], files, args.episodes, out, seed=0,
                     plant=args.plant)
    backend = make_backend(None, None)
    try:
        run = evaluate(cfg, backend, progress=not args.no_progress)
    finally:
        backend.close()
    results = run.results.copy()
    results["policy"] = results["policy"].replace({Path(run_dir).name: "mappo_library"})
    results["scenario"] = results["scenario"].str.removesuffix(args.suffix)
    return results


def table(results: pd.DataFrame) -> dict[str, dict[str, dict[str, float]]]:
    out: dict[str, dict[str, dict[str, float]]] = {}
    for (scenario, policy), g in results.groupby(["scenario", "policy"], sort=False):
        out.setdefault(str(scenario), {})[str(policy)] = {
            "success_rate": float(g["success"].mean()), "mean_moves": float(g["steps"].mean()),
            "jam_rate": float(g["jam"].mean()),
            "travel_limited_rate": float((g["travel_limited_moves"] > 0).mean()),
            "episodes": len(g)}
    return out


def _print(title: str, rows: dict[str, dict[str, dict[str, float]]]) -> None:
    print(f"\n{title}")
    print(f"{'scenario':24} " + " ".join(f"{p:>26}" for p in POLICIES))
    for scenario, by in rows.items():
        cells = [f"{by[p]['success_rate']:7.1%} {by[p]['mean_moves']:5.2f} mv "
                 f"{by[p]['jam_rate']:5.1%} jam" if p in by else f"{'-':>26}" for p in POLICIES]
        print(f"{scenario:24} " + " ".join(f"{c:>26}" for c in cells))


def _seed_suffix(seed: int) -> str:
    """``library.json`` is seed 0's; other seeds write ``library_s<seed>.json``."""
    return f"_s{seed}" if seed else ""


def switched_fields(weight_moment: str | None, planned: bool) -> dict[str, Any]:
    """The scenario fields the switches set (none: the files as shipped)."""
    return {**({"station.weight_moment": weight_moment} if weight_moment else {}),
            **({"episode.plan_within_travel": True} if planned else {})}


def switches_tag(weight_moment: str | None, planned: bool) -> str:
    """``every_pose``, ``planned``, ``every_pose-planned`` or "" (run folders, copies, --out)."""
    return "-".join([*([weight_moment] if weight_moment else []),
                     *(["planned"] if planned else [])])


def copies_of(fields: dict[str, Any], tag: str) -> tuple[list[str], list[str], str]:
    """Copies of the library and the held-out joints with ``fields`` set, in
    ``build/library-TAG/``, and the suffix ``station_copy`` adds to their names."""
    from station import station_copy, value_tags  # bench/station.py: on the path

    folder = BUILD / f"library-{tag}"
    (field, value), *rest = fields.items()
    copy = [str(station_copy(Path(f), field, value, folder, fixed=dict(rest)))
            for f in (*LIBRARY, *HELDOUT)]
    # the copies' pose tables stay where the originals are (by absolute path)
    os.environ["BOLTTWIN_ALLOW_OUTSIDE_TABLES"] = "1"
    suffix = "-" + value_tags(field, value, dict(rest))
    return copy[:len(LIBRARY)], copy[len(LIBRARY):], suffix


def _at_least(low: int) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= {low}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{value}: expected an integer >= {low}")
        return value
    return parse


def _check_out(parser: argparse.ArgumentParser, out: Path) -> None:
    """Refuse an --out that cannot be written before hours of training, not after."""
    folder = out.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:  # a real probe: os.access says yes to root everywhere, /proc included
        if out.is_symlink() or (out.exists() and not out.is_file()):  # a folder, a device
            raise IsADirectoryError(out)
        # the JSON is written beside the file and swapped in: the folder must take a file
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        parser.error(f"--out {out}: expected a writable JSON file path (a file in a folder "
                     "that exists or can be made)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=_at_least(1), default=300_000)
    parser.add_argument("--seed", type=_at_least(0), default=0)
    parser.add_argument("--envs", type=_at_least(1), default=8)
    parser.add_argument("--episodes", type=_at_least(1), default=200)
    parser.add_argument("--eval-every", type=_at_least(1), default=50_000)
    parser.add_argument("--eval-episodes", type=_at_least(0), default=60)
    parser.add_argument("--plant", choices=["fmu", "inprocess"], default="fmu")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--weight-moment", choices=["as_placed", "every_pose"], default=None,
                        help="station.weight_moment of every scenario (default: the files')")
    parser.add_argument("--plan-within-travel", action="store_true",
                        help="episode.plan_within_travel: true in every scenario")
    parser.add_argument("--anneal-lr", action="store_true",
                        help="MAPPO's learning rate falls linearly to 0 over the run")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    out_given = args.out is not None
    if out_given:
        _check_out(parser, args.out)
    fields = switched_fields(args.weight_moment, args.plan_within_travel)
    switches = switches_tag(args.weight_moment, args.plan_within_travel)
    args.library, args.heldout, args.suffix = (copies_of(fields, switches) if fields
                                                else (LIBRARY, HELDOUT, ""))
    variant = "-".join(filter(None, [switches, "anneal" if args.anneal_lr else ""]))
    args.tag = f"-{variant}" if variant else ""
    args.out = args.out or OUT.with_name(
        f"library{'_' + variant.replace('-', '_') if variant else ''}"
        f"{_seed_suffix(args.seed)}.json")
    tag = f"{_settings_tag(args)}-{args.episodes}ep{args.tag}"
    try:
        trained = train_library(args)
        shipped = table(evaluate_on(args.library, trained["run_dir"], RUNS / f"eval-{tag}",
                                    args))
        heldout = table(evaluate_on(args.heldout, trained["run_dir"],
                                    RUNS / f"heldout-{tag}", args))
    except ValueError as err:  # a run or evaluation folder of other settings or scenarios
        print(f"error: {err}\n(bench/library.py keeps its runs and evaluations in {RUNS}: "
              "remove the folder named above to start it again)", file=sys.stderr)
        return 2
    result = {"scenarios": shipped, "heldout": heldout, "budget_steps": args.steps,
              "seeds": [args.seed], "episodes": args.episodes, "train": trained,
              "weight_moment": args.weight_moment,
              "plan_within_travel": args.plan_within_travel, "anneal_lr": args.anneal_lr,
              "command": f"python bench/library.py --steps {args.steps} --seed {args.seed} "
                         f"--envs {args.envs} --episodes {args.episodes} --plant {args.plant}"
                         f" --eval-every {args.eval_every} --eval-episodes {args.eval_episodes}"
                         + (f" --weight-moment {args.weight_moment}" if args.weight_moment
                            else "")
                         + (" --plan-within-travel" if args.plan_within_travel else "")
                         + (" --anneal-lr" if args.anneal_lr else "")
                         + (f" --out {args.out}" if out_given else "")}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text(args.out, json.dumps(result, indent=2) + "\n")
    _print("shipped scenarios (trained on): success, mean moves, jams", shipped)
    _print("held-out joints (never trained on)", heldout)
    print(f"\ntraining: {trained['env_steps']} env steps in {trained['wall_s']:.0f} s "
          f"({trained['env_steps_per_s']:.0f} env steps/s), agent share "
          f"{trained['agent_share']:.1%}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
