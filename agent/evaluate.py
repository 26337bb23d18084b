"""Batch evaluation of policies on scenario files: ``bolttwin evaluate``.

    bolttwin evaluate --policy RUN|random|rule|geometric [...] --scenarios 'scenarios/*.yaml'
                      --episodes N --out DIR [--workers K] [--ray [ADDRESS]]
                      [--plant fmu|inprocess] [--seed S] [--chunk C]
                      [--acceptance scenario|true_state|measured|both]

Every policy plays every scenario for ``N`` episodes; episode ``i`` resets the env with
seed ``S + i`` (the same episodes for every policy: paired comparisons), and a table
scenario (``initial_pose.distribution: table``) starts episode ``i`` at row ``i mod rows``
of its pose table (rows in order). Policies are ``agent.policies.load_policy`` specs:
``random``, ``rule``, ``geometric`` or a training run folder. ``--acceptance`` plays them
under the scenario's acceptance rule, under ``true_state`` or ``measured`` acceptance for
every scenario, or under both (column ``acceptance``; a false accept is the failure
``false_accept``). The episodes are cut into tasks of ``C``
consecutive episodes of one policy and scenario; a task function (``run_task``) plays
them and returns their records. Tasks run on a ``Backend``:

* ``ProcessBackend``: a ``ProcessPoolExecutor`` of ``K`` spawned workers (default: all CPUs;
  ``--workers 0`` plays in this process);
* ``RayBackend`` (``--ray [ADDRESS]``): the same task function as Ray remote tasks, on
  ``ray.init(address)`` or a local Ray (``--workers`` CPUs). Ray is the optional extra
  ``bolttwin[ray]``; without it ``--ray`` is an error. A Ray cluster's workers need this
  package installed and the scenario and FMU paths readable.

Output in ``DIR``: ``results.parquet`` and ``results.csv`` (one row per episode, columns in
``RESULT_COLUMNS``; ``shaft_travel_mm`` is the length of the shaft's path in the episode,
``travel_limited_moves`` the moves whose setpoint was scaled back onto the stage's travel
circle ``episode.shaft_travel_max_mm``, ``peak_shaft_set_mm`` the setpoint's largest distance
from the engagement position, i.e. the stage travel the episode used (of
``shaft_travel_max_mm``),
``estimator_restarts`` how often the station's filter started again from a frame,
``weight_moment`` the scenario's ``station.weight_moment``), ``trajectories.parquet``
(true pose per step, ``TRAJECTORY_COLUMNS``, step 0 = initial pose) and
``evaluation.json`` (what was evaluated). Each finished task is written atomically to
``DIR/parts/`` as it arrives; a rerun with the same ``DIR`` skips the tasks whose part exists
(resume), so an interrupted run loses only tasks in flight.
A ``DIR`` whose seed or plant differs, or whose policy of the same name or scenario file
of the same name has changed, is an error, and so are two scenarios of one ``name`` (the
summary and the report group by it).

User errors (no scenario file matched, a bad scenario file, a bad ``--policy``, Ray
missing) print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import atexit
import glob
import hashlib
import json
import math
import multiprocessing as mp
import os
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from agent.policies import (
    BUILTIN_POLICIES,
    Policy,
    PolicyError,
    load_policy,
    policy_fingerprint,
    run_spec,
    trained_name,
)
from agent.runfiles import (
    atomic_write,
    outermost_missing,
    read_json_object,
    remove_made_parents,
)
from twin.geometry import POSE_FIELDS
from twin.ray_vector import RayConnectError, connect_ray, disconnect_ray, import_ray
from twin.scenario import Scenario, ScenarioError, load_scenario

POSE_NAMES = POSE_FIELDS
#: ``--acceptance`` values: the scenario's own rule, or one of the two rules for all.
ACCEPTANCES = ("scenario", "true_state", "measured")
RESULT_COLUMNS: tuple[str, ...] = (
    "episode_id", "policy", "scenario", "scenario_file", "episode", "seed", "table_row",
    "acceptance",
    *(f"init_{n}" for n in POSE_NAMES), "init_tilt_max_deg", "init_offset_radial_mm",
    "success", "steps", "time_to_seat_s", "accepted", "false_accept",
    *(f"final_{n}" for n in POSE_NAMES), "final_tilt_max_deg", "final_offset_radial_mm",
    *(f"final_meas_{n}" for n in POSE_NAMES), *(f"final_est_{n}" for n in POSE_NAMES),
    "peak_wall_force_n", "jam", "shaft_travel_mm", "travel_limited_moves", "peak_shaft_set_mm",
    "shaft_travel_max_mm", "estimator_restarts", "failure", "episode_return", "tilt_tol_deg",
    "offset_tol_mm", "weight_moment", "plant",
)
TRAJECTORY_COLUMNS: tuple[str, ...] = ("episode_id", "scenario", "episode", "step", *POSE_NAMES)
MANIFEST = "evaluation.json"
PARTS = "parts"
DEFAULT_CHUNK = 5
GLOB_CHARS = frozenset("*?[")


class EvaluateError(ValueError):
    """A user error of an evaluation (bad input, an out folder of another evaluation)."""


# --------------------------------------------------------------------------- tasks
@dataclass(frozen=True)
class EvalTask:
    """Episodes ``start .. stop-1`` of one scenario file; picklable, sent to workers."""

    scenario_file: str
    scenario_key: str
    start: int
    stop: int
    seed: int
    policy: str
    policy_key: str
    plant: str
    acceptance: str = "scenario"
    """``scenario`` (the file's own rule), ``true_state`` or ``measured``."""

    @property
    def part_name(self) -> str:
        mode = "" if self.acceptance == "scenario" else f"@{self.acceptance}"
        return (f"{self.policy_key}{mode}__{self.scenario_key}__{self.start:06d}-"
                f"{self.stop:06d}")

    def __len__(self) -> int:
        return self.stop - self.start


@dataclass
class TaskResult:
    """What a task returns: one row per episode and the per-step true poses."""

    task: EvalTask
    episodes: pd.DataFrame
    trajectories: pd.DataFrame


_ENVS: dict[tuple[Any, ...], Any] = {}


def _limit_threads() -> None:
    """One compute thread per worker process (K workers share the cores); a SIGTERM to
    the process group ends a worker through its exit handlers, which close its envs."""
    from twin.vector import exit_on_sigterm

    exit_on_sigterm()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


@cache
def _scenario(path: str, acceptance: str = "scenario") -> Scenario:
    scenario = load_scenario(path)
    if acceptance == "scenario":
        return scenario
    return scenario.model_copy(update={"episode": scenario.episode.model_copy(
        update={"acceptance": acceptance})})


@cache
def _policy(spec: str) -> Policy:
    return load_policy(spec)


def _env(task: EvalTask, policy: Policy) -> Any:
    """One env per (scenario, acceptance, action type, layout, plant) per process, reused
    across tasks."""
    layout = policy.layout
    controller = getattr(policy, "controller", None)  # a controller FMU runs in the loop
    key = (task.scenario_file, task.acceptance, policy.action_type, layout, task.plant,
           controller)
    if key not in _ENVS:
        from twin.env import BoltPostureEnv

        if not _ENVS:
            atexit.register(_close_envs)
        _ENVS[key] = BoltPostureEnv(_scenario(task.scenario_file, task.acceptance),
                                    action_type=policy.action_type,  # type: ignore[arg-type]
                                    plant=task.plant,  # type: ignore[arg-type]
                                    history=layout.history, estimate=layout.estimate,
                                    controller=controller)
    return _ENVS[key]


def _close_envs() -> None:
    for env in _ENVS.values():
        env.close()
    _ENVS.clear()


def run_task(task: EvalTask) -> TaskResult:
    """Play the task's episodes (the function every backend runs)."""
    _limit_threads()
    scenario = _scenario(task.scenario_file, task.acceptance)
    policy = _policy(task.policy)
    env = _env(task, policy)
    rows, trajectories = [], []
    for episode in range(task.start, task.stop):
        row, trajectory = run_episode(env, policy, scenario, task, episode)
        rows.append(row)
        trajectories.append(trajectory)
    episodes = pd.DataFrame(rows, columns=list(RESULT_COLUMNS))
    episodes["table_row"] = episodes["table_row"].astype("Int64")
    return TaskResult(task, episodes, pd.concat(trajectories, ignore_index=True))


def _pose_dict(prefix: str, pose: Sequence[float], names: Sequence[str] = POSE_NAMES
               ) -> dict[str, float]:
    return {f"{prefix}{n}": float(v) for n, v in zip(names, pose, strict=True)}


def _pose_summary(prefix: str, pose: Sequence[float]) -> dict[str, float]:
    t_xz, t_yz, s_x, s_y = (float(v) for v in pose)
    return {f"{prefix}tilt_max_deg": max(abs(t_xz), abs(t_yz)),
            f"{prefix}offset_radial_mm": math.hypot(s_x, s_y)}


def run_episode(env: Any, policy: Policy, scenario: Scenario, task: EvalTask, episode: int
                ) -> tuple[dict[str, Any], pd.DataFrame]:
    """One seeded episode -> its result row and its trajectory."""
    seed = task.seed + episode
    table = scenario.pose_table()
    table_row = None if table is None else episode % len(table)
    options = None if table_row is None else {"pose": tuple(float(v) for v in table[table_row])}
    policy.reset(seed=seed, scenario=scenario)
    obs, info = env.reset(seed=seed, options=options)
    initial = info["pose"]
    poses = [initial]
    peak, travel, total, limited = float(info["wall_force_n"]), 0.0, 0.0, 0
    reach = 0.0  # the setpoint's largest distance from the engagement position
    shaft = np.asarray(info["shaft_mm"], dtype=float)
    steps, done = 0, False
    while not done:  # the env ends every episode (success, failure, max_steps, a fault)
        obs, reward, terminated, truncated, info = env.step(policy.act(obs))
        steps, done, total = steps + 1, terminated or truncated, total + float(reward)
        poses.append(info["pose"])
        peak = max(peak, float(info["wall_force_n"]))
        new_shaft = np.asarray(info["shaft_mm"], dtype=float)
        travel += float(np.hypot(*(new_shaft - shaft)))
        shaft = new_shaft
        limited += bool(info.get("travel_limited", False))
        reach = max(reach, math.hypot(*info.get("shaft_set_mm", (0.0, 0.0))))
    success = bool(info["success"])
    failure = None if success else (info["failure"] or "time_limit")
    mode = "" if task.acceptance == "scenario" else f"@{task.acceptance}"
    episode_id = f"{task.policy_key}{mode}/{task.scenario_key}/{episode}"
    row = {
        "episode_id": episode_id, "policy": task.policy_key, "scenario": scenario.name,
        "scenario_file": task.scenario_file, "episode": episode, "seed": seed,
        "table_row": table_row, "acceptance": scenario.episode.acceptance,
        **_pose_dict("init_", initial), **_pose_summary("init_", initial),
        "success": success, "steps": steps,
        "time_to_seat_s": float(info["time_s"]) if success else math.nan,
        "accepted": bool(info.get("accepted", False)),
        "false_accept": info.get("failure") == "false_accept",
        **_pose_dict("final_", info["pose"]), **_pose_summary("final_", info["pose"]),
        **_pose_dict("final_meas_", info["frame"]), **_pose_dict("final_est_", info["estimate"]),
        "peak_wall_force_n": peak, "jam": failure == "jam", "shaft_travel_mm": travel,
        "travel_limited_moves": limited, "peak_shaft_set_mm": reach,
        "shaft_travel_max_mm": scenario.episode.shaft_travel_max_mm,
        "estimator_restarts": int(info.get("estimator_restarts", 0)), "failure": failure,
        "episode_return": total, "tilt_tol_deg": scenario.episode.tilt_tol_deg,
        "offset_tol_mm": scenario.episode.offset_tol_mm,
        "weight_moment": scenario.station.weight_moment, "plant": task.plant,
    }
    values = np.asarray(poses, dtype=np.float32)
    trajectory = pd.DataFrame({"episode_id": episode_id, "scenario": scenario.name,
                               "episode": np.int32(episode),
                               "step": np.arange(len(poses), dtype=np.int32),
                               **{n: values[:, i] for i, n in enumerate(POSE_NAMES)}})
    return row, trajectory


# --------------------------------------------------------------------------- backends
class Backend(Protocol):
    """Runs a picklable function over tasks; yields the results as they finish."""

    name: str

    def map(self, fn: Callable[[EvalTask], TaskResult], tasks: Sequence[EvalTask]
            ) -> Iterator[TaskResult]: ...

    def close(self) -> None: ...


class InlineBackend:
    """Tasks one after the other in this process (``--workers 0``; debugging)."""

    name = "in this process"

    def map(self, fn: Callable[[EvalTask], TaskResult], tasks: Sequence[EvalTask]
            ) -> Iterator[TaskResult]:
        for task in tasks:
            yield fn(task)

    def close(self) -> None:
        pass


class ProcessBackend:
    """``ProcessPoolExecutor`` with spawned worker processes."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise EvaluateError(f"--workers = {workers}: expected at least 1 for worker "
                                "processes (0 plays in this process)")
        self.workers = workers
        self.name = f"{workers} worker processes"

    def map(self, fn: Callable[[EvalTask], TaskResult], tasks: Sequence[EvalTask]
            ) -> Iterator[TaskResult]:
        if not tasks:
            return
        pool = ProcessPoolExecutor(max_workers=min(self.workers, len(tasks)),
                                   mp_context=mp.get_context("spawn"),
                                   initializer=_limit_threads)
        try:
            futures = [pool.submit(fn, task) for task in tasks]
            for future in as_completed(futures):
                yield future.result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        pass


class RayBackend:
    """The same task function as Ray remote tasks.

    Uses a Ray already initialised in this process (e.g. by a test or a notebook), else
    ``ray.init(address=ADDRESS)``, else a local Ray with ``num_cpus`` CPUs; shuts down
    only a Ray it started itself (``twin.ray_vector.connect_ray``, as ``train --ray``).
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        try:
            self._ray = import_ray()
            self._started = connect_ray(address, num_cpus)
        except RayConnectError as err:
            raise EvaluateError(str(err)) from None
        self.name = f"Ray at {address}" if address else "local Ray"

    def map(self, fn: Callable[[EvalTask], TaskResult], tasks: Sequence[EvalTask]
            ) -> Iterator[TaskResult]:
        remote = self._ray.remote(num_cpus=1)(fn)
        pending = [remote.remote(task) for task in tasks]
        try:
            while pending:
                done, pending = self._ray.wait(pending, num_returns=1)
                yield self._ray.get(done[0])
        finally:
            for ref in pending:
                self._ray.cancel(ref)

    def close(self) -> None:
        disconnect_ray(self._started)
        self._started = False


def make_backend(workers: int | None, ray_address: str | None) -> Backend:
    """``--ray`` (``""``: local) selects Ray; else worker processes (``0``: inline)."""
    if ray_address is not None:
        if workers is not None and workers < 1:
            raise EvaluateError(f"--workers = {workers} with --ray: expected at least 1 CPU "
                                "for a local Ray (or leave --workers out)")
        return RayBackend(ray_address or None, workers)
    if workers is None:
        workers = os.cpu_count() or 1
    return InlineBackend() if workers == 0 else ProcessBackend(workers)


# --------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class ScenarioFile:
    key: str
    path: Path
    scenario: Scenario
    sha256: str


def _expand(patterns: Sequence[str]) -> list[Path]:
    paths: list[Path] = []
    for pattern in patterns:
        if GLOB_CHARS & set(pattern):
            matches = sorted(glob.glob(pattern, recursive=True))
            if not matches:
                raise EvaluateError(f"--scenarios {pattern!r}: matches no file; expected a "
                                    "glob of scenario YAML files, e.g. 'scenarios/*.yaml'")
            paths += [Path(m) for m in matches]
        else:
            paths.append(Path(pattern))
    unique = list(dict.fromkeys(p.resolve() for p in paths))
    if not unique:
        raise EvaluateError("--scenarios: no scenario file given; expected files or globs")
    return unique


def resolve_scenarios(patterns: Sequence[str]) -> list[ScenarioFile]:
    """Scenario files of the ``--scenarios`` arguments, loaded and checked (in order)."""
    files: list[ScenarioFile] = []
    keys: set[str] = set()
    named: dict[str, Path] = {}
    for path in _expand(patterns):
        scenario = load_scenario(path)  # ScenarioError names the file and the field
        if scenario.name in named:  # the tables and the report group episodes by name
            raise EvaluateError(f"{path}: name = {scenario.name!r} is also the name of "
                                f"{named[scenario.name]}; expected a name of its own for "
                                "every scenario of an evaluation (the summary and the "
                                "report group episodes by name)")
        named[scenario.name] = path
        key = _unique(path.stem, keys)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        files.append(ScenarioFile(key, path, scenario, digest))
    return files


def _unique(key: str, taken: set[str]) -> str:
    """``key``, or ``key-2``, ``key-3``... if taken; recorded in ``taken``."""
    new, n = key, 2
    while new in taken:
        new, n = f"{key}-{n}", n + 1
    taken.add(new)
    return new


def _spec_name(spec: str) -> str:
    """A policy file's or run's name: a run's (``RUN-best`` for its best.pt), a file's."""
    path = Path(spec).resolve()
    if path.suffix != ".pt":
        return path.name
    try:
        return trained_name(*run_spec(str(path)))
    except PolicyError:  # not a run's model file: load_policy says why
        return path.name


def policy_keys(specs: Sequence[str]) -> dict[str, str]:
    """Spec -> short unique name (``rule``, ``random``, a run folder's name, ``RUN-best``
    for its ``best.pt``)."""
    keys: dict[str, str] = {}
    taken: set[str] = set()
    for spec in dict.fromkeys(specs):
        name = spec if spec in BUILTIN_POLICIES else _spec_name(spec)
        keys[spec] = _unique(re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "run", taken)
    return keys


def make_tasks(files: Sequence[ScenarioFile], policies: dict[str, str], episodes: int,
               chunk: int, seed: int, plant: str, acceptances: Sequence[str] = ("scenario",)
               ) -> list[EvalTask]:
    """Every policy's episodes of every scenario under every acceptance rule, in chunks of
    ``chunk``."""
    return [EvalTask(str(f.path), f.key, start, min(start + chunk, episodes), seed, spec, key,
                     plant, mode)
            for mode in acceptances for spec, key in policies.items() for f in files
            for start in range(0, episodes, chunk)]


# --------------------------------------------------------------------------- out folder
def _manifest(files: Sequence[ScenarioFile], policies: dict[str, str], seed: int, plant: str
              ) -> dict[str, Any]:
    return {"seed": seed, "plant": plant,
            "policies": {key: {"spec": spec, "fingerprint": policy_fingerprint(spec)}
                         for spec, key in policies.items()},
            "scenarios": {f.key: {"file": str(f.path), "sha256": f.sha256} for f in files}}


def _check_same(path: Path, out: Path, old: dict[str, Any], new: dict[str, Any]) -> None:
    """Refuse to resume an out folder whose evaluation differs from this one."""
    for field in ("seed", "plant"):
        if old.get(field) != new[field]:
            raise EvaluateError(
                f"{path}: {field} = {old.get(field)!r} there, {new[field]!r} now: expected "
                f"the same {field} to resume; use another --out or delete {out}")
    for section, what, digest in (("policies", "policy", "fingerprint"),
                                  ("scenarios", "scenario", "sha256")):
        for key, entry in new[section].items():
            before = (old.get(section) or {}).get(key)
            if before is not None and before.get(digest) != entry[digest]:
                raise EvaluateError(
                    f"{path}: {what} {key} ({entry.get('spec') or entry.get('file')}) is not "
                    f"the one whose episodes are there: expected the same {what} to resume; "
                    f"use another --out or delete {out / PARTS}/*{key}__*")


def check_out_dir(out: Path, manifest: dict[str, Any]) -> None:
    """Create ``out``; refuse one holding another evaluation; record this one."""
    path = out / MANIFEST
    if out.exists() and not out.is_dir():
        raise EvaluateError(f"--out {out}: is a file; expected a folder (new, or one of an "
                            "earlier run of this evaluation)")
    if path.is_file():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as err:
            raise EvaluateError(f"{path}: unreadable ({err}); expected the JSON record of an "
                                "evaluation (delete it to start afresh)") from None
        _check_same(path, out, old, manifest)
        manifest = {**manifest, **{section: {**(old.get(section) or {}), **manifest[section]}
                                   for section in ("policies", "scenarios")}}
    try:
        (out / PARTS).mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda tmp: tmp.write_text(json.dumps(manifest, indent=2) + "\n",
                                                       encoding="utf-8"))
    except OSError as err:  # a parent that is a file, evaluation.json a folder, no rights
        raise EvaluateError(f"--out {out}: cannot write {err.filename or path} "
                            f"({err.strerror or err}); expected a folder this evaluation "
                            "can write") from None


def _discard_unused_out(out: Path, existed: bool, had_manifest: bool,
                        created: Path | None = None) -> None:
    """After a failed evaluation that finished no task: remove what it created (the
    manifest, an empty ``parts/``, the folder itself and the parents it made, up to
    ``created``), so no half evaluation is left."""
    parts = out / PARTS
    try:
        if parts.is_dir() and any(parts.iterdir()):
            return  # finished (or half-written) parts: kept for the resume
        if parts.is_dir():
            parts.rmdir()
        if not had_manifest:
            (out / MANIFEST).unlink(missing_ok=True)
        if not existed and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
            remove_made_parents(out, created)
    except OSError:  # cleaning up must not hide the error that got us here
        pass


def part_paths(out: Path, task: EvalTask) -> tuple[Path, Path]:
    """The task's (episodes, trajectories) part files; the first is written last."""
    folder = out / PARTS
    return folder / f"{task.part_name}.parquet", folder / f"{task.part_name}.traj.parquet"


def is_done(out: Path, task: EvalTask) -> bool:
    return all(p.is_file() for p in part_paths(out, task))


def write_part(out: Path, result: TaskResult) -> None:
    episodes, trajectories = part_paths(out, result.task)
    atomic_write(trajectories, lambda tmp: result.trajectories.to_parquet(tmp, index=False))
    atomic_write(episodes, lambda tmp: result.episodes.to_parquet(tmp, index=False))


def merge_parts(out: Path, tasks: Sequence[EvalTask]) -> pd.DataFrame:
    """``results.parquet``, ``results.csv`` and ``trajectories.parquet`` from the parts."""
    paths = [part_paths(out, t) for t in tasks]
    results = pd.concat([pd.read_parquet(p) for p, _ in paths], ignore_index=True)
    results["table_row"] = results["table_row"].astype("Int64")
    trajectories = pd.concat([pd.read_parquet(p) for _, p in paths], ignore_index=True)
    atomic_write(out / "results.parquet", lambda tmp: results.to_parquet(tmp, index=False))
    atomic_write(out / "results.csv", lambda tmp: results.to_csv(tmp, index=False))
    atomic_write(out / "trajectories.parquet",
                  lambda tmp: trajectories.to_parquet(tmp, index=False))
    return results


# --------------------------------------------------------------------------- driver
@dataclass
class EvalConfig:
    policies: Sequence[str]
    scenarios: Sequence[str]
    episodes: int
    out: Path
    seed: int = 0
    plant: str = "fmu"
    chunk: int = DEFAULT_CHUNK
    acceptances: Sequence[str] = ("scenario",)


@dataclass
class EvalRun:
    """What an evaluation did: tasks played now, tasks reused from parts, the results."""

    played: list[EvalTask]
    reused: list[EvalTask]
    results: pd.DataFrame

    @property
    def episodes_played(self) -> int:
        return sum(len(t) for t in self.played)


def _check_config(cfg: EvalConfig) -> None:
    if not cfg.policies:
        raise EvaluateError("--policy: none given; expected random, rule or a run folder")
    if cfg.episodes < 1:
        raise EvaluateError(f"--episodes = {cfg.episodes}: expected at least 1")
    if cfg.seed < 0:
        raise EvaluateError(f"--seed = {cfg.seed}: expected a non-negative integer")
    if cfg.chunk < 1:
        raise EvaluateError(f"--chunk = {cfg.chunk}: expected at least 1")
    if cfg.plant not in ("fmu", "inprocess"):
        raise EvaluateError(f"--plant = {cfg.plant!r}: expected fmu or inprocess")
    bad = [a for a in cfg.acceptances if a not in ACCEPTANCES]
    if bad or not cfg.acceptances:
        raise EvaluateError(f"--acceptance = {bad or list(cfg.acceptances)}: expected one of "
                            f"{', '.join(ACCEPTANCES)} or both")


def _progress(total: int, initial: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="ep", desc="evaluate", disable=not enabled,
                dynamic_ncols=True, mininterval=0.5, file=sys.stderr)


@dataclass
class EvalPlan:
    """A checked evaluation: all its tasks, and those without a part yet."""

    cfg: EvalConfig
    tasks: list[EvalTask]
    todo: list[EvalTask]


def plan_evaluation(cfg: EvalConfig) -> EvalPlan:
    """Check the inputs, prepare ``cfg.out`` and find the tasks left to play."""
    _check_config(cfg)
    files = resolve_scenarios(cfg.scenarios)
    from twin.plant import check_in_process, check_plant

    for f in files:  # FMUs and mapping files, before any worker starts or file is written
        if cfg.plant == "fmu":
            check_plant(f.scenario, str(f.path))
        else:
            check_in_process(f.scenario, str(f.path))
    policies = policy_keys(cfg.policies)
    for spec in policies:
        load_policy(spec)  # a bad --policy fails here, not in every worker
    check_out_dir(cfg.out, _manifest(files, policies, cfg.seed, cfg.plant))
    tasks = make_tasks(files, policies, cfg.episodes, cfg.chunk, cfg.seed, cfg.plant,
                       tuple(dict.fromkeys(cfg.acceptances)))
    return EvalPlan(cfg, tasks, [t for t in tasks if not is_done(cfg.out, t)])


def run_plan(plan: EvalPlan, backend: Backend, progress: bool = True) -> EvalRun:
    """Play the plan's missing tasks on ``backend`` (each part written as it arrives),
    then merge all parts into the result files."""
    out = plan.cfg.out
    played: list[EvalTask] = []
    total = sum(len(t) for t in plan.tasks)
    with _progress(total, total - sum(len(t) for t in plan.todo), progress) as bar:
        for result in backend.map(run_task, plan.todo):
            write_part(out, result)
            played.append(result.task)
            bar.update(len(result.task))
    reused = [t for t in plan.tasks if t not in plan.todo]
    return EvalRun(played, reused, merge_parts(out, plan.tasks))


def evaluate(cfg: EvalConfig, backend: Backend, progress: bool = True) -> EvalRun:
    """``run_plan(plan_evaluation(cfg), backend)``."""
    return run_plan(plan_evaluation(cfg), backend, progress)


def summary_table(results: pd.DataFrame) -> str:
    """Success rate, mean moves, jams, false accepts, the episodes whose stage reached its
    travel limit and the most stage travel an episode used, per policy, acceptance rule and
    scenario, as printed at the end."""
    if "peak_shaft_set_mm" not in results:  # parts written before the column existed
        results = results.assign(peak_shaft_set_mm=math.nan)
    grouped = results.groupby(["policy", "acceptance", "scenario"], sort=False).agg(
        episodes=("success", "size"), success=("success", "mean"), steps=("steps", "mean"),
        jams=("jam", "sum"), false=("false_accept", "sum"),
        limited=("travel_limited_moves", lambda moves: int((moves > 0).sum())),
        reach=("peak_shaft_set_mm", "max"))
    keys = list(grouped.index)
    # columns as wide as their longest entry: run labels ("RUN-best") outgrow a fixed width
    wp, wa, ws = (max([len(head), *(len(str(k[i])) for k in keys)])
                  for i, head in enumerate(("policy", "acceptance", "scenario")))
    lines = [f"{'policy':{wp}} {'acceptance':{wa}} {'scenario':{ws}} {'episodes':>8} "
             f"{'success':>8} {'mean moves':>10} {'jams':>5} {'false acc':>9} "
             f"{'at travel limit':>15} {'max travel mm':>13}"]
    for r in grouped.itertuples():
        policy, acceptance, scenario = r.Index
        lines.append(f"{policy!s:{wp}} {acceptance!s:{wa}} {scenario!s:{ws}} "
                     f"{int(r.episodes):8d} {r.success:8.1%} {r.steps:10.1f} {int(r.jams):5d} "
                     f"{int(r.false):9d} {int(r.limited):15d} {r.reach:13.2f}")
    lines.append("(jams, false acc, at travel limit: numbers of episodes; max travel: the "
                 "setpoint's largest distance from the engagement position)")
    return "\n".join(lines)


# --------------------------------------------------------------------------- CLI
def add_evaluate_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``evaluate`` on a ``bolttwin`` subparsers object."""
    p = subparsers.add_parser("evaluate", help="evaluate policies on scenario files",
                              description=__doc__.split("\n")[0])
    p.add_argument("--policy", nargs="+", required=True, metavar="POLICY",
                   help="random, rule, geometric, a training run folder (model.pt, "
                        "config.json) or its best.pt (the policy of its best evaluation), "
                        "a controller .fmu or a controller mapping .yaml; several: each "
                        "plays the same episodes")
    p.add_argument("--scenarios", nargs="+", default=["scenarios/*.yaml"],
                   help="scenario files or globs (quote globs)")
    p.add_argument("--episodes", type=int, required=True, help="episodes per scenario")
    p.add_argument("--out", type=Path, required=True, help="output folder (resumable)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: all CPUs; 0: this process); with a "
                        "local Ray its CPUs")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the tasks on Ray: a local Ray, or ray.init(ADDRESS)")
    p.add_argument("--plant", choices=["fmu", "inprocess"], default="fmu")
    p.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i")
    p.add_argument("--acceptance", choices=[*ACCEPTANCES, "both"], default="scenario",
                   help="when an episode ends as corrected: the scenario's rule, the true "
                        "pose (true_state), the station's estimate (measured), or both")
    p.add_argument("--chunk", type=int, default=DEFAULT_CHUNK,
                   help="episodes per task (and per part file)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)
    return p


def cmd_evaluate(args: argparse.Namespace) -> int:
    """``bolttwin evaluate``: exit 0, 2 on a user error, 1 if a worker died, 130 on ^C."""
    acceptances = ("true_state", "measured") if args.acceptance == "both" else (args.acceptance,)
    cfg = EvalConfig(args.policy, args.scenarios, args.episodes, args.out, args.seed,
                     args.plant, args.chunk, acceptances)
    backend: Backend | None = None
    run: EvalRun | None = None
    created = outermost_missing(cfg.out)  # the outermost folder this run makes
    existed, had_manifest = created is None, (cfg.out / MANIFEST).exists()
    try:
        plan = plan_evaluation(cfg)  # user errors before any worker or Ray starts
        backend = make_backend(args.workers, args.ray) if plan.todo else InlineBackend()
        run = run_plan(plan, backend, progress=not args.no_progress)
    except (EvaluateError, PolicyError, ScenarioError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except BrokenProcessPool as err:
        print(f"error: a worker process died ({err}); an FMU may have aborted. Finished "
              f"episodes are kept in {cfg.out / PARTS}: rerun the same command to resume",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished episodes are kept in {cfg.out / PARTS}; rerun the "
              "same command to resume", file=sys.stderr)
        return 130
    finally:
        if backend is not None:
            backend.close()
        if run is None:  # failed: leave no evaluation.json or parts/ without a finished task
            _discard_unused_out(cfg.out, existed, had_manifest, created)
    print(summary_table(run.results))
    print(f"played {run.episodes_played} episodes in {len(run.played)} tasks "
          f"({backend.name}); reused {len(run.reused)} finished tasks; wrote "
          f"{cfg.out / 'results.parquet'}, results.csv, trajectories.parquet")
    note = _others_note(cfg.out, [*run.played, *run.reused])
    if note:
        print(note)
    return 0


def _others_note(out: Path, tasks: Sequence[EvalTask]) -> str:
    """A note when ``out`` also keeps the parts of policies or scenarios an earlier
    evaluate into it played and this one did not ask for: the result files hold this
    command's only (a user who added a policy to the folder lost the others from the
    tables without a word)."""
    manifest = read_json_object(out / MANIFEST)
    asked = {"policies": {t.policy_key for t in tasks},
             "scenarios": {t.scenario_key for t in tasks}}
    others = {section: [_shown(section, key, entry)
                        for key, entry in (manifest.get(section) or {}).items()
                        if key not in keys]
              for section, keys in asked.items()}
    if not any(others.values()):
        return ""
    kept = "; ".join(f"{section} {', '.join(keys)}" for section, keys in others.items() if keys)
    return (f"note: {out} also keeps finished episodes of an earlier evaluate ({kept}); "
            "the table above and the result files hold this command's only: give them "
            "again in --policy / --scenarios to tabulate them together")


def _shown(section: str, key: str, entry: Any) -> str:
    """A manifest entry as the user knows it: a scenario by its file's name."""
    if section == "scenarios" and isinstance(entry, dict) and entry.get("file"):
        return Path(str(entry["file"])).name
    return key


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bolttwin")
    add_evaluate_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["evaluate", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args))


if __name__ == "__main__":
    # Run the importable module's main, so workers and Ray find ``agent.evaluate.run_task``
    # (a function of ``__main__`` would be shipped by value and miss its helpers).
    from agent.evaluate import main as _main

    sys.exit(_main())
