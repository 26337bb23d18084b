"""What the station's hardware is worth: policies on one scenario with one station field set
to several values (the stage's travel, the vision frames averaged per measurement, any
scenario field), the same episodes for every value.

    .venv/bin/python bench/station.py --field episode.shaft_travel_max_mm --values 3 3.5 4 6
        [--scenario scenarios/heldout/m24_coarse_normal.yaml] [--episodes 200]
        [--policy rule geometric [RUN_DIR ...]] [--acceptance scenario|true_state|measured|both]
        [--set SECTION.NAME=VALUE ...] [--out bench/results/station_shaft_travel_max_mm.json]

Each value is a copy of the scenario with ``--field`` set (written to ``build/station/``,
renamed ``NAME-FIELD-VALUE``, a pose table named by its absolute path; ``--set`` fields fixed
in every copy, e.g. ``--set station.weight_moment=every_pose``) played by ``bolttwin
evaluate`` (seeds 0..N-1, resumable in ``runs/bench-station/``, one folder per copy,
episode count and plant).

Why the travel: the stage moves the shaft within a circle of ``shaft_travel_max_mm`` round
the engagement position, and a setpoint outside it is scaled back onto it
(``info["travel_limited"]``). A rotation pivots the bolt about the hole edge on the side it
turns towards, so the shaft first brings the shank to that wall: from a head near one wall,
a tilt that needs the far one costs up to twice the radial clearance of travel before the
pivot starts. Why the frames: averaging k frames of the bolt at rest cuts the vision noise
by sqrt(k) (``sensing.frames_averaged``), at k times the camera time per move.

Writes ``--out``::

    {"scenario", "file", "field", "set", "episodes", "policies", "acceptances",
     "values": {VALUE: {POLICY[@ACCEPTANCE]: {"success_rate", "mean_moves", "mean_frames",
                        "jam_rate", "false_accept_rate", "limited_episode_rate",
                        "failures_limited", "travel_used_p95_mm", "travel_used_max_mm",
                        "episodes"}}}, "command"}

``limited_episode_rate``: share of the episodes with at least one setpoint scaled back onto
the travel circle; ``failures_limited``: share of the failed episodes with one (null: none
failed); ``travel_used_*``: the 95th percentile and the largest of the episodes' stage travel
used (``peak_shaft_set_mm``: the setpoint's largest distance from the engagement position).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import sys
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from agent.runfiles import write_text
from twin.yamlio import YamlLoader

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = ROOT / "scenarios" / "heldout" / "m24_coarse_normal.yaml"
RESULTS = ROOT / "bench" / "results"
BUILD = ROOT / "build" / "station"
RUNS = ROOT / "runs" / "bench-station"


#: Scenario fields that name a file relative to the scenario file.
RELATIVE_PATHS = (("initial_pose", "table"), ("plant", "servo_fmu"), ("plant", "bolt_fmu"))


class StationError(ValueError):
    """A ``--field``/``--values`` this bench cannot set; the message says why."""


def _tag(name: str, value: Any) -> str:
    return f"{name}-{re.sub(r'[^A-Za-z0-9_.+-]+', '_', str(value))}"


def value_tags(field: str, value: Any, fixed: dict[str, Any] | None = None) -> str:
    """What a copy's name and file name add: the fixed fields' tags, then the field's."""
    return "-".join([*(_tag(k.split(".")[1], v) for k, v in (fixed or {}).items()),
                     _tag(field.split(".")[1], value)])


def _put(data: dict[str, Any], field: str, value: Any, source: Path, option: str) -> None:
    section, name = field.split(".")
    if not isinstance(data.get(section, {}), dict):
        raise StationError(f"{option} {field}: {section} is not a section of {source} (a "
                           f"{type(data[section]).__name__}); expected SECTION.NAME, e.g. "
                           "episode.shaft_travel_max_mm")
    data.setdefault(section, {})[name] = value


def station_copy(source: Path, field: str, value: Any, folder: Path,
                 fixed: dict[str, Any] | None = None) -> Path:
    """The scenario ``source`` with ``field`` (``section.name``) set to ``value`` and every
    ``fixed`` field to its value, as a file in ``folder`` (its name: the source's stem and a
    digest of its path, the fixed fields, the field, the value made safe for a file
    name)."""
    data = yaml.load(source.read_text(encoding="utf-8"), Loader=YamlLoader) or {}
    for key, fixed_value in (fixed or {}).items():
        _put(data, key, fixed_value, source, "--set")
    _put(data, field, value, source, "--field")
    tag = value_tags(field, value, fixed)
    data["name"] = f"{data.get('name', source.stem)}-{tag}"
    for sec, key in RELATIVE_PATHS:  # the copy lives elsewhere: its files by absolute path
        value_ = (data.get(sec) or {}).get(key) if isinstance(data.get(sec), dict) else None
        if isinstance(value_, str) and value_ != "default" and not Path(value_).is_absolute():
            data[sec][key] = str((source.parent / value_).resolve())
    folder.mkdir(parents=True, exist_ok=True)
    where = hashlib.sha256(str(source.resolve()).encode()).hexdigest()[:8]
    path = folder / f"{source.stem}-{where}-{tag}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def eval_folder(path: Path, episodes: int, plant: str) -> Path:
    """Where the copy's evaluation lives: named by its content and the settings, so a
    changed scenario or plant starts a folder of its own instead of clashing."""
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:8]
    return RUNS / f"{path.stem}-{digest}-{episodes}ep-{plant}"


def summarise(results: pd.DataFrame, frames: int) -> dict[str, dict[str, float | None]]:
    """Per policy (and acceptance rule): success, moves, vision frames taken (``frames``
    per measurement, one measurement at the start and one per move), jams, false accepts
    and how often the stage reached its travel limit."""
    out: dict[str, dict[str, float | None]] = {}
    for (policy, acceptance), g in results.groupby(["policy", "acceptance"], sort=False):
        limited = g["travel_limited_moves"] > 0
        failed = ~g["success"].astype(bool)
        key = str(policy) if results["acceptance"].nunique() == 1 else f"{policy}@{acceptance}"
        out[key] = {
            "success_rate": float(g["success"].mean()), "mean_moves": float(g["steps"].mean()),
            "mean_frames": frames * float(g["steps"].mean() + 1.0),
            "jam_rate": float(g["jam"].mean()),
            "false_accept_rate": float(g["false_accept"].mean()),
            "limited_episode_rate": float(limited.mean()),
            "failures_limited": float(limited[failed].mean()) if failed.any() else None,
            "travel_used_p95_mm": float(g["peak_shaft_set_mm"].quantile(0.95)),
            "travel_used_max_mm": float(g["peak_shaft_set_mm"].max()),
            "episodes": len(g)}
    return out


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--field", required=True,
                        help="the scenario field to vary, SECTION.NAME (e.g. "
                             "episode.shaft_travel_max_mm, sensing.frames_averaged)")
    parser.add_argument("--values", nargs="+", required=True,
                        help="its values, as they would be written in the scenario file")
    parser.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--policy", nargs="+", default=["rule", "geometric"],
                        help="as bolttwin evaluate --policy: rule, geometric, a run folder")
    parser.add_argument("--acceptance", choices=["scenario", "true_state", "measured", "both"],
                        default="scenario")
    parser.add_argument("--plant", choices=["fmu", "inprocess"], default="fmu")
    parser.add_argument("--set", nargs="+", action="extend", default=[],
                        metavar="SECTION.NAME=VALUE",
                        help="fields fixed in every copy, e.g. station.weight_moment=every_pose")
    parser.add_argument("--out", type=Path, default=None,
                        help="default: bench/results/station_NAME.json")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.field.count(".") != 1 or not all(args.field.split(".")):
        parser.error(f"--field {args.field}: expected SECTION.NAME, e.g. "
                     "episode.shaft_travel_max_mm")
    args.fixed = {}
    for item in args.set:
        key, sep, text = item.partition("=")
        if not sep or key.count(".") != 1 or not all(key.split(".")) or key == args.field:
            parser.error(f"--set {item}: expected SECTION.NAME=VALUE of a field other than "
                         "--field, e.g. station.weight_moment=every_pose")
        if key in args.fixed:
            parser.error(f"--set {item}: {key} is set twice; expected each field once")
        args.fixed[key] = yaml.load(text, Loader=YamlLoader)
    if not args.scenario.is_file():
        parser.error(f"--scenario {args.scenario}: no such file; expected a scenario .yaml")
    if args.episodes < 1:
        parser.error(f"--episodes {args.episodes}: expected at least 1")
    args.out = args.out or RESULTS / f"station_{args.field.split('.')[1]}.json"
    if args.out.is_dir():
        parser.error(f"--out {args.out}: is a folder; expected a .json file to write")
    return args


def copies(args: argparse.Namespace) -> dict[str, tuple[Path, int]]:
    """One checked scenario copy per value, with its frames per measurement;
    ``StationError`` naming the value (and no copy left behind) if one cannot run."""
    from twin.plant import check_in_process, check_plant
    from twin.scenario import ScenarioError, load_scenario

    out: dict[str, tuple[Path, int]] = {}
    made: list[Path] = []
    for text in args.values:
        path = station_copy(args.scenario, args.field, yaml.load(text, Loader=YamlLoader), BUILD,
                            args.fixed)
        made.append(path)
        try:  # an unknown field, a bad value, an FMU or mapping file that does not load
            scenario = load_scenario(str(path))
            if args.plant == "fmu":
                check_plant(scenario, str(path))
            else:
                check_in_process(scenario, str(path))
        except ScenarioError as err:
            for copy in made:
                copy.unlink(missing_ok=True)
            fixed = "".join(f" --set {item}" for item in args.set)
            raise StationError(f"--field {args.field} --values {text}{fixed} (a copy of "
                               f"{args.scenario}): {str(err).removeprefix(f'{path}: ')}"
                               ) from None
        out[text] = path, scenario.sensing.frames_averaged
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from agent.evaluate import EvalConfig, EvaluateError, evaluate, make_backend
    from agent.policies import PolicyError
    from twin.scenario import ALLOW_OUTSIDE_TABLES_ENV, ScenarioError, load_scenario

    os.environ[ALLOW_OUTSIDE_TABLES_ENV] = "1"  # the copies name the original's table
    acceptances = ["true_state", "measured"] if args.acceptance == "both" else [args.acceptance]
    by_value: dict[str, Any] = {}
    try:
        name = load_scenario(str(args.scenario)).name
        files = copies(args)
        backend = make_backend(None, None)
        try:
            for text, (path, frames) in files.items():
                cfg = EvalConfig(list(args.policy), [str(path)], args.episodes,
                                 eval_folder(path, args.episodes, args.plant), seed=0,
                                 plant=args.plant, acceptances=acceptances)
                run = evaluate(cfg, backend, progress=not args.no_progress)
                by_value[text] = summarise(run.results, frames)
        finally:
            backend.close()
    except (EvaluateError, PolicyError, ScenarioError, StationError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    argv_used = sys.argv[1:] if argv is None else argv
    result = {"scenario": name, "file": os.path.relpath(args.scenario, ROOT),
              "field": args.field, "set": args.fixed, "episodes": args.episodes,
              "policies": list(args.policy),
              "acceptances": acceptances, "values": by_value,
              "command": "python bench/station.py " + " ".join(
                  a for a in argv_used if a != "--no-progress")}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text(args.out, json.dumps(result, indent=2) + "\n")
    print_table(result)
    print(f"wrote {args.out}")
    return 0


def print_table(result: dict[str, Any]) -> None:
    """Success, mean moves, mean frames, episodes at the travel limit (share of the
    failures that were), false accepts; one column per policy."""
    print(f"\n{result['scenario']}, {result['field']}: success, mean moves, mean frames, "
          "episodes at the travel limit (of the failures), false accepts")
    policies = list(next(iter(result["values"].values())))
    print(f"{'value':>8} " + " ".join(f"{p[-40:]:>50}" for p in policies))
    for value, rows in result["values"].items():
        cells = [f"{r['success_rate']:6.1%} {r['mean_moves']:5.2f} mv {r['mean_frames']:5.1f} fr "
                 f"{r['limited_episode_rate']:6.1%} ({_share(r['failures_limited'])}) "
                 f"{r['false_accept_rate']:5.1%} fa" for r in rows.values()]
        print(f"{value:>8} " + " ".join(f"{c:>50}" for c in cells))


def _share(value: float | None) -> str:
    """A share in whole percent, or "-" where there is none (no failure)."""
    return "   -" if value is None else f"{value:4.0%}"


if __name__ == "__main__":
    sys.exit(main())
