"""The BoltPosture-v1 environment: Gymnasium contract, determinism, action maths, the
scale-free observation, acceptance, episode ends, several scenarios, FMU = in-process."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import twin  # noqa: F401  (registers BoltPosture-v1)
from twin.actions import ROTATE, TRANSLATE, TREE_ACTIONS
from twin.controllers import geometric_action
from twin.env import ENV_ID, BoltPostureEnv, make_env
from twin.kinematics import Pose
from twin.scenario import Scenario, load_default_scenario, load_scenario

SCENARIO = load_default_scenario()


def with_episode(scenario: Scenario, **episode: object) -> Scenario:
    return scenario.model_copy(update={"episode": scenario.episode.model_copy(update=episode)})


def noise_free(scenario: Scenario) -> Scenario:
    return scenario.model_copy(update={"sensing": scenario.sensing.model_copy(
        update={"vision_noise_mm": 0.0, "vision_noise_deg": 0.0})})


@pytest.fixture(scope="module")
def fmu_env(fmu_dir):  # type: ignore[no-untyped-def]
    env = BoltPostureEnv(action_type="tree", plant="fmu")
    yield env
    env.close()


@pytest.mark.parametrize("action_type", ["tree", "flat", "shaft"])
def test_check_env_passes_without_warnings(action_type: str) -> None:
    env = BoltPostureEnv(action_type=action_type, plant="inprocess", history=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)


def test_check_env_on_the_fmu_plant(fmu_env: BoltPostureEnv) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(fmu_env, skip_render_check=True)


def test_registered_without_a_wrapper_horizon() -> None:
    env = gym.make(ENV_ID, plant="inprocess")
    assert env.spec is not None and env.spec.max_episode_steps is None  # the env truncates
    env.close()


def rollout(env: BoltPostureEnv, seed: int, steps: int = 8) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(steps):
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        out.append(np.concatenate([obs, [reward], info["pose"]]))
        if term or trunc:
            break
    return out


def test_same_seed_same_trajectory(fmu_env: BoltPostureEnv) -> None:
    a, b = rollout(fmu_env, 3), rollout(fmu_env, 3)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    c = rollout(fmu_env, 4)
    assert not np.array_equal(a[0], c[0])


def whole_episode(env: BoltPostureEnv, seed: int, policy: str) -> list[tuple[object, ...]]:
    """Every step's observation, reward, ends and info of one episode: the geometric
    controller, or uniform random tree actions (hard pushes into the wall)."""
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    steps: list[tuple[object, ...]] = []
    while True:
        action = (geometric_action(env.layout.best_estimate(obs), env.layout.context(obs))
                  if policy == "geometric" else env.action_space.sample())
        obs, reward, term, trunc, info = env.step(action)
        steps.append((obs.tolist(), reward, term, trunc, tuple(info["pose"]),
                      tuple(info["shaft_mm"]), info["wall_force_n"], info.get("failure")))
        if term or trunc:
            return steps


@pytest.mark.parametrize(("policy", "seeds"), [("geometric", (0, 1)), ("random", (0, 1, 2))])
def test_fmu_plant_equals_in_process_plant(fmu_env: BoltPostureEnv, policy: str,
                                           seeds: tuple[int, ...]) -> None:
    """The C servo FMU and the bolt FMU through the master give the in-process servo
    reference and bolt model's episodes to the bit. Random pushes make contact amplify any
    last-bit difference (the plant handing the bolt (k + 1) h instead of the master's
    t_k + h diverged within a few steps), so equality is asserted, not a tolerance."""
    inproc = BoltPostureEnv(action_type="tree", plant="inprocess")
    try:
        for seed in seeds:
            assert whole_episode(fmu_env, seed, policy) == whole_episode(inproc, seed, policy)
    finally:
        inproc.close()


# --------------------------------------------------------------------------- actions
def test_lever_tree_actions_map_to_lever_moves_per_root() -> None:
    env = BoltPostureEnv(with_episode(SCENARIO, rotation_model="lever"), plant="inprocess")
    env.reset(seed=0)
    ep, lever = SCENARIO.episode, env.context.lever_mm
    s, r = ep.max_shaft_move_mm, ep.max_tilt_step_deg
    m = np.array([0.5, -0.25], np.float32)
    rot = [lever * math.tan(math.radians(v * r)) for v in m]
    assert TREE_ACTIONS[1] == ("M_y", "T_y")
    np.testing.assert_allclose(env.shaft_move_mm({"path": 1, "magnitude": m}), [rot[0], m[1] * s],
                               rtol=1e-6)
    np.testing.assert_allclose(env.shaft_move_mm({"path": TRANSLATE, "magnitude": m}), m * s,
                               rtol=1e-6)
    np.testing.assert_allclose(env.shaft_move_mm({"path": ROTATE, "magnitude": m}),
                               np.clip(rot, -s, s), rtol=1e-6)
    with pytest.raises(ValueError, match="path"):
        env.shaft_move_mm({"path": 7, "magnitude": m})


def test_contact_tree_actions_use_the_model_on_the_estimate() -> None:
    env = BoltPostureEnv(noise_free(SCENARIO), plant="inprocess")
    env.reset(seed=0, options={"pose": (1.5, -0.5, 0.1, 0.2)})
    kin, est = env.context.kinematics(), env.estimator.pose
    assert est == pytest.approx((1.5, -0.5, 0.1, 0.2))  # noise off: the frame is the pose
    s, r = SCENARIO.episode.max_shaft_move_mm, SCENARIO.episode.max_tilt_step_deg
    m = np.array([-0.3, 0.1])
    asked = np.array(kin.rotation_move(est, (m[0] * r, m[1] * r)))
    scale = min(1.0, s / np.max(np.abs(asked)))  # one straight segment of the planned move
    np.testing.assert_allclose(env.shaft_move_mm({"path": ROTATE, "magnitude": m}),
                               asked * scale, rtol=1e-9)
    np.testing.assert_allclose(env.shaft_move_mm({"path": TRANSLATE, "magnitude": m}),
                               kin.translation_move(est, (m[0] * s, m[1] * s)), rtol=1e-9)


def test_flat_action_is_the_sum_of_the_six_primitives() -> None:
    env = BoltPostureEnv(with_episode(SCENARIO, rotation_model="lever"), action_type="flat",
                         plant="inprocess")
    env.reset(seed=0)
    lever = env.context.lever_mm
    a = np.array([0.1, -0.2, 0.3, -0.4, 0.5, 0.6], np.float32)  # a_x a_y M_x M_y T_x T_y
    s, r = SCENARIO.episode.max_shaft_move_mm, SCENARIO.episode.max_tilt_step_deg
    dx = 0.1 * s + lever * math.tan(math.radians(-0.4 * r)) + 0.5 * s
    dy = -0.2 * s + lever * math.tan(math.radians(0.3 * r)) + 0.6 * s
    np.testing.assert_allclose(env.shaft_move_mm(a), np.clip([dx, dy], -s, s), rtol=1e-6)


# --------------------------------------------------------------------------- observation
def test_the_observation_is_scale_free_and_decodes() -> None:
    pose = (1.0, -0.5, 0.3, -0.1)
    for path in ("scenarios/default.yaml", "scenarios/m16_coarse_gasket.yaml"):
        scenario = noise_free(load_scenario(path))
        env = BoltPostureEnv(scenario, plant="inprocess", history=2)
        c, t = env.geometry.radial_clearance_mm, env.geometry.max_tilt_deg
        obs, _ = env.reset(seed=0, options={"pose": pose})
        scaled = np.array([pose[0] / t, pose[1] / t, pose[2] / c, pose[3] / c])
        np.testing.assert_allclose(obs[0:4], scaled, rtol=1e-6)  # the estimate
        np.testing.assert_allclose(obs[8:12], scaled, rtol=1e-6)  # the newest frame
        assert np.all(obs[12:20] == 0.0)  # no second frame, no move yet
        assert env.layout.context(obs).clearance_mm == pytest.approx(c, rel=1e-6)
        assert env.layout.best_estimate(obs) == pytest.approx(pose, rel=1e-5)
        m = np.array([0.2, -0.1], np.float32)
        obs, *_ = env.step({"path": TRANSLATE, "magnitude": m})
        np.testing.assert_allclose(obs[12:16], scaled, rtol=1e-6)  # the older frame
        np.testing.assert_allclose(obs[16:18], m, rtol=1e-5)  # the move / max move
        assert np.all(obs[18:20] == 0.0)
        env.close()


def test_the_estimate_beats_the_raw_frame() -> None:
    env = BoltPostureEnv(SCENARIO, plant="inprocess")
    raw, est = [], []
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(geometric_action(
                env.layout.best_estimate(obs), env.layout.context(obs)))
            done = term or trunc
            raw.append(np.abs(np.subtract(info["frame"], info["pose"]))[2:])
            est.append(np.abs(np.subtract(info["estimate"], info["pose"]))[2:])
    assert np.mean(est) < 0.7 * np.mean(raw)
    env.close()


# --------------------------------------------------------------------------- episode ends
def test_an_upright_centred_bolt_succeeds_at_once() -> None:
    env = BoltPostureEnv(action_type="shaft", plant="inprocess")
    env.reset(seed=0, options={"pose": (0.05, -0.05, 0.05, 0.02)})
    _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert terminated and not truncated and info["success"] and info["failure"] is None
    assert -0.01 < reward <= 0.0  # adaptive reward: ~0 at the goal


def test_measured_acceptance_waits_for_the_estimate() -> None:
    scenario = with_episode(SCENARIO, acceptance="measured")
    env = BoltPostureEnv(scenario, action_type="shaft", plant="inprocess")
    env.reset(seed=0, options={"pose": (0.0, 0.0, 0.02, 0.0)})  # in tolerance from the start
    steps, done, info = 0, False, {}
    while not done:
        _, _, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        steps += 1
        done = terminated or truncated
    # One frame has sigma 0.1 mm: 0.02 + 2 x 0.1 > 0.15, so it takes several frames.
    assert info["accepted"] and info["success"] and steps >= 3
    sd = info["estimate_sd"]
    assert math.hypot(*info["estimate"][2:]) + 2.0 * max(sd[2], sd[3]) <= 0.15


def test_a_false_accept_is_a_failure_of_its_own() -> None:
    scenario = with_episode(noise_free(SCENARIO), acceptance="measured")
    scenario = scenario.model_copy(update={"sensing": scenario.sensing.model_copy(
        update={"vision_bias_mm": 0.2})})  # a camera off by 0.2 mm: the station is fooled
    env = BoltPostureEnv(scenario, action_type="shaft", plant="inprocess")
    env.reset(seed=0, options={"pose": (0.0, 0.0, -0.2, -0.2)})  # seen as (0, 0)
    _, reward, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert terminated and info["accepted"] and not info["success"]
    assert info["failure"] == "false_accept"
    assert reward < -SCENARIO.episode.max_steps + 2  # as costly as any failure


def test_pushing_into_the_wall_jams() -> None:
    env = BoltPostureEnv(action_type="shaft", plant="inprocess")
    env.reset(seed=0, options={"pose": (0.0, 0.0, 0.5, 0.0)})
    for _ in range(5):
        _, reward, terminated, _, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and not info["success"]
    assert info["failure"] in {"jam", "socket_slip"}
    assert reward < -SCENARIO.episode.max_steps + 10  # failing costs the remaining steps


def test_the_env_truncates_at_max_steps_itself() -> None:
    env = BoltPostureEnv(with_episode(SCENARIO, max_steps=7), action_type="shaft",
                         plant="inprocess")
    env.reset(seed=1, options={"pose": (1.0, 0.5, 0.1, 0.1)})
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        steps += 1
        assert not terminated
    assert steps == 7
    env.close()


def with_sensing(scenario: Scenario, **sensing: object) -> Scenario:
    return scenario.model_copy(update={"sensing": scenario.sensing.model_copy(update=sensing)})


@pytest.mark.parametrize("frames", [1, 16])
def test_averaged_frames_cut_the_noise_by_their_square_root(frames: int) -> None:
    scenario = with_sensing(SCENARIO, frames_averaged=frames, vision_bias_mm=0.05)
    env = BoltPostureEnv(scenario, plant="inprocess")
    pose = (0.5, -0.3, 0.2, -0.1)
    errors = []
    for seed in range(300):
        _, info = env.reset(seed=seed, options={"pose": pose})
        errors.append(np.subtract(info["frame"], info["pose"]))
    errors = np.array(errors)
    sigma = np.array([0.05, 0.05, 0.1, 0.1]) / math.sqrt(frames)
    # 300 draws: the sample deviation is within 10 % (about 2.5 standard errors)
    np.testing.assert_allclose(errors.std(axis=0), sigma, rtol=0.1)
    np.testing.assert_allclose(errors[:, 2:].mean(axis=0), 0.05, atol=3 * sigma[2] / 17)
    # what the station is told and what its filter assumes: the averaged frame's noise
    assert (env.context.noise_mm, env.context.noise_deg) == pytest.approx((sigma[2], sigma[0]))
    assert (env.estimator.sigma_mm, env.estimator.sigma_deg) == pytest.approx(
        (sigma[2], sigma[0]))
    env.close()


#: Vision frames of the default env, seed 11, geometric controller, as recorded at commit
#: 464dc7c (before ``frames_averaged`` existed) on the FMU plant. (The in-process plant
#: recorded them until it was made equal to the FMU plant to the bit: its last two frames
#: then differed in the last digits.)
FRAMES_SEED_11 = [
    (0.9786464725175441, -0.0014252942876071678, 0.4195819094385427, -0.00816625972475634),
    (0.9656615759917119, 0.03355470892065953, -0.26896707146380877, -0.05922774661301144),
    (-0.07594938624477406, 0.10441559718068569, -0.6593935456713521, 0.025658575546802013),
    (0.09588399786413246, 0.10911505174497858, -0.08034506422218511, 0.0365879610932304)]


def test_one_frame_keeps_the_episodes_of_before() -> None:
    env = BoltPostureEnv(with_sensing(SCENARIO, frames_averaged=1), plant="inprocess")
    obs, info = env.reset(seed=11)
    frames = [info["frame"]]
    for _ in range(3):
        obs, _, _, _, info = env.step(geometric_action(env.layout.best_estimate(obs),
                                                       env.context))
        frames.append(info["frame"])
    assert frames == FRAMES_SEED_11  # to the last bit
    env.close()


def test_setpoints_stay_on_the_travel_circle_and_say_so() -> None:
    # Travel 0.5 mm; the default joint's full-scale shaft move is 0.6 mm per axis.
    env = BoltPostureEnv(with_episode(SCENARIO, shaft_travel_max_mm=0.5), action_type="shaft",
                         plant="inprocess")
    env.reset(seed=0, options={"pose": (0.0, 0.0, 0.0, 0.0)})
    _, _, _, _, info = env.step(np.array([0.25, -0.25], np.float32))  # 0.21 mm out
    assert not info["travel_limited"]
    assert info["shaft_set_mm"] == pytest.approx((0.15, -0.15))
    _, _, _, _, info = env.step(np.array([-1.0, -1.0], np.float32))  # to (-0.45, -0.75)
    assert info["travel_limited"]
    scale = 0.5 / math.hypot(0.45, 0.75)  # scaled back radially onto the circle
    assert info["shaft_set_mm"] == pytest.approx((-0.45 * scale, -0.75 * scale))
    assert info["move_mm"] == pytest.approx((-0.45 * scale - 0.15, -0.75 * scale + 0.15))
    _, _, _, _, info = env.step(np.array([0.5, 0.0], np.float32))  # back inside
    assert not info["travel_limited"]
    env.reset(seed=0)
    assert not env._info(env._last)["travel_limited"]  # a reset clears it
    env.close()


def test_reward_mechanism_by_name_and_the_move_cost() -> None:
    env = BoltPostureEnv(with_episode(SCENARIO, reward="sparse"), action_type="shaft",
                         plant="inprocess")
    env.reset(seed=0, options={"pose": (1.0, 0.0, -0.2, 0.0)})
    _, reward, terminated, _, _ = env.step(np.zeros(2, np.float32))
    assert reward == 0.0 and not terminated
    costly = BoltPostureEnv(with_episode(SCENARIO, reward="sparse", move_cost=0.05),
                            action_type="shaft", plant="inprocess")
    costly.reset(seed=0, options={"pose": (1.0, 0.0, -0.2, 0.0)})
    _, reward, _, _, _ = costly.step(np.zeros(2, np.float32))
    assert reward == pytest.approx(-0.05)


# --------------------------------------------------------------------------- scenarios
def test_one_env_draws_every_scenario_and_can_be_told_which() -> None:
    paths = ["scenarios/default.yaml", "scenarios/m8_fine.yaml", "scenarios/m16_coarse_gasket.yaml"]
    env = make_env(paths, plant="inprocess")
    seen = {env.reset(seed=seed)[1]["scenario_index"] for seed in range(20)}
    assert seen == {0, 1, 2}
    obs, info = env.reset(seed=0, options={"scenario": 2})
    assert info["scenario"] == "m16-coarse-gasket" and obs.shape == env.observation_space.shape
    assert env.unwrapped.max_steps == 50
    with pytest.raises(ValueError, match="scenario"):
        env.reset(options={"scenario": 3})
    env.close()


def test_bad_arguments_get_clear_errors() -> None:
    with pytest.raises(ValueError, match="action_type"):
        BoltPostureEnv(action_type="joystick", plant="inprocess")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="plant"):
        BoltPostureEnv(plant="abacus")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="history"):
        BoltPostureEnv(plant="inprocess", history=0)
    with pytest.raises(ValueError, match="at least one"):
        BoltPostureEnv([], plant="inprocess")
    env = BoltPostureEnv(plant="inprocess")
    with pytest.raises(ValueError, match="hole wall"):
        env.reset(options={"pose": (4.0, 0.0, 0.0, 0.0)})
    with pytest.raises(RuntimeError, match="before reset"):
        BoltPostureEnv(plant="inprocess").step({"path": 0, "magnitude": np.zeros(2)})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="magnitude"):
        env.step({"path": 0, "magnitude": np.zeros(1)})
    assert Pose(*env.estimator.pose)  # still usable


def test_the_observation_encodes_like_numpy_element_wise() -> None:
    """``ObservationLayout.encode`` in plain floats: the reference is the NumPy
    formulation it replaced (missing frames and moves are zeros)."""
    from twin.observation import OBS_BOUND, ObservationLayout

    env = BoltPostureEnv(plant="inprocess")
    ctx, rng = env.context, np.random.default_rng(1)
    scales = ctx.pose_scales()
    for history, n_frames in ((1, 1), (3, 2), (3, 3), (2, 0)):
        layout = ObservationLayout(history)
        frames = [Pose(*rng.normal(0, 1, 4)) for _ in range(n_frames)]
        moves = [tuple(rng.normal(0, 0.2, 2)) for _ in range(max(n_frames - 1, 0))]
        est, sd = Pose(*rng.normal(0, 1, 4)), rng.uniform(0, 1, 4)
        want = np.zeros(layout.size)
        want[0:4], want[4:8] = np.asarray(est) / scales, sd / scales
        for k, f in enumerate(frames):
            want[8 + 4 * k: 12 + 4 * k] = np.asarray(f) / scales
        for k, m in enumerate(moves):
            at = 8 + 4 * history + 2 * k
            want[at: at + 2] = np.asarray(m) / ctx.max_move_mm
        want[8 + 6 * history:] = ctx.encode()
        want = np.clip(want, -OBS_BOUND, OBS_BOUND).astype(np.float32)
        got = layout.encode(ctx, frames, moves, est, sd)
        assert got.dtype == np.float32 and np.array_equal(got, want)


def test_bad_reset_options_and_actions_are_errors_that_say_what_was_expected() -> None:
    """A typo'd option drew a random pose without a word; a NaN pose was called a wall cut;
    a pose of two numbers and a list given to a tree env were raw TypeErrors; a NaN action
    reached the servo and ended the episode as a plant error."""
    env = BoltPostureEnv(SCENARIO, action_type="tree", plant="inprocess")
    try:
        with pytest.raises(ValueError, match=r"options \['posee'\]: not a reset option; "
                                             r"expected pose, scenario"):
            env.reset(seed=0, options={"posee": (0.5, 0.0, 0.1, 0.0)})
        for pose in ((math.nan, 0.0, 0.0, 0.0), (1.0, 2.0), "pose", None, "0000",
                     {0.1: 0, 0.2: 0, 0.3: 0, 0.4: 0}, {0.1, 0.2, 0.3, 0.4}, (0.1, 0, 0, "0")):
            with pytest.raises(ValueError, match=r"options\['pose'\] = .*: expected four "
                                                 r"finite numbers \(theta_xz_deg, "):
                env.reset(seed=0, options={"pose": pose})
        for options, message in (([1], r"options = \[1\]: expected a dict"),
                                 ({"scenario": None}, r"options\['scenario'\] = None: "
                                                      r"expected an integer 0\.\.0")):
            with pytest.raises(ValueError, match=message):
                env.reset(seed=0, options=options)
        env.reset(seed=0, options={"pose": np.array([0.5, 0.0, 0.1, 0.0])})
        for action, message in (
                ({"path": 0, "magnitude": np.array([0.5, math.nan], np.float32)},
                 r"tree magnitude action .*: not finite; expected 2 numbers"),
                ([0.1, 0.2], r"tree action \[0\.1, 0\.2\]: expected a dict with 'path' "),
                ({"path": 0, "magnitude": "big"}, r"tree magnitude action 'big': expected 2 "
                                                  r"numbers"),
                # NumPy would read these as numbers: a string, a bool, a float path
                ({"path": 0, "magnitude": ["0.1", "0.2"]}, r"expected 2 numbers"),
                ({"path": 0, "magnitude": [True, False]}, r"expected 2 numbers"),
                *(({"path": p, "magnitude": [0.1, 0.1]}, r"tree action path = .*: expected an "
                   r"integer 0\.\.3") for p in (None, math.inf, 1.7, "2", True, 4, -1))):
            with pytest.raises(ValueError, match=message):
                env.step(action)
        *_, info = env.step({"path": np.array([0]), "magnitude": [0.1, 0.1]})  # a sampler's
        assert info["failure"] is None  # the episode went on after the refused actions
    finally:
        env.close()
    shaft = BoltPostureEnv(SCENARIO, action_type="shaft", plant="inprocess")
    try:
        shaft.reset(seed=0)
        with pytest.raises(ValueError, match=r"shaft action .*: not finite"):
            shaft.step(np.array([math.inf, 0.0], np.float32))
    finally:
        shaft.close()
