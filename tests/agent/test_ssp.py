"""bolttwin export --ssp: the closed loop policy -> servo -> bolt as SSP 1.0, read by
FMPy's SSP support, reproducing a twin episode on the twin's master; and what FMPy's own
SSP master (Jacobi steps, connectors starting at 0) does with it instead."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agent import cli
from agent.export import FMU_INPUTS
from agent.ssp import episode_pose, simulate_with_twin, write_ssp
from twin.env import BoltPostureEnv
from twin.scenario import Scenario, load_default_scenario

POSE = [("bolt", n) for n in FMU_INPUTS]
SETPOINT = [("controller", "x_set_mm"), ("controller", "y_set_mm")]


def _noise_free() -> Scenario:
    """The default joint with exact vision (an SSP carries no vision model) and a short
    episode."""
    base = load_default_scenario()
    sensing = base.sensing.model_copy(update={"vision_noise_mm": 0.0, "vision_noise_deg": 0.0})
    episode = base.episode.model_copy(update={"max_steps": 12})
    return base.model_copy(update={"sensing": sensing, "episode": episode})


def _env_episode(scenario: Scenario, fmu: Path, pose: tuple[float, ...]) -> np.ndarray:
    env = BoltPostureEnv(scenario, "shaft", estimate=False, controller=str(fmu))
    try:
        _, info = env.reset(seed=0, options={"pose": pose})
        rows, done = [(*info["pose"], *info["shaft_set_mm"])], False
        while not done:
            _, _, terminated, truncated, info = env.step(None)
            rows.append((*info["pose"], *info["shaft_set_mm"]))
            done = terminated or truncated
    finally:
        env.close()
    return np.array(rows)


def test_ssp_reproduces_a_twin_episode(policy_fmu: Path, tmp_path: Path) -> None:
    scenario = _noise_free()
    pose = episode_pose(scenario, seed=3)
    ssp = tmp_path / "loop.ssp"
    write_ssp(ssp, policy_fmu, scenario, pose)
    from fmpy.ssp.ssd import read_ssd

    system = read_ssd(str(ssp)).system  # FMPy reads it against the SSP 1.0 schema
    assert [e.name for e in system.elements] == ["controller", "servo", "bolt"]
    want = _env_episode(scenario, policy_fmu, pose)
    got = simulate_with_twin(ssp, POSE + SETPOINT, tmp_path / "unzipped")
    per_step = scenario.communication_steps_per_env_step
    got = got[::per_step][: len(want)]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    assert np.abs(want[:, 4:]).max() > 0.05  # the policy moved the shaft


def test_fmpy_ssp_runs_the_loop_but_steps_it_jacobi(policy_fmu: Path,
                                                     tmp_path: Path) -> None:
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet, find_components, read_ssd

    scenario = _noise_free()
    pose = episode_pose(scenario, seed=3)
    ssp = tmp_path / "loop.ssp"
    write_ssp(ssp, policy_fmu, scenario, pose)
    # simulate_ssp ignores the SSD's parameter bindings: hand it the same values
    params = ParameterSet(name="loop")
    for comp in find_components(read_ssd(str(ssp)).system):
        for value in (p for b in comp.parameterBindings for s in b.parameterValues
                      for p in s.parameters):
            params.parameters.append(Parameter(name=f"{comp.name}.{value.name}",
                                               type=value.type, value=value.value))
    h = scenario.plant.communication_step_s
    result = simulate_ssp(str(ssp), stop_time=12 * 5 * h, step_size=h, parameter_set=params)
    assert np.all(np.isfinite([result[f"bolt.{n}"] for n in FMU_INPUTS]))
    # its first decision saw the connectors' initial 0, not the bolt's pose: another move
    twin = simulate_with_twin(ssp, SETPOINT, tmp_path / "unzipped")
    assert abs(result["controller.x_set_mm"][0] - twin[1, 0]) > 1e-3
    # and the servo follows one step late (its first step ran on the initial setpoint 0)
    assert result["servo.x_mm"][0] == 0.0


def test_ssp_export_writes_one_file(shaft_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "loop.ssp"
    assert cli.main(["export", str(shaft_run), "--ssp", str(out), "--seed", "2"]) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["loop.ssp"]
    import zipfile

    with zipfile.ZipFile(out) as zf:
        assert {"SystemStructure.ssd", "resources/BoltPolicy.fmu", "resources/ServoXY.fmu",
                "resources/BoltExudyn.fmu", "resources/controller.ssv",
                "resources/servo.ssv", "resources/bolt.ssv"} <= set(zf.namelist())
