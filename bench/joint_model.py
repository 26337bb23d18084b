"""How well the contact-aware joint model predicts the twin, joint by joint
(``twin.model_check``): the rotation's error, the translation's tilt change and the tilt
change when a pivoted bolt leaves the wall, against what the station's filter assumes.

    .venv/bin/python bench/joint_model.py [--scenarios 'scenarios/*.yaml' ...]
                                          [--poses 24] [--seed 7]
                                          [--weight-moment as_placed|every_pose]
                                          [--out bench/results/joint_model.json]

Default: every shipped scenario and every held-out joint. Scenarios that share a joint
and station (e.g. the M12 variants) give the same figures. Writes ``--out``::

    {"scenarios": {NAME: {"file", "poses", "rotation_error": {"median", "max"},
                          "translation_tilt_deg": {...}, "after_pivot_deg": {...},
                          "release_deg": {"median", "p90", "max"}, "springback_deg",
                          "per_pose": {"tilt_deg", "rotation_error", ...: [one per pose]}}},
     "command"}

and prints the table. ``--weight-moment`` plays every joint with that
``station.weight_moment`` (default: each scenario's own, ``as_placed`` in every shipped
one). The issue's bar for the model: rotations within 15 %, translations
below 0.1 deg (``tests/twin/test_kinematics.py`` asserts it on three shipped joints).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np

from agent.runfiles import write_text

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "results" / "joint_model.json"
DEFAULT = [str(ROOT / "scenarios" / "*.yaml"), str(ROOT / "scenarios" / "heldout" / "*.yaml")]


def stats(values: list[float], p90: bool = False) -> dict[str, float]:
    out = {"median": float(np.median(values)), "max": float(np.max(values))}
    if p90:
        out["p90"] = float(np.percentile(values, 90))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=DEFAULT,
                        help="scenario files or globs (quote globs)")
    parser.add_argument("--poses", type=int, default=24)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--weight-moment", choices=["as_placed", "every_pose"], default=None,
                        help="station.weight_moment for every joint (default: the file's)")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    if args.poses < 1:
        parser.error(f"--poses {args.poses}: expected at least 1")
    if args.out.is_dir():
        parser.error(f"--out {args.out}: is a folder; expected a .json file to write")
    files = [f for pattern in args.scenarios for f in sorted(glob.glob(pattern))]
    if not files:
        parser.error(f"--scenarios {' '.join(args.scenarios)}: no file matches")
    from twin.model_check import check_joint
    from twin.scenario import ScenarioError, load_scenario

    scenarios: dict[str, tuple[str, Any]] = {}  # name -> (file, scenario), all checked first
    for path in files:
        try:
            scenario = load_scenario(path)
        except ScenarioError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        if scenario.name in scenarios:
            print(f"error: {path}: name = {scenario.name!r} is also the name of "
                  f"{scenarios[scenario.name][0]}; expected a name of its own for every "
                  "scenario (the table and the JSON are keyed by name)", file=sys.stderr)
            return 2
        if args.weight_moment is not None:
            scenario = scenario.model_copy(update={"station": scenario.station.model_copy(
                update={"weight_moment": args.weight_moment})})
        scenarios[scenario.name] = (path, scenario)

    rows: dict[str, Any] = {}
    width = max([len("scenario"), *map(len, scenarios)])
    print(f"{'scenario':{width}} {'weight moment':13} {'rotation err':>16} "
          f"{'translation deg':>16} {'after pivot deg':>16} "
          f"{'release deg (median / p90 / max)':>34} {'filter':>7}")
    print(f"{'':{width}} {'':13} {'median / max':>16} {'median / max':>16} "
          f"{'median / max':>16}")
    for path, scenario in scenarios.values():
        e = check_joint(scenario, args.poses, args.seed)
        row = {"file": os.path.relpath(path, ROOT), "poses": args.poses,
               "weight_moment": scenario.station.weight_moment,
               "rotation_error": stats(e.rotation),
               "translation_tilt_deg": stats(e.translation),
               "after_pivot_deg": stats(e.after_pivot_deg),
               "release_deg": stats(e.release_deg, p90=True),
               "springback_deg": e.springback_deg,
               "per_pose": {"tilt_deg": e.tilt_deg, "rotation_error": e.rotation,
                            "translation_tilt_deg": e.translation,
                            "after_pivot_deg": e.after_pivot_deg,
                            "release_deg": e.release_deg}}
        rows[scenario.name] = row
        r, t, a, s = (row[k] for k in ("rotation_error", "translation_tilt_deg",
                                       "after_pivot_deg", "release_deg"))
        print(f"{scenario.name:{width}} {scenario.station.weight_moment:13} "
              f"{r['median']:7.1%} / {r['max']:6.1%} "
              f"{t['median']:7.3f} / {t['max']:6.3f} {a['median']:7.3f} / {a['max']:6.3f} "
              f"{s['median']:20.3f} / {s['p90']:5.3f} / {s['max']:5.3f} "
              f"{e.springback_deg:7.3f}", flush=True)
    out = {"scenarios": rows, "seed": args.seed,
           "command": shlex.join(["python", "bench/joint_model.py",
                                  *(sys.argv[1:] if argv is None else argv)])}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text(args.out, json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
