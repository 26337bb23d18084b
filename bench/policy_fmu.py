"""Policy FMU speed: the time of one ``fmi2DoStep`` of ``BoltPolicy`` (bolttwin export --fmu).

    .venv/bin/python bench/policy_fmu.py [--run RUN_DIR | --fmu FILE.fmu] [--calls 20000]
                                         [--out bench/results/policy_fmu.json]

Without ``--run``/``--fmu`` a tiny ``ppo_shaft`` run (the real 64-64 actor, briefly
trained) is made in a temporary folder and exported. Each call is timed from Python through
FMPy's ``FMU2Slave`` (ctypes), so the figures include FMPy's call overhead: an upper bound on
what a C master pays. ``decision``: ``sample_period_s = 0``, every step runs the network
(the worst case); ``hold``: the default period of one env step, 4 of 5 steps only hold the
setpoint; ``set inputs + decision``: the pose written before each step, as a master does.
Writes ``bench/results/policy_fmu.json`` and prints a table (median and 99th percentile of
``--rounds`` rounds, each the mean over ``--calls`` calls).
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

OUT = Path(__file__).resolve().parent / "results" / "policy_fmu.json"
TARGET_US = 20.0


def _tiny_run(folder: Path) -> Path:
    from agent.train import train
    from twin.scenario import default_scenario_path

    run = folder / "run"
    train(default_scenario_path(), "ppo_shaft", 256, seed=0, run_dir=run, num_envs=2,
          num_steps=64, eval_every=10**6, eval_episodes=0, progress=False, estimate=False)
    return run


def _open(fmu: Path, period: float) -> tuple[FMU2Slave, dict[str, int], str]:
    md = read_model_description(str(fmu))
    unzipped = extract(str(fmu))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bench")
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.setReal([vrs["sample_period_s"]], [period])
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave, vrs, unzipped


def _time_calls(step: Callable[[int], None], calls: int, rounds: int) -> list[float]:
    out = []
    for _ in range(rounds):
        start = time.perf_counter()
        for k in range(calls):
            step(k)
        out.append((time.perf_counter() - start) / calls * 1e6)
    return out


def measure(fmu: Path, calls: int, rounds: int) -> dict[str, list[float]]:
    """Microseconds per call of each workload, one value per round."""
    h = 0.01
    pose = [0.4, -0.3, 0.1, 0.05]
    results = {}
    for name, period, set_inputs in (("decision", 0.0, False), ("hold", 0.05, False),
                                     ("set inputs + decision", 0.0, True)):
        slave, vrs, unzipped = _open(fmu, period)
        refs = [vrs[n] for n in ("theta_xz_deg", "theta_yz_deg", "s_x_mm", "s_y_mm")]

        def step(k: int, slave: FMU2Slave = slave, refs: list[int] = refs,
                 set_inputs: bool = set_inputs) -> None:
            if set_inputs:
                slave.setReal(refs, pose)
            slave.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)

        _time_calls(step, calls // 10, 1)  # warm-up
        results[name] = _time_calls(step, calls, rounds)
        slave.terminate()
        slave.freeInstance()
        shutil.rmtree(unzipped, ignore_errors=True)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", type=Path, default=None, help="training run folder")
    parser.add_argument("--fmu", type=Path, default=None, help="an exported policy FMU")
    parser.add_argument("--calls", type=int, default=20_000)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-policy-fmu-") as tmp:
        fmu = args.fmu
        if fmu is None:
            from agent.export import export_fmu

            fmu = export_fmu(args.run or _tiny_run(Path(tmp)), Path(tmp) / "policy.fmu")
        rounds = measure(fmu, args.calls, args.rounds)
    rows = {name: {"median_us": float(np.median(v)), "p99_us": float(np.percentile(v, 99)),
                   "rounds_us": [round(x, 3) for x in v]} for name, v in rounds.items()}
    result = {"fmu": str(args.fmu or "tiny ppo_shaft run, exported"),
              "calls_per_round": args.calls, "rounds": args.rounds, "target_us": TARGET_US,
              "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
              "workloads": rows,
              "target_met": rows["set inputs + decision"]["median_us"] <= TARGET_US}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'workload':<24} {'median us':>10} {'p99 us':>8}")
    for name, row in rows.items():
        print(f"{name:<24} {row['median_us']:>10.2f} {row['p99_us']:>8.2f}")
    print(f"target doStep <= {TARGET_US:g} us: {'met' if result['target_met'] else 'missed'}; "
          f"wrote {args.out}")


if __name__ == "__main__":
    main()
