"""``bolttwin`` command line.

    bolttwin demo [--scenario FILE] [--episodes N] [--seed S] [--plant fmu|inprocess]
    bolttwin check-scenario FILE [FILE ...] [--no-plant-check]
    bolttwin inspect-fmu FMU [--mapping MAPPING.yaml]

User errors (bad scenario, missing FMU) print one line naming the file and the problem
and exit with status 2; no traceback. ``check-scenario`` also checks each scenario's plant
(its FMUs and mapping files, as ``demo`` and ``train`` would, and one reset of the plant
that initialises both FMUs) unless ``--no-plant-check``.
Commands that load scenarios take ``--allow-outside-tables``: a pose table may then lie
outside the scenario's folder tree (it sets ``BOLTTWIN_ALLOW_OUTSIDE_TABLES=1``, which
worker processes inherit).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from twin.bolt_model import BoltModelError
from twin.fmu import FMUError
from twin.mapping import Binding
from twin.scenario import (
    ALLOW_OUTSIDE_TABLES_ENV,
    Scenario,
    ScenarioError,
    default_scenario_path,
    load_scenario,
)


def _fmt_pose(pose: Sequence[float]) -> str:
    t_xz, t_yz, s_x, s_y = pose
    return (f"tilt xz {t_xz:+6.2f} deg, yz {t_yz:+6.2f} deg | offset x {s_x:+6.3f} mm, "
            f"y {s_y:+6.3f} mm")


def cmd_demo(args: argparse.Namespace) -> int:
    """Scripted correction episodes through the co-simulation: the contact-aware geometric
    controller (``--policy geometric``) or the paper's rule (``--policy rule``)."""
    from twin.actions import TREE_ACTIONS
    from twin.controllers import geometric_action, rule_action
    from twin.env import BoltPostureEnv

    for name in ("episodes", "seed"):
        low = 1 if name == "episodes" else 0
        if getattr(args, name) < low:
            raise ValueError(f"demo: --{name} = {getattr(args, name)}: expected an integer "
                             f">= {low}")
    scenario = load_scenario(args.scenario)
    from twin.plant import check_in_process, check_plant

    # errors name the scenario file and field; a mapping may bind a vendor's FMUs
    what = "in-process"
    if args.plant == "fmu":
        servo, bolt = check_plant(scenario, str(args.scenario))
        what = f"{servo.fmu_path.name} + {bolt.fmu_path.name} via FMPy"
    else:
        check_in_process(scenario, str(args.scenario))
    env = BoltPostureEnv(scenario, action_type="tree", plant=args.plant)
    controller = geometric_action if args.policy == "geometric" else rule_action
    print("\n".join([scenario.summary(),
                     *(plant_warnings(servo, bolt) if args.plant == "fmu" else [])]))
    print(f"plant: {args.plant} ({what}), policy: {args.policy}, acceptance: "
          f"{scenario.episode.acceptance}")
    successes = 0
    for episode in range(args.episodes):
        obs, info = env.reset(seed=args.seed + episode)
        print(f"\nepisode {episode} (seed {args.seed + episode})")
        print(f"  initial  {_fmt_pose(info['pose'])}")
        steps, done = 0, False
        while not done:
            action = controller(env.layout.best_estimate(obs), env.layout.context(obs))
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            done = terminated or truncated
            if args.verbose:
                x_leaf, y_leaf = TREE_ACTIONS[action["path"]]
                m = action["magnitude"]
                print(f"  step {steps:2d}  a_x->{x_leaf} {float(m[0]):+.2f}, a_y->{y_leaf} "
                      f"{float(m[1]):+.2f}  shaft ({info['shaft_mm'][0]:+.3f}, "
                      f"{info['shaft_mm'][1]:+.3f}) mm  -> {_fmt_pose(info['pose'])}")
        outcome = "success" if info["success"] else (info["failure"] or "time limit")
        successes += bool(info["success"])
        print(f"  final    {_fmt_pose(info['pose'])}")
        print(f"  {outcome} after {steps} move{'' if steps == 1 else 's'}, "
              f"{info['time_s']:.2f} s simulated, wall force {info['wall_force_n']:.1f} N at "
              "the end")
    env.close()
    print(f"\n{successes}/{args.episodes} episodes corrected within tolerance "
          f"(tilt <= {scenario.episode.tilt_tol_deg} deg, "
          f"offset <= {scenario.episode.offset_tol_mm} mm)")
    return 0


def cmd_check_scenario(args: argparse.Namespace) -> int:
    """Validate scenario files (and their plants) and print their summaries."""
    from twin.plant import check_plant

    status = 0
    for path in args.files:
        notes: list[str] = []
        try:
            scenario = load_scenario(path)
            if not args.no_plant_check:
                notes = plant_warnings(*check_plant(scenario, str(path)))
                _first_reset(scenario)
        except ScenarioError as err:
            print(f"error: {err}", file=sys.stderr)
            status = 2
            continue
        print("\n".join([scenario.summary(), *notes]))
        rng = np.random.default_rng(0)
        poses = np.array([scenario.sample_initial_pose(rng) for _ in range(200)])
        lo, hi = poses.min(axis=0), poses.max(axis=0)
        print(f"  200 sampled poses: tilt xz [{lo[0]:+.2f}, {hi[0]:+.2f}] deg, yz "
              f"[{lo[1]:+.2f}, {hi[1]:+.2f}] deg; offset x [{lo[2]:+.3f}, {hi[2]:+.3f}] mm, "
              f"y [{lo[3]:+.3f}, {hi[3]:+.3f}] mm\n")
    return status


def plant_warnings(servo: Binding, bolt: Binding) -> list[str]:
    """Summary lines for what a plant's mapping leaves the twin unable to tell: a bolt
    mapping without ``wall_force_n`` reads the wall force as 0, so no episode can end as a
    jam (the same FMU mapped in full jammed where this one pushes on)."""
    if "wall_force_n" in bolt.outputs:
        return []
    return [f"  warning: {bolt.source}: no outputs.wall_force_n: the wall force reads 0, so "
            "no episode can end as a jam (map the FMU's wall contact force to detect jams)"]


def _first_reset(scenario: Scenario) -> None:
    """One reset of the scenario's FMU plant, both FMUs initialised from its first seeded
    pose: what opening the FMUs cannot show (a model that raises on initialisation, e.g.
    a compiled contact law older than its sources)."""
    from twin.env import BoltPostureEnv

    env = BoltPostureEnv(scenario)
    try:
        env.reset(seed=0)  # a plant that does not initialise: a ScenarioError naming the file
    finally:
        env.close()


def cmd_inspect_fmu(args: argparse.Namespace) -> int:
    """Print an FMU's interface and, with ``--mapping``, check a role binding against it."""
    from twin.fmu import CoSimFMU
    from twin.mapping import MappingError, check_binding, load_mapping

    with CoSimFMU(args.fmu) as fmu:
        md = fmu.model_description
        print(f"{args.fmu}: {md.modelName}, FMI {fmu.fmi_version} co-simulation, "
              f"model identifier {fmu.model_identifier}, "
              f"get/set state {'yes' if fmu.can_get_and_set_state else 'no'}")
        if md.description:
            print(f"  {md.description}")
        print(f"  {'name':34} {'causality':11} {'type':8} {'start':>12}  description")
        for v in md.modelVariables:
            start = "" if v.start is None else str(v.start)
            print(f"  {v.name:34} {v.causality:11} {v.type:8} {start:>12}  "
                  f"{v.description or ''}")
        if args.mapping is None:
            return 0
        try:
            binding = load_mapping(args.mapping)
            if binding.fmu_path.resolve() != Path(args.fmu).resolve():
                print(f"note: {args.mapping} names {binding.fmu_path}; checking it against "
                      f"{args.fmu}")
            binding = type(binding)(**{**binding.__dict__, "fmu_path": Path(args.fmu)})
            check_binding(binding, fmu)
        except MappingError as err:
            print(f"mapping check FAILED: {err}", file=sys.stderr)
            return 2
    print(f"mapping {args.mapping}: OK as the {binding.role}")
    for section in ("inputs", "outputs", "episode_parameters"):
        for name, m in getattr(binding, section).items():
            print(f"  {section[:-1]:18} {name:22} <-> {m.variable} (scale {m.scale:g})")
    for name, value in binding.parameters.items():
        print(f"  {'parameter':18} {name:22} = {value:g}")
    return 0


def add_table_flag(parser: argparse.ArgumentParser) -> None:
    """``--allow-outside-tables`` on a command that loads scenarios."""
    parser.add_argument("--allow-outside-tables", action="store_true",
                        help="let initial_pose.table name a file outside the scenario's "
                             f"folder tree (same as {ALLOW_OUTSIDE_TABLES_ENV}=1)")


def apply_table_flag(args: argparse.Namespace) -> None:
    """Pass ``--allow-outside-tables`` on through the environment (workers inherit it)."""
    if getattr(args, "allow_outside_tables", False):
        os.environ[ALLOW_OUTSIDE_TABLES_ENV] = "1"


def build_parser(extend: Callable[[Any], None] | None = None) -> argparse.ArgumentParser:
    """The ``bolttwin`` parser with the twin's commands; ``extend(subparsers)`` adds more
    (``agent.cli`` adds train / evaluate / report: ``twin`` never imports ``agent``)."""
    parser = argparse.ArgumentParser(
        prog="bolttwin", description="BoltTwin: co-simulation digital twin of a bolt-tightening "
        "station, and the MAPPO agent that corrects bolt posture")
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="scripted correction episodes through the twin",
                          description="Scripted correction episodes through the twin: the "
                          "geometric controller or the paper's rule, every move with --verbose.")
    demo.add_argument("--scenario", default=str(default_scenario_path()), type=Path)
    demo.add_argument("--episodes", type=int, default=3)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--plant", choices=["fmu", "inprocess"], default="fmu")
    demo.add_argument("--verbose", action="store_true", help="print every move")
    demo.add_argument("--policy", choices=["geometric", "rule"], default="geometric",
                      help="scripted controller (twin.controllers)")
    add_table_flag(demo)
    demo.set_defaults(func=cmd_demo)
    check = sub.add_parser("check-scenario", help="validate scenario files and their plants")
    check.add_argument("files", nargs="+", type=Path)
    check.add_argument("--no-plant-check", action="store_true",
                       help="do not open the scenario's FMUs and mapping files")
    add_table_flag(check)
    check.set_defaults(func=cmd_check_scenario)
    inspect = sub.add_parser("inspect-fmu", help="an FMU's interface and a mapping check")
    inspect.add_argument("fmu", type=Path)
    inspect.add_argument("--mapping", type=Path, default=None)
    inspect.set_defaults(func=cmd_inspect_fmu)
    if extend is not None:
        extend(sub)
    return parser


def main(argv: Sequence[str] | None = None,
         parser: argparse.ArgumentParser | None = None) -> int:
    """Run a command of ``parser`` (default: the twin's); a bad input is one line on stderr
    and exit code 2, never a traceback."""
    args = (parser or build_parser()).parse_args(argv)
    apply_table_flag(args)
    previous = _end_on_sigterm()
    try:
        return int(args.func(args))
    # BoltModelError: the in-process plant's own (e.g. a stale compiled contact law); OSError:
    # a last resort
    except (ScenarioError, FMUError, BoltModelError, ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # commands that keep work say what they kept themselves
        print("\ninterrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _end_on_sigterm() -> Any:
    """SIGTERM (a scheduler's or ``kill``'s stop) ends a command as Ctrl-C does, so that
    its clean-up runs: checkpoints kept, workers closed, FMU extractions removed. Returns
    the handler it replaced (None off the main thread, where signals cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _interrupt)


if __name__ == "__main__":
    sys.exit(main())
