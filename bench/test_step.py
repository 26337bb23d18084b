"""How long the test step of ``make test`` takes: pytest runs timed side by side.

    .venv/bin/python bench/test_step.py [--variant NAME=CHECKOUT::PYTEST_ARGS ...]
        [--rounds 2] [--out bench/results/test_step.json]

Each ``--variant`` runs ``python -m pytest PYTEST_ARGS`` in the checkout CHECKOUT (its own
sources first on ``PYTHONPATH``; this interpreter, so the same packages), e.g. another
commit's ``git worktree`` with the built FMUs copied into its ``build/``. The variants run
interleaved, ``--rounds`` times, the order alternating, so all see the same load. Default:
this checkout with ``make test``'s pytest options (ruff aside; no cache plugin). Records per
run the wall time, the CPU time of pytest and the processes it waited for
(``RUSAGE_CHILDREN``), pytest's exit code and summary line (its last stderr line if it
failed). A variant with a failed run is marked in the table, and the exit code is 1.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "bench" / "results" / "test_step.json"
MAKE_TEST_ARGS = "-q -n 2 --dist loadgroup -p no:cacheprovider"


def parse_variant(text: str) -> tuple[str, Path, list[str]]:
    """``NAME=CHECKOUT::PYTEST_ARGS`` -> (name, checkout, args); ``ValueError`` if not."""
    name, sep, rest = text.partition("=")
    checkout, sep2, args = rest.partition("::")
    if not (sep and sep2 and name and checkout):
        raise ValueError(f"--variant {text!r}: expected NAME=CHECKOUT::PYTEST_ARGS")
    path = Path(checkout).resolve()
    if not (path / "tests").is_dir():
        raise ValueError(f"--variant {text!r}: {path} has no tests/ folder")
    return name, path, shlex.split(args)


def run_once(checkout: Path, args: list[str]) -> dict[str, Any]:
    """One pytest run; its wall and CPU time and summary line."""
    env = dict(os.environ, PYTHONPATH=str(checkout))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", *args], cwd=checkout, env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    lines = proc.stdout.strip().splitlines()
    summary = lines[-1] if lines else ""
    if proc.returncode:
        err = proc.stderr.strip().splitlines()
        summary = f"exit {proc.returncode}: {err[-1] if err else summary}"  # why, if said
    return {"wall_s": wall, "cpu_s": cpu, "returncode": proc.returncode, "summary": summary,
            "passed": int(m.group(1)) if (m := re.search(r"(\d+) passed", summary)) else 0}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", action="append", default=[],
                        help="NAME=CHECKOUT::PYTEST_ARGS (repeat; default: this checkout "
                             "as make test runs it)")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error(f"--rounds {args.rounds}: expected at least 1")
    try:
        variants = [parse_variant(v) for v in
                    args.variant or [f"make-test={REPO}::{MAKE_TEST_ARGS}"]]
    except ValueError as err:
        parser.error(str(err))
    if len({name for name, _, _ in variants}) != len(variants):
        parser.error("--variant: each NAME once")
    from eval_scaling import check_out  # bench/ is the script's folder

    check_out(parser, args.out)
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name, _, _ in variants}
    for r in range(args.rounds):
        for name, checkout, pytest_args in variants if r % 2 == 0 else variants[::-1]:
            result = run_once(checkout, pytest_args)
            runs[name].append(result)
            print(f"round {r + 1} {name}: {result['wall_s']:.0f} s wall, "
                  f"{result['cpu_s']:.0f} s CPU, {result['summary']}", flush=True)
    result_json = {
        "variants": {name: {"checkout": str(checkout), "pytest_args": pytest_args,
                            "wall_s": statistics.median(r["wall_s"] for r in runs[name]),
                            "cpu_s": statistics.median(r["cpu_s"] for r in runs[name]),
                            "runs": runs[name]}
                     for name, checkout, pytest_args in variants},
        "settings": {"rounds": args.rounds, "cpus": os.cpu_count()},
        "command": " ".join(["python", "bench/test_step.py",
                             *(shlex.quote(a) for a in sys.argv[1:])]),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result_json, indent=2) + "\n")
    print(f"{'variant':16} {'wall s':>7} {'CPU s':>7}   (median of {args.rounds} rounds)")
    failed = [name for name in runs if any(r["returncode"] for r in runs[name])]
    for name, row in result_json["variants"].items():
        mark = "   (a run failed: see above)" if name in failed else ""
        print(f"{name:16} {row['wall_s']:7.0f} {row['cpu_s']:7.0f}{mark}")
    print(f"wrote {args.out}")
    if failed:
        print(f"error: pytest failed in {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
