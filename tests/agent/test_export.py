"""bolttwin export: the ONNX actor against torch, the policy FMU (plain C, FMI 2.0 CS) in the
co-simulation loop against the torch policy, reproducible exports and clear errors."""

from __future__ import annotations

import dataclasses
import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from agent import cli
from agent.export import (
    FMU_INPUTS,
    FMU_SOURCE_FILES,
    generated_sources,
    load_run,
    onnx_bytes,
    onnx_feeds,
    onnx_io,
)
from agent.mappo import ALGORITHMS, make_agent
from agent.policies import load_policy
from agent.ppo import PPO
from agent.trained import save_model
from twin.env import BoltPostureEnv, joint_context
from twin.kinematics import Pose
from twin.observation import ObservationLayout
from twin.scenario import default_scenario_path, load_default_scenario

ort = pytest.importorskip("onnxruntime")
SCENARIO = default_scenario_path()
N_OBS = 1000


def _observations(layout: ObservationLayout, n: int, seed: int = 0) -> np.ndarray:
    """Plausible observations: random frames, moves and estimates of the default joint."""
    rng = np.random.default_rng(seed)
    ctx = joint_context(load_default_scenario())
    scales = ctx.pose_scales()
    rows = []
    for _ in range(n):
        frames = [Pose(*(rng.uniform(-1, 1, 4) * scales)) for _ in range(layout.history)]
        moves = [tuple(rng.uniform(-1, 1, 2) * ctx.max_move_mm) for _ in range(layout.history)]
        est = Pose(*(rng.uniform(-1, 1, 4) * scales))
        rows.append(layout.encode(ctx, frames, moves, est, rng.uniform(0.01, 0.2, 4) * scales))
    return np.stack(rows)


def _onnx_outputs(ppo: PPO, data: bytes, obs: np.ndarray) -> list[np.ndarray]:
    session = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    feeds = onnx_feeds(ppo, obs)
    assert list(feeds) == onnx_io(ppo)[0]
    return session.run(None, feeds)


def _perturbed(ppo: PPO) -> PPO:
    """Weights and observation statistics away from their initial values (an initial actor
    outputs almost zero, which would hide a wrong scaling)."""
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for p in ppo.model.actor.parameters():
            p.add_(0.1 * torch.randn(p.shape, generator=gen))
        if ppo.model.obs_norm is not None:
            ppo.model.obs_norm.update(torch.randn(64, ppo.obs_dim, generator=gen) * 0.5 + 0.2)
    return ppo


@pytest.mark.parametrize("name", ["ppo_shaft", "ppo", "mappo"])
def test_onnx_gives_the_torch_action_to_1e6(name: str) -> None:
    algo = ALGORITHMS[name]
    if name == "ppo_shaft":
        algo = dataclasses.replace(algo, estimate=False)
    ppo, _ = make_agent(algo, load_default_scenario(), seed=2)
    ppo = _perturbed(ppo)
    obs = _observations(algo.layout, N_OBS)
    got = _onnx_outputs(ppo, onnx_bytes(ppo, algo), obs)
    want = ppo.act(obs)
    if isinstance(want, dict):  # tree: the same path everywhere, magnitudes to 1e-6
        assert np.array_equal(got[0], want["path"])
        np.testing.assert_allclose(got[1], want["magnitude"], rtol=0, atol=1e-6)
        assert len(set(want["path"].tolist())) > 1  # the test sees more than one path
    else:
        np.testing.assert_allclose(got[0], want, rtol=0, atol=1e-6)
        assert np.ptp(want) > 0.1  # actions that differ, not a constant


def test_the_exported_onnx_file_is_the_run_and_reproducible(shaft_run: Path,
                                                            tmp_path: Path) -> None:
    a, b = tmp_path / "a.onnx", tmp_path / "b.onnx"
    assert cli.main(["export", str(shaft_run), "--onnx", str(a)]) == 0
    assert cli.main(["export", str(shaft_run), "--onnx", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    ppo, algo = load_run(shaft_run)
    obs = _observations(algo.layout, N_OBS, seed=1)
    got = _onnx_outputs(ppo, a.read_bytes(), obs)[0]
    np.testing.assert_allclose(got, ppo.act(obs), rtol=0, atol=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.onnx", "b.onnx"]  # no temp files


def test_a_runs_best_pt_exports_as_its_own_policy(shaft_run: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    err = _error(["export", str(shaft_run / "best.pt"), "--onnx", str(tmp_path / "x.onnx")],
                 capsys)  # trained without evaluations: no best.pt
    assert str(shaft_run) in err and "no best.pt" in err
    run = tmp_path / "run"
    shutil.copytree(shaft_run, run)
    (run / "best.pt").write_bytes((run / "model.pt").read_bytes())
    with torch.no_grad():  # another policy than model.pt's, under the name best.pt
        ppo, algo = load_run(run)
        for param in ppo.model.parameters():
            param.add_(0.01)
    save_model(run, ppo, algo, "best.pt")
    final, best = tmp_path / "final.onnx", tmp_path / "best.onnx"
    assert cli.main(["export", str(run), "--onnx", str(final)]) == 0
    assert cli.main(["export", str(run / "best.pt"), "--onnx", str(best)]) == 0
    obs = _observations(algo.layout, N_OBS, seed=2)
    best_ppo, _ = load_run(run / "best.pt")
    np.testing.assert_allclose(_onnx_outputs(best_ppo, best.read_bytes(), obs)[0],
                               ppo.act(obs), rtol=0, atol=1e-6)
    assert final.read_bytes() != best.read_bytes()


def test_policy_fmu_is_valid_and_carries_its_generated_sources(shaft_run: Path,
                                                               policy_fmu: Path) -> None:
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(policy_fmu)) == []
    ppo, algo = load_run(shaft_run)
    again = generated_sources(*load_run(shaft_run))
    assert generated_sources(ppo, algo) == again  # byte-identical C sources
    assert set(FMU_SOURCE_FILES) == {"policy_fmu.c", "policy_model.h", "CMakeLists.txt",
                                     "fmi2_skeleton.c", "fmi2_skeleton.h", "fmi2_fmu.cmake"}
    with zipfile.ZipFile(policy_fmu) as zf:
        assert set(zf.namelist()) == {"modelDescription.xml", "binaries/linux64/BoltPolicy.so",
                                      *(f"sources/{name}" for name in FMU_SOURCE_FILES)}
        for name in FMU_SOURCE_FILES:
            assert zf.read(f"sources/{name}") == again[name]
        assert zf.read("modelDescription.xml") == again["modelDescription.xml"]


@pytest.mark.parametrize("route", ["cmake", "source_files"])
def test_policy_fmu_rebuilds_from_its_own_sources(
        policy_fmu: Path, tmp_path: Path, route: str,
        assert_rebuilds_from_sources: Callable[[Path, Path, str, dict[str, float]], None]
) -> None:
    assert_rebuilds_from_sources(policy_fmu, tmp_path / "policy", route,
                                 {"theta_xz_deg": 0.2, "s_x_mm": -0.05})


def _play(env: BoltPostureEnv, policy: object | None, seed: int) -> list[tuple[float, ...]]:
    obs, info = env.reset(seed=seed)
    rows, done = [], False
    while not done:
        action = policy.act(obs) if policy is not None else None  # type: ignore[attr-defined]
        obs, _, terminated, truncated, info = env.step(action)
        rows.append((*info["pose"], *info["shaft_set_mm"], *info["move_mm"], terminated,
                     truncated, info["travel_limited"]))
        done = terminated or truncated
    return rows


@pytest.mark.parametrize("travel_mm", [None, 0.3])
def test_policy_fmu_in_the_loop_plays_the_torch_episodes(shaft_run: Path, policy_fmu: Path,
                                                         travel_mm: float | None) -> None:
    torch_policy = load_policy(str(shaft_run))
    layout = torch_policy.layout
    scenario = load_default_scenario()
    if travel_mm is not None:  # the FMU keeps to the circle itself, and says so alike
        scenario = scenario.model_copy(update={"episode": scenario.episode.model_copy(
            update={"shaft_travel_max_mm": travel_mm})})
    plain = BoltPostureEnv(scenario, "shaft", history=layout.history, estimate=False)
    looped = BoltPostureEnv(scenario, "shaft", history=layout.history, estimate=False,
                            controller=str(policy_fmu))
    limited = 0
    try:
        for seed in (0, 7):
            want, got = _play(plain, torch_policy, seed), _play(looped, None, seed)
            assert len(want) == len(got)
            np.testing.assert_allclose(np.array(got, float), np.array(want, float),
                                       rtol=0, atol=1e-5)
            assert np.abs(np.array(want)[:, 6:8]).max() > 0.01  # the policy did move
            limited += sum(row[-1] for row in want)
    finally:
        plain.close()
        looped.close()
    assert (limited > 0) == (travel_mm is not None)


def _controller_mapping(path: Path, fmu: Path, tail: str) -> Path:
    """A controller mapping of the policy FMU's own names, ``tail`` appended."""
    path.write_text(
        f"role: controller\nfmu: {fmu}\n"
        "inputs:\n" + "".join(f"  {n}: {{variable: {n}}}\n" for n in (
            "theta_xz_deg", "theta_yz_deg", "s_x_mm", "s_y_mm"))
        + "outputs:\n  x_set_mm: {variable: x_set_mm}\n  y_set_mm: {variable: y_set_mm}\n"
        + tail)
    return path


def test_evaluate_with_the_policy_fmu_gives_the_torch_results(
        shaft_run: Path, policy_fmu: Path, tmp_path: Path) -> None:
    mapping = _controller_mapping(  # a controller swapped in by a mapping file
        tmp_path / "controller.yaml", policy_fmu,
        "episode_parameters:\n  sample_period_s: {variable: sample_period_s}\n")
    out = tmp_path / "eval"
    assert cli.main(["evaluate", "--policy", str(shaft_run), str(policy_fmu), str(mapping),
                     "--scenarios", str(SCENARIO), "--episodes", "2", "--out", str(out),
                     "--no-progress"]) == 0
    results = pd.read_parquet(out / "results.parquet")
    columns = [c for c in results.columns if c.startswith("final_")] + ["steps"]
    by_policy = {k: g.sort_values("episode")[columns].to_numpy(float)
                 for k, g in results.groupby("policy")}
    assert len(by_policy) == 3
    reference = by_policy.pop(shaft_run.name)
    for key, values in by_policy.items():
        np.testing.assert_allclose(values, reference, rtol=0, atol=1e-5, err_msg=key)
    assert cli.main(["report", str(out)]) == 0  # the report names each artefact
    html = (out / "report" / "report.html").read_text()
    assert f"controller:{policy_fmu.resolve()}:" in html and str(mapping) in html
    assert f"<code>{shaft_run / 'model.pt'}</code>" in html  # a run folder: its model.pt


# --------------------------------------------------------------------------- bad input
def _error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert cli.main(argv) == 2
    return capsys.readouterr().err


def test_a_controller_that_refuses_its_parameters_is_blamed_not_the_scenario(
        policy_fmu: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A controller mapping whose fixed parameter the FMU refuses when it initialises: the
    error names the mapping file (it named the scenario, which was not at fault)."""
    mapping = _controller_mapping(tmp_path / "controller.yaml", policy_fmu,
                                  "parameters:\n  sample_period_s: -1.0\n")
    err = _error(["evaluate", "--policy", str(mapping), "--scenarios", str(SCENARIO),
                  "--episodes", "1", "--workers", "0", "--out", str(tmp_path / "eval"),
                  "--no-progress"], capsys)
    assert err.startswith(f"error: {mapping}: the controller does not initialise in "
                          f"{SCENARIO} at the initial pose (theta_xz_deg "), err
    assert "controller: fmi2ExitInitializationMode returned Error" in err


def _run_with(shaft_run: Path, tmp_path: Path, **algo: object) -> Path:
    """A copy of the run whose model.pt records other algorithm settings."""
    run = tmp_path / "other-run"
    run.mkdir()
    (run / "config.json").write_bytes((shaft_run / "config.json").read_bytes())
    data = torch.load(shaft_run / "model.pt", weights_only=True)
    data["algo"] = {**data["algo"], **algo}
    torch.save(data, run / "model.pt")
    return run


@pytest.mark.parametrize(("change", "blocker"), [
    ({"action_type": "flat"}, "action type 'flat'"),
    ({"estimate": True}, "pose estimate"),
])
def test_fmu_export_of_a_run_it_cannot_express_names_what_blocks_it(
        shaft_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        change: dict[str, object], blocker: str) -> None:
    run = _run_with(shaft_run, tmp_path, **change)
    for flag in ("--fmu", "--ssp"):
        out = tmp_path / f"out.{flag[2:]}"
        err = _error(["export", str(run), flag, str(out)], capsys)
        assert str(run) in err and blocker in err and "Traceback" not in err
        assert not out.exists()


def test_export_errors_name_the_file_and_leave_nothing(
        shaft_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no-such-run"
    err = _error(["export", str(missing), "--fmu", str(tmp_path / "x.fmu")], capsys)
    assert f"{missing}: no such run folder" in err
    empty = tmp_path / "empty-run"
    empty.mkdir()
    err = _error(["export", str(empty), "--onnx", str(tmp_path / "x.onnx")], capsys)
    assert str(empty) in err and "model.pt" in err
    folder = tmp_path / "a-folder.onnx"
    folder.mkdir()
    err = _error(["export", str(shaft_run), "--onnx", str(folder)], capsys)
    assert str(folder) in err and "is a folder" in err
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    for target in (blocked / "x.fmu", Path("/proc/bolttwin-export.onnx")):
        err = _error(["export", str(shaft_run), "--fmu" if target.suffix == ".fmu"
                      else "--onnx", str(target)], capsys)
        assert str(target) in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "a-folder.onnx",
                                                          "empty-run"]


def test_export_flags_that_do_nothing_and_impossible_poses_are_errors(
        shaft_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Each is refused before anything is built or written."""
    run, ssp, onnx = str(shaft_run), str(tmp_path / "l.ssp"), str(tmp_path / "a.onnx")
    m8 = str(Path(__file__).resolve().parents[2] / "scenarios" / "m8_fine.yaml")
    cases = {
        ("--fmu", str(tmp_path / "p.fmu"), "--pose", "0", "0", "0", "0"):
            "--pose: applies to --ssp only, not to --fmu",
        ("--onnx", onnx, "--seed", "2"): "--seed: applies to --ssp only, not to --onnx",
        ("--onnx", onnx, "--scenario", m8):
            "--scenario: applies to --fmu and --ssp only, not to --onnx",
        ("--ssp", ssp, "--seed", "2", "--pose", "0", "0", "0", "0"): "--pose and --seed: give one",
        ("--ssp", ssp, "--seed", "-1"): "--seed -1: expected an integer >= 0",
        ("--ssp", ssp, "--pose", "nan", "0", "0", "0"):
            "--pose nan 0.0 0.0 0.0: expected four finite numbers",
        ("--ssp", ssp, "--pose", "10", "0", "0", "0"):
            f"--pose 10.0 0.0 0.0 0.0: the shank would cut the hole wall (scenario "
            f"{default_scenario_path()}: radial clearance 0.75 mm, max tilt 4.28915 deg)",
        ("--ssp", ssp, "--pose", "1", "1", "5", "0", "--scenario", m8):
            f"--pose 1.0 1.0 5.0 0.0: the shank would cut the hole wall (scenario {m8}: radial "
            "clearance 0.2 mm",
    }
    for args, message in cases.items():
        assert message in _error(["export", run, *args], capsys), args
    assert list(tmp_path.iterdir()) == []


def test_the_policy_fmu_starts_with_the_scenarios_parameters(
        shaft_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """``--fmu --scenario FILE``: the joint's parameters' start values are that scenario's
    (without it: the run's training scenario, or the default scenario's)."""
    import xml.etree.ElementTree as ET

    from agent import export
    from twin.env import controller_parameters
    from twin.scenario import load_scenario

    built: list[dict[str, bytes]] = []
    monkeypatch.setattr(export, "build_policy_fmu",
                        lambda files, write: built.append(files))  # no compiler needed
    m8 = Path(__file__).resolve().parents[2] / "scenarios" / "m8_fine.yaml"
    assert cli.main(["export", str(shaft_run), "--fmu", str(tmp_path / "p.fmu"),
                     "--scenario", str(m8)]) == 0
    assert cli.main(["export", str(shaft_run), "--fmu", str(tmp_path / "q.fmu")]) == 0
    # without --scenario: the run's own training scenario (it took the default's, an M12's,
    # for a run trained on another joint), said in a note; a library run: the default's
    import json
    import shutil
    import tempfile

    def trained_on(paths: list[Path], text: str | None = None) -> Path:
        run = Path(tempfile.mkdtemp(dir=tmp_path)) / "run"
        shutil.copytree(shaft_run, run)
        config = json.loads((run / "config.json").read_text())
        contents = {str(p): p.read_text() if text is None else text for p in paths}
        (run / "config.json").write_text(json.dumps(
            {**config, "scenario_paths": [str(p) for p in paths],
             "scenario_contents": contents}))
        return run

    capsys.readouterr()
    assert cli.main(["export", str(trained_on([m8])), "--fmu", str(tmp_path / "r.fmu")]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == (
        f"note: start values from the run's training scenario {m8} (--scenario FILE for "
        "another joint)")
    # a joint not known for sure: an error that says what to give (it took the default's)
    ask = "give --scenario FILE for the joint the FMU will run"
    moved = Path(shutil.copy(m8, tmp_path / "moved.yaml"))
    gone = trained_on([moved])
    moved.unlink()
    for run, problem in (
            (trained_on([m8, default_scenario_path()]), "the run trained on 2 scenarios "
             f"(one policy for all of them): {ask}"),
            (trained_on([m8], text="name: m8-fine\n"), f"the run's training scenario {m8} "
             f"has changed since the run read it: {ask}"),
            (gone, f"the run's training scenario {moved} is gone: {ask}")):
        assert cli.main(["export", str(run), "--fmu", str(tmp_path / "s.fmu")]) == 2
        assert problem in capsys.readouterr().err
    for files, scenario in zip(built, [load_scenario(m8), load_default_scenario(),
                                       load_scenario(m8)], strict=True):
        root = ET.fromstring(files["modelDescription.xml"])
        start = {v.get("name"): float(v.find("Real").get("start"))  # type: ignore[union-attr]
                 for v in root.iter("ScalarVariable") if v.get("causality") == "parameter"}
        assert start == controller_parameters(scenario)


def _slave(fmu: Path, folder: Path, **params: float) -> tuple[object, dict[str, int]]:
    """An instance of ``fmu`` unpacked into ``folder`` (a test's tmp_path: nothing is left
    in the system's temp dir), in initialisation mode with ``params`` set."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu), unzipdir=str(folder)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="t")
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    for name, value in params.items():
        slave.setReal([vrs[name]], [value])
    slave.enterInitializationMode()
    return slave, vrs


def test_policy_fmu_rejects_bad_parameters_and_inputs(policy_fmu: Path, tmp_path: Path
                                                      ) -> None:
    from fmpy.fmi1 import FMICallException  # FMPy raises it for FMI 2.0 calls too

    slave, _ = _slave(policy_fmu, tmp_path / "a", clearance_mm=-1.0)
    with pytest.raises(FMICallException):  # clearance must be > 0
        slave.exitInitializationMode()
    slave.freeInstance()
    slave, vrs = _slave(policy_fmu, tmp_path / "b")
    slave.exitInitializationMode()
    slave.setReal([vrs["theta_xz_deg"]], [float("nan")])
    with pytest.raises(FMICallException):
        slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
    slave.freeInstance()


def test_policy_fmu_state_restores_its_history(policy_fmu: Path, tmp_path: Path) -> None:
    slave, vrs = _slave(policy_fmu, tmp_path, sample_period_s=0.0)
    slave.exitInitializationMode()
    pose, out = [vrs[n] for n in FMU_INPUTS], [vrs["x_set_mm"], vrs["y_set_mm"]]

    def run(k0: int, n: int) -> list[list[float]]:
        rows = []
        for k in range(k0, k0 + n):
            slave.setReal(pose, [0.3 - 0.01 * k, -0.2, 0.1, 0.05 * k])
            slave.doStep(currentCommunicationPoint=0.01 * k, communicationStepSize=0.01)
            rows.append(slave.getReal(out))
        return rows

    run(0, 3)
    state = slave.getFMUstate()
    first = run(3, 4)
    slave.setFMUstate(state)
    assert run(3, 4) == first  # setpoint and frame/move history came back with the state
    slave.freeFMUstate(state)
    slave.freeInstance()
