"""Training of an algorithm of ``agent.mappo`` on the twin, with evaluation, metrics,
checkpoints and an exact resume.

``train`` runs ``num_envs`` twins in worker processes (``twin.vector.ProcessVectorEnv``, at
most one per CPU, several envs each) or Ray actors (``twin.ray_vector.RayVectorEnv``,
``ray_address``; same seeds, same results),
alternates ``PPO.collect`` and ``PPO.update``, evaluates the deterministic policy on
held-out seeds every ``eval_every`` steps, and after every update writes
``run_dir/metrics.csv`` (one row per update), TensorBoard events (if ``tensorboard`` is
installed) and ``run_dir/checkpoint.pt``. ``run_dir/config.json`` records the run,
``run_dir/model.pt`` (+ ``prior.pt``) the trained agent and ``run_dir/best.pt`` the policy of
its best evaluation (``is_best``; the warm start's included), so a run that drifts late
still leaves the policy it had at its best.

Seeds. Episode ``k`` of env ``i`` resets with ``episode_seed(seed, i, k)``, a hash in
``[2**62, 2**63)``; evaluation episode ``j`` uses seed ``EVAL_SEED_BASE + j`` (10 000 + j),
so training never sees an evaluation start. A lost worker (process or Ray actor) has its
envs' episodes replayed on its replacement (``ReplayRecorder.replay_kwargs``), so the run
goes on as if nothing had happened (``twin.vector``, ``twin.ray_vector``); an episode that
kills its worker on every replay is cut, and its envs continue from new streams (the seed
offset by ``stream_seed``), never repeating one.

Resume = deterministic replay (``agent.replay``): the checkpoint stores per env the seed of
its current episode and the actions since its reset; on resume every worker replays them,
and the resulting observations must equal the stored batch bit for bit (else
``ValueError``). PPO then continues from its stored parameters, optimiser moments, RNG
state and ``PPO.rollout_state``, so a resumed run gives the same parameters and metrics as
an uninterrupted one. Files are written atomically (``agent.runfiles``); the trained agent
is ``model.pt`` (``agent.trained``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import math
import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from agent.checkpoint import read_checkpoint
from agent.envs import EnvFactory, make_twin_env, worker_env
from agent.mappo import PAPER_PRIOR_SIZES, AlgoConfig, get_algorithm, make_agent
from agent.ppo import PPO
from agent.prior import PriorReport, load_prior, save_prior
from agent.replay import ReplayRecorder, episode_seed
from agent.runfiles import (
    git_revision,
    outermost_missing,
    remove_made_parents,
    save_torch,
    write_metrics_csv,
    write_text,
)
from agent.trained import BEST_MODEL, save_model
from twin.env import PlantKind
from twin.ray_vector import RayVectorEnv, check_ray_address, connect_ray, disconnect_ray
from twin.scenario import Scenario, load_scenario
from twin.vector import ProcessVectorEnv, WorkerVectorEnv

try:  # optional: TensorBoard logging needs the `tensorboard` package
    from torch.utils.tensorboard import SummaryWriter
except ImportError:  # pragma: no cover - depends on the installation
    SummaryWriter = None

log = logging.getLogger(__name__)
#: Evaluation episode j starts from seed EVAL_SEED_BASE + j (same set at every evaluation).
EVAL_SEED_BASE = 10_000
CHECKPOINT_FORMAT = "bolttwin.train"
CHECKPOINT_VERSION = 2
#: Metrics columns measured with the wall clock (they differ between identical runs).
WALL_CLOCK_COLUMNS: tuple[str, ...] = (
    "wall_s", "rollout/sps", "rollout/collect_sps", "rollout/env_s", "rollout/agent_s",
    "rollout/agent_share", "eval/wall_s", "eval/agent_s")
#: Settings that must match for a resume (else the run would not be the same run).
RESUME_KEYS: tuple[str, ...] = ("scenario_paths", "seed", "num_envs", "num_steps",
                                "total_steps", "plant", "eval_every", "eval_episodes",
                                "prior_sizes")


# --------------------------------------------------------------------------- evaluation
def evaluate(ppo: PPO, env: gym.Env[Any, Any], episodes: int,
             seed_base: int = EVAL_SEED_BASE) -> dict[str, float]:
    """Deterministic policy (``PPO.act``, with the current prior weight) on episodes with
    seeds ``seed_base + j``. Final errors are of the true state (``info["pose"]``): tilt
    ``hypot(theta_xz, theta_yz)`` (deg, the axis tilt for small angles) and radial offset
    ``hypot(S_x, S_y)`` (mm); NaN for an env without ``pose``."""
    start = time.perf_counter()
    agent_s = 0.0
    returns, steps, successes, tilts, offsets, false = [], [], [], [], [], []
    for j in range(episodes):
        obs, info = env.reset(seed=seed_base + j)
        total, n, done = 0.0, 0, False
        while not done:
            t0 = time.perf_counter()
            action = ppo.act(obs, deterministic=True)
            agent_s += time.perf_counter() - t0
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            n += 1
            done = terminated or truncated
        returns.append(total)
        steps.append(n)
        successes.append(bool(info.get("success", False)))
        false.append(info.get("failure") == "false_accept")
        pose = info.get("pose")
        tilts.append(math.hypot(pose[0], pose[1]) if pose is not None else math.nan)
        offsets.append(math.hypot(pose[2], pose[3]) if pose is not None else math.nan)
    return {"eval/success_rate": float(np.mean(successes)),
            "eval/mean_return": float(np.mean(returns)),
            "eval/mean_steps": float(np.mean(steps)),
            "eval/final_tilt_deg": float(np.mean(tilts)),
            "eval/final_offset_mm": float(np.mean(offsets)),
            "eval/false_accept_rate": float(np.mean(false)),
            "eval/wall_s": time.perf_counter() - start, "eval/agent_s": agent_s}


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a training checkpoint (``weights_only=True``); ``ValueError`` naming the file
    when it is missing, unreadable, or not a compatible checkpoint."""
    entries = ("algo", "run", "scenario", "ppo", "envs", "timing", "metrics", "evals")
    data = read_checkpoint(path, "training checkpoint", CHECKPOINT_FORMAT, entries,
                           CHECKPOINT_VERSION, " (nothing to resume; start without --resume)")
    for key in entries:
        kind = list if key in ("metrics", "evals", "scenario") else dict
        if not isinstance(data[key], kind):
            raise ValueError(f"training checkpoint {str(path)!r}: entry {key!r} is a "
                             f"{type(data[key]).__name__}: expected a {kind.__name__}")
    return data


# --------------------------------------------------------------------------- result
@dataclass
class TrainResult:
    """What ``train`` did; times in seconds, cumulative over resumed parts, of the training
    loop (start-up, i.e. prior training and starting the workers, is not counted)."""

    run_dir: Path
    algo: str
    seed: int
    global_step: int
    total_steps: int
    metrics: list[dict[str, float]]
    """One row per update (the rows of ``metrics.csv``)."""
    evals: list[dict[str, float]]
    """One row per evaluation: ``global_step`` and the ``eval/`` metrics (step 0 first)."""
    wall_s: float
    env_s: float
    """Inside the training vector env's ``step`` (simulation, IPC, waiting for workers)."""
    agent_s: float
    """PPO forward passes in ``collect`` (its time outside env steps) and ``update``."""
    eval_s: float
    prior_report: PriorReport | None

    @property
    def finished(self) -> bool:
        return self.global_step >= self.total_steps

    @property
    def eval_curve(self) -> list[tuple[int, float]]:
        """``(global_step, held-out success rate)`` of every evaluation."""
        return [(int(e["global_step"]), float(e["eval/success_rate"])) for e in self.evals]

    @property
    def best_eval(self) -> dict[str, float] | None:
        """The evaluation whose policy is ``best.pt`` (None without evaluations)."""
        return max(self.evals, key=eval_merit) if self.evals else None

    def steps_to_success(self, threshold: float) -> int | None:
        """First evaluated step whose held-out success rate is ``>= threshold``, or None."""
        return next((s for s, rate in self.eval_curve if rate >= threshold), None)

    @property
    def agent_share(self) -> float:
        """``agent_s / wall_s``: the agent's part of the training wall time."""
        return self.agent_s / self.wall_s if self.wall_s > 0 else math.nan


# --------------------------------------------------------------------------- training
def _scaled_ppo(algo: AlgoConfig, num_envs: int, num_steps: int, total_steps: int,
                seed: int) -> AlgoConfig:
    """``algo`` for this run's vector size; as many minibatches per epoch as the algo's."""
    base = algo.ppo
    minibatches = max(1, base.batch_size // base.minibatch_size)
    batch = num_envs * num_steps
    ppo = dataclasses.replace(base, num_envs=num_envs, num_steps=num_steps,
                              total_steps=total_steps, seed=seed,
                              minibatch_size=max(2, batch // minibatches))
    return dataclasses.replace(algo, ppo=ppo)


def _check_args(total_steps: int, seed: int, num_envs: int, num_steps: int, eval_every: int,
                eval_episodes: int, stop_after: int | None) -> None:
    for name, value, low in (("total_steps", total_steps, 1), ("seed", seed, 0),
                             ("num_envs", num_envs, 1), ("num_steps", num_steps, 1),
                             ("eval_every", eval_every, 1), ("eval_episodes", eval_episodes, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"train: {name} = {value!r}: expected an integer >= {low}")
    if stop_after is not None and (not isinstance(stop_after, int) or stop_after < 1):
        raise ValueError(f"train: stop_after = {stop_after!r}: expected None or an int >= 1")


def _tensors(state: dict[str, np.ndarray] | None) -> dict[str, torch.Tensor]:
    if state is None:
        raise ValueError("train: no rollout to checkpoint yet (collect has not run)")
    return {key: torch.from_numpy(value) for key, value in state.items()}


class _Run:
    """The state and files of one training run (``train`` drives it)."""

    def __init__(self, run_dir: Path, algo: AlgoConfig, scenarios: list[Scenario],
                 settings: dict[str, Any]) -> None:
        self.run_dir, self.algo, self.scenarios = run_dir, algo, scenarios
        self.settings = settings
        self.checkpoint = run_dir / "checkpoint.pt"
        self.metrics: list[dict[str, float]] = []
        self.evals: list[dict[str, float]] = []
        self.timing = {"wall_s": 0.0, "env_s": 0.0, "agent_s": 0.0, "eval_s": 0.0}
        self.writer: Any = None
        #: The outermost folder ``train`` created for the run (run_dir or a parent of it).
        self.created: Path | None = None

    def open_writer(self, purge_step: int | None) -> None:
        if SummaryWriter is None:
            log.info("tensorboard is not installed: metrics go to metrics.csv only")
            return
        self.writer = SummaryWriter(str(self.run_dir / "tb"), purge_step=purge_step)

    def log(self, row: dict[str, float], step: int) -> None:
        if self.writer is not None:
            for key, value in row.items():
                if key != "global_step" and math.isfinite(value):
                    self.writer.add_scalar(key, value, step)
            self.writer.flush()

    def check_resumable(self, data: dict[str, Any]) -> None:
        """``ValueError`` naming the checkpoint and the first setting that differs."""
        where = f"checkpoint {str(self.checkpoint)!r}"
        stored = data["run"]
        differ = [f"{key} = {stored.get(key)!r}, this run asks for {self.settings[key]!r}"
                  for key in RESUME_KEYS if stored.get(key) != self.settings[key]]
        if differ:
            raise ValueError(f"{where}: {'; '.join(differ)}: expected the same to resume"
                             f"{_OTHER_RUN_DIR}")
        if data["algo"] != self.algo.to_dict():
            changes = "; ".join(f"{name} = {old!r}, this run asks for {new!r}" for name, old, new
                                in _differences(data["algo"], self.algo.to_dict()))
            raise ValueError(f"{where}: the algorithm differs ({changes}): expected the same "
                             f"to resume{_OTHER_RUN_DIR}")
        if _current_dumps(data["scenario"]) != self._scenario_dumps():
            raise ValueError(f"{where}: a scenario of {self.settings['scenario_paths']} "
                             "changed since the checkpoint was written")

    def _scenario_dumps(self) -> list[dict[str, Any]]:
        return [s.model_dump(mode="json") for s in self.scenarios]

    def save_checkpoint(self, ppo: PPO, recorder: ReplayRecorder) -> None:
        data = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                "algo": self.algo.to_dict(), "run": dict(self.settings),
                "scenario": self._scenario_dumps(), "ppo": ppo.state_dict(),
                "global_step": ppo.global_step, "metrics": self.metrics, "evals": self.evals,
                "envs": {**_tensors(ppo.rollout_state()), "replay": recorder.states},
                "timing": dict(self.timing)}
        save_torch(self.checkpoint, data)

    def write_config(self, scenario_paths: Sequence[Path], prior: PriorReport | None) -> None:
        config = {"algo": self.algo.to_dict(), **self.settings,
                  "scenario_paths": [str(p) for p in scenario_paths],
                  "scenario_contents": {str(p): p.read_text(encoding="utf-8")
                                        for p in scenario_paths},
                  "git_revision": git_revision(),
                  "prior": None if prior is None else dataclasses.asdict(prior)}
        write_text(self.run_dir / "config.json", json.dumps(config, indent=2) + "\n")

    def save_model(self, ppo: PPO) -> None:
        save_model(self.run_dir, ppo, self.algo)

    def add_eval(self, ppo: PPO, ev: dict[str, float]) -> None:
        """Record an evaluation of the current policy; keep it as ``best.pt`` if it is the
        run's best so far."""
        self.evals.append({"global_step": float(ppo.global_step), **ev})
        if is_best(self.evals):
            save_model(self.run_dir, ppo, self.algo, BEST_MODEL)


def _current_dumps(stored: list[Any]) -> list[Any] | None:
    """A checkpoint's scenarios as this version writes them: a field added since gets its
    default (which keeps the old behaviour), so an older run still resumes; None if one no
    longer validates."""
    try:
        return [Scenario.model_validate(d).model_dump(mode="json") for d in stored]
    except (ValueError, TypeError):  # pydantic's ValidationError is a ValueError
        return None


def eval_merit(ev: dict[str, float]) -> tuple[float, float]:
    """What makes an evaluation better: held-out success first, then fewer moves."""
    return ev["eval/success_rate"], -ev["eval/mean_steps"]


def is_best(evals: Sequence[dict[str, float]]) -> bool:
    """Whether the newest evaluation beats every earlier one of the run (a tie keeps the
    earlier). The evaluation episodes pick it, so its score on them is optimistic: judge
    ``best.pt`` on other episodes (``bolttwin evaluate`` plays seeds 0.., training
    evaluations ``EVAL_SEED_BASE`` + j)."""
    *earlier, newest = evals
    return all(eval_merit(newest) > eval_merit(e) for e in earlier)


def _eval_due(step: int, prev: int, every: int, total: int) -> bool:
    return step // every > prev // every or step >= total


def train(scenario_path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
          algo_name: str | AlgoConfig, total_steps: int,
          seed: int = 0, run_dir: str | os.PathLike[str] | None = None, num_envs: int = 8,
          plant: PlantKind = "fmu", eval_every: int = 10_000, eval_episodes: int = 20,
          resume: bool = False, progress: bool = True, *, num_steps: int | None = None,
          env_factory: EnvFactory | None = None,
          prior_sizes: tuple[int, int, int] = PAPER_PRIOR_SIZES,
          stop_after: int | None = None, history: int | None = None,
          estimate: bool | None = None, acceptance: str | None = None,
          ray_address: str | None = None, envs_per_worker: int | None = None,
          log: Callable[[str], None] | None = None) -> TrainResult:
    """Train ``algo_name`` (``agent.mappo.ALGORITHMS``, or an ``AlgoConfig`` of its own, as
    the benches' variants pass) for ``total_steps`` env steps.

    ``scenario_path``: one scenario file or several (each episode draws one of them: one
    policy for all those joints). ``run_dir`` defaults to
    ``runs/<scenario>-<algo>-s<seed>`` (``library`` for several scenarios); it must not hold a
    checkpoint unless ``resume`` (which continues it; settings must match). ``num_steps``
    (steps per env per rollout) defaults to the algorithm's rollout size over
    ``num_envs``. ``env_factory`` (picklable, e.g. a ``functools.partial``) replaces the
    twin (tests: the tiny env); it builds the env *without* the seeding wrapper and must end
    episodes itself (time limit).
    ``prior_sizes`` = (train, validation, epochs) of the prior network. ``stop_after``
    ends this call once that many steps are done (a time-boxed chunk; resume continues).
    ``history`` / ``estimate`` override the algorithm's observation layout, ``acceptance``
    (``true_state`` / ``measured``) every scenario's acceptance rule.
    ``ray_address`` runs the env workers as Ray actors: ``""`` a local Ray, else
    ``ray.init(address)`` (``HOST:PORT``, ``ray://HOST:PORT``, ``auto``); None (default)
    worker processes. ``envs_per_worker`` envs share a worker; None: processes spread the
    envs over this machine's CPUs (``default_envs_per_worker``), Ray actors hold one each.
    Every backend and grouping gives the same run for a seed, also when a worker is lost
    (its episodes are replayed); only an episode that kills its worker on every replay
    cuts the episodes of all envs of that worker, and from there the run depends on the
    grouping.
    ``log`` gets one line when the loop starts (a fresh run, or the step a resume continues
    from) and one per evaluation (a record of the run in a terminal or a batch job's log).
    """
    algo = algo_name if isinstance(algo_name, AlgoConfig) else get_algorithm(algo_name)
    algo = dataclasses.replace(algo, **{k: v for k, v in (("history", history),
                                                           ("estimate", estimate))
                                        if v is not None})
    # The rollout keeps the algorithm's batch (8 envs x 128 steps) whatever the env count,
    # so the update costs the same per env step with 2 envs as with 8.
    _check_args(total_steps, seed, num_envs, num_steps or 1, eval_every, eval_episodes,
                stop_after)
    num_steps = max(1, algo.ppo.batch_size // num_envs) if num_steps is None else num_steps
    _check_args(total_steps, seed, num_envs, num_steps, eval_every, eval_episodes, stop_after)
    if envs_per_worker is None:
        envs_per_worker = 1 if ray_address is not None else default_envs_per_worker(num_envs)
    elif isinstance(envs_per_worker, bool) or not isinstance(envs_per_worker, int) \
            or envs_per_worker < 1:
        raise ValueError(f"train: envs_per_worker = {envs_per_worker!r}: expected an integer "
                         ">= 1")
    paths = _scenario_paths(scenario_path)
    scenarios = [_with_episode(load_scenario(p), algo.reward, acceptance, algo.move_cost)
                 for p in paths]
    if env_factory is None:  # every scenario's plant now, not in a worker when it is drawn
        from twin.plant import check_in_process, check_plant

        for file, checked in zip(paths, scenarios, strict=True):
            if plant == "fmu":
                check_plant(checked, str(file))
            else:
                check_in_process(checked, str(file))
    algo = _scaled_ppo(algo, num_envs, num_steps, total_steps, seed)
    label = scenarios[0].name if len(scenarios) == 1 else "library"
    run_dir = Path(run_dir or Path("runs") / f"{label}-{algo.name}-s{seed}")
    settings = {"scenario_paths": [str(p) for p in paths], "seed": seed, "num_envs": num_envs,
                "num_steps": num_steps, "total_steps": total_steps, "plant": plant,
                "eval_every": eval_every, "eval_episodes": eval_episodes,
                "prior_sizes": list(prior_sizes),
                "env_factory": None if env_factory is None else repr(env_factory),
                "workers": "process" if ray_address is None else "ray"}
    run = _Run(run_dir, algo, scenarios, settings)
    if ray_address is not None:
        check_ray_address(ray_address)  # before the run folder is made
    fresh_dir = not run_dir.exists()  # a failed run removes the folder it made (no checkpoint)
    data = _prepare_run_dir(run, resume)
    base: EnvFactory = env_factory or functools.partial(
        make_twin_env, scenarios, algo.action_type, plant, algo.history, algo.estimate)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small networks: threads only contend with the env workers
    envs: ReplayRecorder | None = None
    eval_env: gym.Env[Any, Any] | None = None
    ray_started = False
    try:
        eval_env = base()  # also tells the spaces of the env actually trained on
        # A plant that cannot start (e.g. a stale compiled library) fails here, as one
        # error, before Ray or any worker starts (each worker would fail and be replaced
        # until the run gave up). Evaluations seed every episode: this reset changes nothing.
        eval_env.reset(seed=EVAL_SEED_BASE)
        if ray_address is not None:  # a failed start leaves no folder (see finally)
            ray_started = connect_ray(ray_address, math.ceil(num_envs / envs_per_worker))
        ppo, report = _make_ppo(run, data, paths, prior_sizes, eval_env)
        if data is not None:
            _repair_config(run, paths, report)
        if not eval_episodes:
            eval_env.close()
            eval_env = None
        factories = [functools.partial(worker_env, base, seed, i) for i in range(num_envs)]
        envs = ReplayRecorder(_worker_envs(factories, ray_address, envs_per_worker))
        _start_rollouts(run, ppo, envs, data)
        run.open_writer(ppo.global_step if data is not None else None)
        _loop(run, ppo, envs, eval_env, stop_after, progress, log)
        run.save_model(ppo)
        fresh_dir = False  # done: the folder is the run's
    except KeyboardInterrupt:  # what the interrupt left: the finally below keeps or removes it
        raise TrainingInterrupted(run_dir, run.checkpoint.exists()) from None
    finally:
        torch.set_num_threads(threads)
        for closable in (envs, eval_env, run.writer):
            if closable is not None:
                with contextlib.suppress(Exception):  # closing must not hide the real error
                    closable.close()
        if fresh_dir:
            _discard_unused_run_dir(run)
        disconnect_ray(ray_started)
    t = run.timing
    return TrainResult(run_dir, algo.name, seed, ppo.global_step, total_steps, run.metrics,
                       run.evals, t["wall_s"], t["env_s"], t["agent_s"], t["eval_s"], report)


_OTHER_RUN_DIR = " (a run with other settings needs another --run-dir, or this one removed)"


def _differences(old: Any, new: Any, name: str = "") -> list[tuple[str, Any, Any]]:
    """The leaves where two nested dicts differ, as (dotted name, old, new)."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for key in dict.fromkeys([*old, *new])
                for d in _differences(old.get(key), new.get(key), f"{name}{key}.")]
    return [] if old == new else [(name.rstrip("."), old, new)]


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`train`. ``resumable``: the run folder keeps the checkpoint of
    the last update (``--resume`` continues from it); else the interrupt came before the
    first one and a fresh run's folder is removed."""

    def __init__(self, run_dir: Path, resumable: bool) -> None:
        super().__init__(str(run_dir))
        self.run_dir, self.resumable = run_dir, resumable


def default_envs_per_worker(num_envs: int) -> int:
    """Envs per worker process that keep the busy processes at the CPUs this process may
    use: the learner waits while the workers step, and more processes than cores only
    contend (8 envs on 2 CPUs: 2 workers of 4)."""
    return max(1, math.ceil(num_envs / _usable_cpus()))


def _usable_cpus() -> int:
    """CPUs this process may run on (its affinity where the OS tells it)."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else os.cpu_count() or 1


def _worker_envs(factories: list[EnvFactory], ray_address: str | None,
                 envs_per_worker: int) -> WorkerVectorEnv:
    """The env workers: processes or Ray actors of ``envs_per_worker`` envs each."""
    if ray_address is None:
        return ProcessVectorEnv(factories, envs_per_worker=envs_per_worker)
    return RayVectorEnv(factories, envs_per_worker)


def _scenario_paths(spec: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]
                    ) -> list[Path]:
    """One or several scenario files, resolved; ``ValueError`` for none or a repeat."""
    items = [spec] if isinstance(spec, str | os.PathLike) else list(spec)
    if not items:
        raise ValueError("train: no scenario file given; expected one or more YAML files")
    paths = [Path(p).resolve() for p in items]
    if len(set(paths)) != len(paths):
        raise ValueError(f"train: scenario files {[str(p) for p in items]}: a file is given "
                         "twice; expected each once")
    return paths


def _with_episode(scenario: Scenario, reward: str, acceptance: str | None,
                  move_cost: float | None = None) -> Scenario:
    """The scenario with the algorithm's reward (and move cost, and an acceptance rule, if
    given)."""
    update: dict[str, Any] = {"reward": reward}
    if move_cost is not None:
        update["move_cost"] = move_cost
    if acceptance is not None:
        if acceptance not in ("true_state", "measured"):
            raise ValueError(f"train: acceptance = {acceptance!r}: expected true_state or "
                             "measured")
        update["acceptance"] = acceptance
    return scenario.model_copy(update={"episode": scenario.episode.model_copy(update=update)})


def _prepare_run_dir(run: _Run, resume: bool) -> dict[str, Any] | None:
    """The checkpoint to resume (checked), or None for a fresh run in an unused folder."""
    if resume:
        data = load_checkpoint(run.checkpoint)
        run.check_resumable(data)
        return data
    if run.run_dir.exists() and not run.run_dir.is_dir():
        raise ValueError(f"run dir {str(run.run_dir)!r} is a file: expected a folder for the "
                         "run (new, or empty)")
    if run.checkpoint.exists():
        raise ValueError(f"run dir {str(run.run_dir)!r} already holds checkpoint.pt: pass "
                         "--resume to continue it, or choose another run folder")
    run.created = outermost_missing(run.run_dir)
    try:
        run.run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a parent that is a file, no rights
        reason = exc.strerror or exc
        raise ValueError(f"run dir {str(run.run_dir)!r}: cannot create it ({reason}); "
                         "expected a folder that can be written") from None
    return None


def _discard_unused_run_dir(run: _Run) -> None:
    """A failed fresh run: remove the folder ``train`` created unless it holds a checkpoint
    (then it can be resumed), so no empty or half-made run folder is left."""
    if run.checkpoint.exists():
        return
    shutil.rmtree(run.run_dir, ignore_errors=True)
    remove_made_parents(run.run_dir, run.created)


def _repair_config(run: _Run, scenario_paths: Sequence[Path], prior: PriorReport | None
                   ) -> None:
    """On resume: a missing or corrupt ``config.json`` is written again (from this run's
    settings, which the checkpoint has just matched), with a warning, so the folder stays
    a run that ``evaluate --policy`` can load."""
    path = run.run_dir / "config.json"
    try:
        ok = isinstance(json.loads(path.read_text(encoding="utf-8")), dict)
    except (OSError, ValueError):  # ValueError: bad JSON or not UTF-8
        ok = False
    if not ok:
        log.warning("%s: missing or corrupt; written again from the run's settings", path)
        run.write_config(scenario_paths, prior)


def _make_ppo(run: _Run, data: dict[str, Any] | None, scenario_paths: Sequence[Path],
              prior_sizes: tuple[int, int, int], probe: gym.Env[Any, Any]
              ) -> tuple[PPO, PriorReport | None]:
    obs_space, act_space = probe.observation_space, probe.action_space
    prior_file = run.run_dir / "prior.pt"
    trained_prior = run.algo.uses_prior and run.algo.prior_source == "network"
    prior = load_prior(prior_file) if data is not None and trained_prior else None
    ppo, report = make_agent(run.algo, run.scenarios, run.settings["seed"], prior=prior,
                             prior_sizes=prior_sizes, observation_space=obs_space,
                             action_space=act_space)
    if data is None:
        if ppo.prior is not None and report is not None:
            save_prior(prior_file, ppo.prior, report)  # type: ignore[arg-type]
        run.write_config(scenario_paths, report)
        return ppo, report
    if data["ppo"].get("config") != dataclasses.asdict(ppo.config):
        raise ValueError(f"checkpoint {str(run.checkpoint)!r}: PPO config "
                         f"{data['ppo'].get('config')!r} differs from this run's "
                         f"{dataclasses.asdict(ppo.config)!r}")
    try:
        ppo.load_state_dict(data["ppo"])
    except (KeyError, RuntimeError, ValueError, TypeError) as exc:
        raise ValueError(f"checkpoint {str(run.checkpoint)!r}: incompatible agent state "
                         f"({type(exc).__name__}: {str(exc)[:200]})") from None
    run.metrics = [dict(r) for r in data["metrics"]]
    run.evals = [dict(e) for e in data["evals"]]
    run.timing.update(data["timing"])
    return ppo, report


def _start_rollouts(run: _Run, ppo: PPO, envs: ReplayRecorder,
                    data: dict[str, Any] | None) -> None:
    """Fresh: every env at episode 0 of stream ``seed``. Resume: the checkpointed states,
    replayed, and the observations checked against the stored batch."""
    n = envs.num_envs
    if data is None:
        seed = run.settings["seed"]
        states = [{"stream": seed, "episode": 0, "seed": episode_seed(seed, i, 0),
                   "actions": []} for i in range(n)]
        obs, _ = envs.restore(states)
        ppo.set_rollout_state(obs, np.zeros(n), np.zeros(n, dtype=np.int64))
        return
    stored = data["envs"]
    obs, _ = envs.restore(stored["replay"])
    expected = stored["obs"].numpy()
    if obs.shape != expected.shape or not np.array_equal(obs, expected):
        rows = [i for i in range(n) if not np.array_equal(obs[i], expected[i])]
        raise ValueError(f"checkpoint {str(run.checkpoint)!r}: replaying the episodes gave "
                         f"other observations than stored (envs {rows}): the twin or the "
                         "scenario is not the one the run was trained on")
    ppo.set_rollout_state(obs, stored["ep_return"].numpy(), stored["ep_length"].numpy())


def _loop(run: _Run, ppo: PPO, envs: ReplayRecorder, eval_env: gym.Env[Any, Any] | None,
          stop_after: int | None, progress: bool, log: Callable[[str], None] | None) -> None:
    cfg, total = ppo.config, run.settings["total_steps"]
    alpha_start = cfg.prior_alpha
    buffer = ppo.make_buffer()
    episodes = run.settings["eval_episodes"]
    wall0 = time.perf_counter() - run.timing["wall_s"]
    planned = math.ceil(total / cfg.batch_size) * cfg.batch_size  # whole rollouts
    if log is not None:
        log(f"{run.algo.name}: {run.run_dir} has finished its {planned} env steps: nothing "
            "to train" if ppo.global_step >= total else
            f"{run.algo.name}: resuming {run.run_dir} at step {ppo.global_step} of {planned}"
            if ppo.global_step else
            f"{run.algo.name}: training {planned} env steps in {run.run_dir}")
    bar = tqdm(total=planned, initial=ppo.global_step, unit="step", disable=not progress,
               dynamic_ncols=True, desc=run.algo.name)
    if eval_env is not None and ppo.global_step == 0 and not run.evals:
        ev = evaluate(ppo, eval_env, episodes)
        run.timing["eval_s"] += ev["eval/wall_s"]
        run.add_eval(ppo, ev)
        run.log(ev, 0)
        _log_eval(log, run, 0, planned)
    with bar:
        while ppo.global_step < total and (stop_after is None or ppo.global_step < stop_after):
            row = _iteration(run, ppo, envs, buffer, alpha_start)
            step = ppo.global_step
            if eval_env is not None and _eval_due(step, step - cfg.batch_size,
                                                  run.settings["eval_every"], total):
                ev = evaluate(ppo, eval_env, episodes)
                run.timing["eval_s"] += ev["eval/wall_s"]
                run.timing["agent_s"] += ev["eval/agent_s"]
                row.update(ev)
                run.add_eval(ppo, ev)
            run.timing["wall_s"] = time.perf_counter() - wall0
            if "eval/success_rate" in row:
                _log_eval(log, run, step, planned)
            elif log is not None and _eval_due(step, step - cfg.batch_size,
                                               run.settings["eval_every"], total):
                log(f"  step {step} of {planned}, {step / run.timing['wall_s']:.0f} env steps/s"
                    " (no evaluations: --eval-episodes 0)")
            row = {"global_step": float(step), "wall_s": run.timing["wall_s"], **row}
            run.metrics.append(row)
            write_metrics_csv(run.run_dir / "metrics.csv", run.metrics)
            run.log(row, step)
            run.save_checkpoint(ppo, envs)
            bar.update(step - bar.n)
            bar.set_postfix(_postfix(row, run.evals), refresh=False)


def _iteration(run: _Run, ppo: PPO, envs: ReplayRecorder, buffer: Any,
               alpha_start: float) -> dict[str, float]:
    """``PPO.iteration`` with this step's prior weight, and its time split: the agent's
    share is the rollout's time outside env steps plus the update."""
    ppo.prior_alpha = run.algo.alpha_at(alpha_start, ppo.global_step,
                                        ppo.config.total_steps)  # between rollouts
    env_before = envs.env_s
    metrics = ppo.iteration(envs, buffer)
    env_s = envs.env_s - env_before
    agent_s = (ppo.last_collect_s - env_s) + ppo.last_update_s
    run.timing["env_s"] += env_s
    run.timing["agent_s"] += agent_s
    metrics.update({"rollout/prior_alpha": float(ppo.prior_alpha),
                    "rollout/env_s": env_s, "rollout/agent_s": agent_s,
                    "rollout/agent_share": agent_s / (ppo.last_collect_s + ppo.last_update_s)})
    return metrics


def _log_eval(log: Callable[[str], None] | None, run: _Run, step: int, planned: int) -> None:
    """One line for the newest evaluation: the step, held-out success and moves, the speed
    so far, and whether it is kept as ``best.pt``."""
    if log is None:
        return
    ev, wall = run.evals[-1], run.timing["wall_s"]
    speed = f", {step / wall:.0f} env steps/s" if step and wall > 0 else ""
    best = " (best so far: kept as best.pt)" if is_best(run.evals) else ""
    log(f"  step {step} of {planned}: held-out success {ev['eval/success_rate']:.0%} in "
        f"{ev['eval/mean_steps']:.1f} moves{speed}{best}")


def _postfix(row: dict[str, float], evals: list[dict[str, float]]) -> dict[str, str]:
    out = {}
    if "rollout/success_rate" in row:
        out["success"] = f"{row['rollout/success_rate']:.2f}"
    if "rollout/ep_return_mean" in row:
        out["return"] = f"{row['rollout/ep_return_mean']:.2f}"
    if evals:
        out["eval"] = f"{evals[-1]['eval/success_rate']:.2f}"
    return out


__all__ = ["EVAL_SEED_BASE", "WALL_CLOCK_COLUMNS", "TrainResult", "TrainingInterrupted",
           "default_envs_per_worker", "eval_merit", "evaluate", "is_best", "load_checkpoint",
           "make_twin_env", "train"]
