"""The full ``bolttwin`` command line (the twin's commands from ``twin.cli`` plus train,
evaluate and report), and ``bolttwin train``: train an algorithm of ``agent.mappo``.

    bolttwin train --scenario FILE [FILE ...] --algo NAME [--steps N] [--seed S]
                   [--envs N] [--run-dir DIR] [--resume] [--plant fmu|inprocess]
                   [--history K] [--no-estimate] [--acceptance true_state|measured]
                   [--eval-every N] [--eval-episodes N] [--no-progress]
                   [--allow-outside-tables] [--ray [ADDRESS]] [--envs-per-worker K]

Several scenario files (or a quoted glob such as ``'scenarios/*.yaml'``) train one policy
for all of them: each episode draws one.

``build_parser`` extends ``twin.cli``'s parser (``twin`` never imports ``agent``) and
``main`` is ``twin.cli.main`` with that parser: bad input raises ``ValueError`` (a scenario
problem a ``ScenarioError``), printed as one line with exit status 2. Importing this module
does not import torch (``train`` is imported when the command runs), so the other
sub-commands pay nothing for it.
"""

from __future__ import annotations

import argparse
import glob
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from agent.train import TrainResult

#: Names of ``agent.mappo.ALGORITHMS`` for the help text (``train`` checks the name).
ALGO_NAMES = ("ppo, ppo_tree, ppo_adaptive, mappo_paper, mappo, mappo_noprior, mappo_product, "
              "mappo_noresidual, mappo_residual_only, ppo_shaft")

#: Evaluation rows shown in the summary (evenly spaced, first and last included).
SUMMARY_ROWS = 6


def add_train_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``train`` sub-command to an ``argparse`` sub-parsers object."""
    p = subparsers.add_parser("train", help="train an agent (MAPPO or a baseline) on the twin",
                              description="Train an algorithm of agent.mappo on one or "
                              "several scenario files; resumable, with held-out evaluations.")
    p.add_argument("--scenario", nargs="+", required=True,
                   help="scenario YAML file(s) or a quoted glob: one policy for all")
    p.add_argument("--algo", required=True, help=f"algorithm: {ALGO_NAMES}")
    p.add_argument("--steps", type=int, default=200_000,
                   help="environment steps in total, rounded up to whole rollouts (1024 "
                        "steps with 8 envs; envs x (1024 // envs) otherwise)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--envs", type=int, default=8, help="parallel envs")
    p.add_argument("--run-dir", type=Path, default=None,
                   help="output folder (default runs/<scenario>-<algo>-s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue from run-dir's checkpoint")
    p.add_argument("--plant", choices=["fmu", "inprocess"], default="fmu")
    p.add_argument("--history", type=int, default=None,
                   help="vision frames and moves in the observation (default: the algo's)")
    p.add_argument("--no-estimate", action="store_true",
                   help="leave the station's pose estimate out of the observation")
    p.add_argument("--acceptance", choices=["true_state", "measured"], default=None,
                   help="acceptance rule for every scenario (default: each file's own)")
    p.add_argument("--eval-every", type=int, default=10_000, help="env steps between evals")
    p.add_argument("--eval-episodes", type=int, default=20, help="held-out episodes per eval")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="env workers as Ray actors: a local Ray, or the cluster at ADDRESS")
    p.add_argument("--envs-per-worker", type=int, default=None, metavar="K",
                   help="envs per worker process or Ray actor (default: processes spread "
                        "the envs over the CPUs, e.g. 8 envs on 2 CPUs in 2 workers of 4; "
                        "Ray actors hold one each); the run is the same for any K")
    p.set_defaults(func=cmd_train)
    return p


def cmd_train(args: argparse.Namespace) -> int:
    """Run ``train`` and print the learning-curve summary."""
    from agent.train import TrainingInterrupted, train

    for flag, value, low in (("--steps", args.steps, 1), ("--seed", args.seed, 0),
                             ("--envs", args.envs, 1), ("--eval-every", args.eval_every, 1),
                             ("--eval-episodes", args.eval_episodes, 0),
                             ("--envs-per-worker", args.envs_per_worker, 1),
                             ("--history", args.history, 1)):
        if value is not None and value < low:  # the flag's name, not train()'s argument's
            raise ValueError(f"{flag} = {value}: expected an integer >= {low}")
    try:
        result = train(expand_scenarios(args.scenario), args.algo, args.steps, seed=args.seed,
                       run_dir=args.run_dir, num_envs=args.envs, plant=args.plant,
                       eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                       resume=args.resume, progress=not args.no_progress,
                       history=args.history, estimate=False if args.no_estimate else None,
                       acceptance=args.acceptance, ray_address=args.ray,
                       envs_per_worker=args.envs_per_worker, log=_log_line(args.no_progress))
    except TrainingInterrupted as stop:
        print(f"\ninterrupted; the checkpoint of the last update is kept in {stop.run_dir}: "
              "rerun with --resume to continue" if stop.resumable else
              "\ninterrupted before the first update: nothing was kept to resume; rerun "
              "without --resume", file=sys.stderr)
        return 130
    print("\n".join(summary_lines(result)))
    return 0


def _log_line(plain: bool) -> Callable[[str], None]:
    """Where ``train`` writes its start line and a line per evaluation: stdout (above the
    progress bar if there is one), flushed, so a batch job's log shows how far it got."""
    if plain:
        return lambda line: print(line, flush=True)
    from tqdm import tqdm

    return lambda line: tqdm.write(line, file=sys.stdout)


def expand_scenarios(patterns: Sequence[str]) -> list[Path]:
    """Scenario files from paths and globs, in order, each once; ``ValueError`` naming a
    pattern that matches nothing."""
    out: list[Path] = []
    for pattern in patterns:
        matches = sorted(glob.glob(pattern)) if glob.has_magic(pattern) else [pattern]
        if not matches:
            raise ValueError(f"--scenario {pattern!r}: no file matches; expected scenario "
                             "YAML files or a glob of them")
        out += [Path(m) for m in matches if Path(m) not in out]
    return out


def _pick(rows: Sequence[dict[str, float]], n: int, keep: int | None = None
          ) -> list[dict[str, float]]:
    """About ``n`` rows spread over ``rows``, first and last included, and row ``keep``."""
    if len(rows) <= n:
        return list(rows)
    idx = {round(k * (len(rows) - 1) / (n - 1)) for k in range(n)}
    return [rows[i] for i in sorted(idx | ({keep} if keep is not None else set()))]


def _fmt(value: float, spec: str) -> str:
    return "-" if value is None or math.isnan(value) else format(value, spec)


def summary_lines(result: TrainResult) -> list[str]:
    """Learning-curve summary: held-out success and final errors at a few steps, the
    steps to 90 % / 95 % success, speed and the run folder."""
    lines = [f"{result.algo}, seed {result.seed}: {result.global_step} env steps"
             + ("" if result.finished else f" of {result.total_steps} (unfinished)")]
    if result.evals:
        lines.append(f"  {'step':>9}  {'success':>7}  {'return':>8}  {'steps':>5}  "
                     f"{'tilt deg':>8}  {'offset mm':>9}")
        best = result.best_eval
        keep = None if best is None else next(i for i, e in enumerate(result.evals)
                                              if e is best)
        for e in _pick(result.evals, SUMMARY_ROWS, keep):
            lines.append(f"  {int(e['global_step']):>9}  {e['eval/success_rate']:>7.0%}  "
                         f"{_fmt(e['eval/mean_return'], '8.2f'):>8}  "
                         f"{_fmt(e['eval/mean_steps'], '5.1f'):>5}  "
                         f"{_fmt(e['eval/final_tilt_deg'], '8.3f'):>8}  "
                         f"{_fmt(e['eval/final_offset_mm'], '9.3f'):>9}")
        if int(result.evals[0]["global_step"]) == 0:  # why a run can succeed from the start
            lines.append("  (step 0: the policy before any update; with a model prior, e.g. "
                         "mappo's, it starts at the prior's behaviour)")
        for threshold in (0.9, 0.95):
            step = result.steps_to_success(threshold)
            lines.append(f"  held-out success >= {threshold:.0%}: "
                         + ("not reached" if step is None else f"at step {step}"))
    sps = result.global_step / result.wall_s if result.wall_s > 0 else math.nan
    lines.append(f"  training loop {result.wall_s:.0f} s ({sps:.0f} env steps/s), agent (PPO "
                 f"forward + update) {result.agent_share:.1%} of it, evaluation "
                 f"{result.eval_s:.0f} s")
    best = result.best_eval
    if best is not None:
        lines.append(f"  best evaluation: step {int(best['global_step'])}, "
                     f"{best['eval/success_rate']:.0%} in {best['eval/mean_steps']:.1f} moves "
                     f"(kept as best.pt; its evaluation episodes chose it, so judge it on "
                     f"others: bolttwin evaluate --policy {result.run_dir / 'best.pt'})")
    lines.append(f"  run folder: {result.run_dir}")
    return lines


def add_export_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``export`` sub-command (``agent.export``)."""
    p = subparsers.add_parser(
        "export", help="export a trained run: ONNX actor, policy FMU or closed loop as SSP",
        description="Export the deterministic policy of a training run folder.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR",
                   help="training run folder (its model.pt), or RUN_DIR/best.pt")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--onnx", type=Path, metavar="OUT.onnx", help="the actor as ONNX")
    what.add_argument("--fmu", type=Path, metavar="OUT.fmu",
                      help="a policy FMU (FMI 2.0 CS, plain C; shaft runs without estimate)")
    what.add_argument("--ssp", type=Path, metavar="OUT.ssp",
                      help="the closed loop policy -> servo -> bolt as SSP 1.0")
    p.add_argument("--scenario", default=None,
                   help="--fmu, --ssp: scenario whose joint and station parameters the FMU's "
                        "start values (and the loop) get (default: the run's training "
                        "scenario; required for a run trained on several)")
    p.add_argument("--pose", type=float, nargs=4, default=None,
                   metavar=("THETA_XZ", "THETA_YZ", "S_X", "S_Y"),
                   help="--ssp: initial bolt pose (deg, deg, mm, mm; default: the "
                        "scenario's episode of --seed)")
    p.add_argument("--seed", type=int, default=None,
                   help="--ssp: episode seed of the pose (default 0)")
    p.set_defaults(func=cmd_export)
    return p


def cmd_export(args: argparse.Namespace) -> int:
    """Run ``export`` and print what was written."""
    from agent import export

    target = "--onnx" if args.onnx is not None else "--fmu" if args.fmu is not None else "--ssp"
    applies = {"--scenario": ("--fmu", "--ssp"), "--pose": ("--ssp",), "--seed": ("--ssp",)}
    for flag, targets in applies.items():  # a flag that does nothing is an error, not silence
        if getattr(args, flag[2:]) is not None and target not in targets:
            raise export.ExportError(f"{flag}: applies to {' and '.join(targets)} only, not "
                                     f"to {target}")
    if args.pose is not None and args.seed is not None:
        raise export.ExportError("--pose and --seed: give one (--seed picks the scenario's "
                                 "episode whose initial pose the loop starts from)")
    note, scenario_file = "", args.scenario
    if args.onnx is None and scenario_file is None:  # start values: whose joint, said
        scenario_file, note = export.training_scenario(args.run_dir)
    if args.onnx is not None:
        out = export.export_onnx(args.run_dir, args.onnx)
    elif args.fmu is not None:
        from agent.ssp import load_export_scenario

        scenario = None if scenario_file is None else load_export_scenario(scenario_file)
        out = export.export_fmu(args.run_dir, args.fmu, scenario)
    else:
        from agent.ssp import export_ssp

        out = export_ssp(args.run_dir, args.ssp, scenario_file, args.pose,
                         0 if args.seed is None else args.seed)
    print(f"wrote {out}" + (f"\n{note}" if note else ""))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The full ``bolttwin`` command: the twin's commands plus train / evaluate / report
    (added here, not in ``twin.cli``, because ``twin`` never imports ``agent``)."""
    from twin.cli import build_parser as twin_parser

    return twin_parser(extend=_add_agent_commands)


def _add_agent_commands(sub: Any) -> None:
    from agent.evaluate import add_evaluate_parser
    from agent.report import add_report_parser
    from twin.cli import add_table_flag

    add_table_flag(add_train_parser(sub))
    add_table_flag(add_evaluate_parser(sub))
    add_report_parser(sub)
    add_export_parser(sub)


def main(argv: Sequence[str] | None = None) -> int:
    """``bolttwin``: the twin's one ``main`` with the full parser. A Ctrl-C while the
    modules load (a second or two) ends it as one during a command does."""
    caught: list[int] = []  # a Ctrl-C seen here, whatever an import turned it into

    def on_interrupt(signum: int, frame: object) -> None:
        caught.append(signum)
        raise KeyboardInterrupt

    previous = _on_sigint(on_interrupt)
    try:
        from twin.cli import main as run

        parser = build_parser()
    except (KeyboardInterrupt, ImportError) as err:
        if not (caught or _interrupted(err)):  # a real ImportError: a broken install
            raise
        print("\ninterrupted", file=sys.stderr)
        return 130
    finally:
        _on_sigint(previous)
    return run(argv, parser)


def _on_sigint(handler: Any) -> Any:
    """Install ``handler`` for SIGINT (on the main thread; elsewhere nothing) and return the
    one it replaced. NumPy's C import code turns a KeyboardInterrupt into a plain
    ImportError about a bad install, so the handler also records the interrupt."""
    import signal
    import threading

    if handler is None or threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGINT, handler)


def _interrupted(err: BaseException | None) -> bool:
    """Whether ``err`` is a Ctrl-C, or an error raised while handling one (NumPy turns an
    interrupt during its import into an ImportError about a bad install)."""
    seen = 0
    while err is not None and seen < 20:
        if isinstance(err, KeyboardInterrupt):
            return True
        err, seen = err.__cause__ or err.__context__, seen + 1
    return False


if __name__ == "__main__":
    sys.exit(main())
