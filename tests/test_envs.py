"""twin/DualFisheyeServo-v0: Gymnasium's checker, bit-for-bit seeded episodes, the reward and
termination rules, a random policy, and DHPVS as a policy converging from d1 starts in the house."""

import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from twin import methods  # noqa: E402
from twin.envs import ENV_ID, DualFisheyeServoEnv  # noqa: E402
from twin.envs.servo_env import fit_twist  # noqa: E402


@pytest.fixture(scope="module")
def analytic():
    env = gym.make(ENV_ID, scene="analytic", width=48, max_steps=25)
    yield env
    env.close()


@pytest.fixture(scope="module")
def house():
    env = DualFisheyeServoEnv("d1", width=48, renderer="tiny")
    yield env
    env.close()


@pytest.mark.parametrize("scene", ["analytic", None])
def test_gymnasium_env_checker_passes_without_a_warning(scene):
    env = gym.make(ENV_ID, scene=scene, width=48, max_steps=20)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")          # the checker reports soft problems as warnings
            check_env(env.unwrapped)
    finally:
        env.close()


def test_spaces(analytic):
    obs_space, act = analytic.observation_space, analytic.action_space
    assert obs_space["current"].shape == (2, 48, 48) and obs_space["current"].dtype == np.uint8
    assert obs_space["desired"] == obs_space["current"]
    assert act.shape == (6,) and np.array_equal(act.high, np.ones(6, np.float32)) and np.array_equal(act.low, -act.high)
    env = DualFisheyeServoEnv(scene="analytic", width=32, include_desired=False, max_linear_mps=0.5,
                              max_angular_rps=0.2)
    try:
        assert list(env.observation_space.spaces) == ["current"]
        assert np.allclose(env.action_space.high, [0.5] * 3 + [0.2] * 3)
    finally:
        env.close()


def test_a_twist_outside_the_box_keeps_its_direction():
    high = np.array([1.0] * 3 + [0.5] * 3)
    v = fit_twist([4.0, -1.0, 0.0, 0.0, 1.0, 0.0], high)
    assert np.allclose(v, [1.0, -0.25, 0.0, 0.0, 0.25, 0.0])
    assert np.array_equal(fit_twist([0.3, 0, 0, 0, -0.5, 0], high), [0.3, 0, 0, 0, -0.5, 0])
    with pytest.raises(ValueError, match="finite"):
        fit_twist([np.nan, 0, 0, 0, 0, 0], high)


def _episode(env, seed, steps=6):
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs["current"], obs["desired"], info["cost"], info["pose_error"]["t_mm"]]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        out += [obs["current"], reward, info["cond"], info["pose_error"]["r_deg"]]
        if terminated or truncated:
            break
    return out


def _same(a, b):
    return len(a) == len(b) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b))


def test_same_seed_same_episode_bit_for_bit(house):
    first = _episode(house, 11)
    other = _episode(house, 12)
    again = _episode(house, 11)
    assert _same(first, again) and not _same(first, other)
    fresh = DualFisheyeServoEnv("d1", width=48, renderer="tiny")
    try:
        assert _same(first, _episode(fresh, 11))
    finally:
        fresh.close()


def test_reset_draws_the_named_difficulty(house):
    for seed, name, (t_lo, t_hi), (r_lo, r_hi) in [(0, "d1", (0.0, 0.33), (0.0, 7.5)), (1, "d2", (0.33, 0.66), (7.5, 15)),
                                                   (2, "d3", (0.66, 1.0), (15.0, 22.5))]:
        _, info = house.reset(seed=seed, options={"difficulty": name})
        d = house.run_spec.displacement
        assert all(t_lo <= abs(x) <= t_hi for x in d.t_m) and all(r_lo <= abs(x) <= r_hi for x in d.thetau_deg)
        assert info["pose_error"]["t_norm_mm"] == pytest.approx(1000 * np.linalg.norm(d.t_m), rel=1e-6)
        p = house.cell.T_world_desired[:3, 3]
        assert 1.1 <= p[2] <= 1.5 and house.cell.scene.clearance(p) >= 0.5    # table1.yaml's poses
    with pytest.raises(ValueError, match="d1, d2, d3"):
        house.reset(seed=0, options={"difficulty": "d9"})


def test_random_policy_runs_to_the_step_budget(analytic):
    obs, info = analytic.reset(seed=3)
    assert info["cost"] > 0 and info["violation"] is None and np.isfinite(info["cond"])
    n, truncated, terminated = 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = analytic.step(0.05 * analytic.action_space.sample())
        assert obs in analytic.observation_space and np.isfinite(reward)
        n += 1
    assert truncated and not terminated and n == 25 and info["step"] == 25
    assert reward == pytest.approx(-info["cost"] / analytic.unwrapped._cost0)    # no terminal term


def test_violation_terminates_with_the_penalty(analytic):
    env = analytic.unwrapped
    env.reset(seed=0, options={"desired_pose": [2.6, 0.0, 1.3, 0.0, 0.0, 0.0], "displacement": [0.0] * 6})
    for _ in range(40):
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0, 0, 0, 0, 0], np.float32))
        if terminated:
            break
    assert terminated and not truncated and not info["is_success"]
    assert info["violation"]["kind"] == "workspace" and info["violation"]["detail"]["bound"] == "cell_box_x_max"
    assert reward == pytest.approx(-info["cost"] / env._cost0 - env.violation_penalty)


def test_dhpvs_as_a_policy_converges_from_d1_starts(house):
    """The paper's law computes the twist from the observation alone (desired and current images)."""
    env = house
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        servo = methods.get("dhpvs").build(env.rig.cameras, env.rig.T_flange_camera,
                                           list(obs["desired"].astype(np.float32)), env.run_spec.feature,
                                           env.run_spec.control)
        for _ in range(env.max_steps):
            obs, reward, terminated, truncated, info = env.step(servo.step(list(obs["current"].astype(np.float32))).v_rig)
            if terminated or truncated:
                break
        assert terminated and info["is_success"] and info["violation"] is None, info
        assert info["pose_error"]["t_norm_mm"] < 10.0 and info["pose_error"]["r_norm_deg"] < 1.0
        assert -(reward - env.success_bonus) < 0.1     # the cost fell below 10 % of its start


def test_a_run_file_episode_starts_at_its_start():
    env = DualFisheyeServoEnv(run={"experiment": "env-run", "scene": {"name": "analytic", "seed": 1},
                                   "plant": {"kind": "free", "desired_pose": {"t_m": [0.3, 0.2, 1.3],
                                                                              "thetau_deg": [0, 0, 0]}},
                                   "displacement": {"t_m": [0.1, 0, 0], "thetau_deg": [0, 0, 3]},
                                   "loop": {"max_iterations": 7}}, width=32, render_mode="rgb_array")
    try:
        assert env.max_steps == 7
        for seed in (0, 1):
            _, info = env.reset(seed=seed)
            assert info["pose_error"]["t_mm"] == pytest.approx([100.0, 0.0, 0.0], abs=1e-9)
            env.step(np.array([0.5, 0, 0, 0, 0, 0.5], np.float32))
        frame = env.render()
        assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
        _, info = env.reset(seed=0, options={"displacement": [0, 0.05, 0, 0, 0, 0]})   # by hand, desired kept
        assert info["pose_error"]["t_mm"] == pytest.approx([0.0, 50.0, 0.0], abs=1e-9)
        assert env.run_spec.plant.desired_pose.t_m == (0.3, 0.2, 1.3)
    finally:
        env.close()


def test_cost_and_cond_without_a_solve_and_with_the_self_mask_when_degenerate(analytic, monkeypatch):
    """A step reads cost and cond(L) from the lenses' normal equations (no twist solved), the
    loop's values; at a degenerate acquisition (texture-less) the cost still leaves out the robot's
    pixels, so the reward keeps its scale."""
    import dataclasses

    from twin.control import DegenerateInteraction

    env = analytic.unwrapped
    env.reset(seed=3)
    servo, acq = env._servo, env._acq
    ref = servo.step([a.image for a in acq])
    monkeypatch.setattr(servo, "step", lambda *a, **kw: pytest.fail("a solve to read cost and cond"))
    _, _, _, _, info = env.step(np.zeros(6))
    assert (env._measure(acq)) == (ref.cost, ref.cond)
    monkeypatch.undo()

    robot = np.zeros_like(acq[0].image, bool)
    robot[10:30, 10:30] = True
    flat = [dataclasses.replace(a, image=np.full_like(a.image, 90.0), robot_mask=robot) for a in acq]
    with pytest.raises(DegenerateInteraction):
        servo.step([a.image for a in flat], exclude=[a.robot_mask for a in flat])
    other = [dataclasses.replace(a, image=np.where(robot, 250.0, a.image).astype(np.float32)) for a in flat]
    masked, unmasked = env._measure(flat), env._measure([dataclasses.replace(a, robot_mask=None) for a in flat])
    assert env._measure(other) == masked and masked[0] < unmasked[0]
