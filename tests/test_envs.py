"""dm-control wrappers: the 21 tasks, drqv2's pixel pipeline, action repeat, states mode, seeding."""

import os

import numpy as np
import pytest

from agents.config import EnvConfig
from agents.envs import TASKS, Env, ensure_gl_backend, flatten_observation, set_render_threads


def test_the_21_tasks_of_the_paper_are_known() -> None:
    assert len(TASKS) == 21 and len(set(TASKS)) == 21
    assert {"walker_walk", "finger_turn_hard", "hopper_hop", "acrobot_swingup", "reacher_hard",
            "reach_duplo", "cup_catch", "quadruped_run"} <= set(TASKS)


def test_unknown_task_names_the_valid_ones() -> None:
    with pytest.raises(ValueError) as error:
        Env(EnvConfig(task="walker_fly", obs="states"), seed=0)
    message = str(error.value)
    assert "walker_fly" in message and "walker_walk" in message and "reach_duplo" in message


@pytest.mark.parametrize("task", TASKS)
def test_every_task_builds_resets_and_steps_in_states_mode(task: str) -> None:
    env = Env(EnvConfig(task=task, obs="states"), seed=3)
    first = env.reset()
    assert first.first and not first.last
    assert first.obs.dtype == np.float32 and first.obs.shape == env.obs_shape and env.obs_shape[0] > 0
    step = env.step(np.zeros(env.action_dim, np.float32))
    assert step.obs.shape == env.obs_shape and step.discount == 1.0 and np.isfinite(step.reward)
    env.close()


def test_pixels_are_drqv2s_stack_of_three_84x84_frames() -> None:
    env = Env(EnvConfig(task="walker_walk"), seed=0)
    first = env.reset()
    assert first.obs.shape == (9, 84, 84) and first.obs.dtype == np.uint8 and first.frame.shape == (3, 84, 84)
    # reset frame repeated
    assert all(np.array_equal(first.obs[3 * i:3 * i + 3], first.frame) for i in range(3))
    expected = env.physics.render(height=84, width=84, camera_id=0).transpose(2, 0, 1)
    assert np.array_equal(first.frame, expected)
    second = env.step(np.ones(env.action_dim, np.float32))
    third = env.step(-np.ones(env.action_dim, np.float32))
    assert np.array_equal(third.obs[:3], first.frame)  # oldest first, as drqv2's FrameStackWrapper
    assert np.array_equal(third.obs[3:6], second.frame) and np.array_equal(third.obs[6:], third.frame)
    assert not np.array_equal(second.frame, third.frame)


def test_quadruped_renders_from_camera_2() -> None:
    env = Env(EnvConfig(task="quadruped_walk", image_size=32), seed=0)
    frame = env.reset().frame
    assert np.array_equal(frame, env.physics.render(height=32, width=32, camera_id=2).transpose(2, 0, 1))
    assert not np.array_equal(frame, env.physics.render(height=32, width=32, camera_id=0).transpose(2, 0, 1))


def test_action_repeat_sums_rewards_and_rescales_actions() -> None:
    from dm_control import suite

    env = Env(EnvConfig(task="cheetah_run", obs="states", action_repeat=2), seed=7)
    raw = suite.load("cheetah", "run", task_kwargs={"random": 7}, visualize_reward=False)
    env.reset()
    raw.reset()
    rng = np.random.default_rng(0)
    for _ in range(20):
        action = rng.uniform(-1, 1, env.action_dim).astype(np.float32)
        step = env.step(action)
        raw_steps = [raw.step(action.astype(np.float64)) for _ in range(2)]
        assert step.reward == raw_steps[0].reward + raw_steps[1].reward
        assert np.array_equal(step.obs, flatten_observation(raw_steps[1].observation))


def test_episodes_are_1000_frames_never_terminal_and_can_be_truncated() -> None:
    env = Env(EnvConfig(task="cartpole_balance", obs="states"), seed=1)
    env.reset()
    steps, step = 0, None
    while step is None or not step.last:
        step = env.step(np.zeros(1, np.float32))
        steps += 1
        assert step.discount == 1.0
    assert steps == 500  # 1000 frames at action repeat 2
    short = Env(EnvConfig(task="cartpole_balance", obs="states", episode_frames=10), seed=1)
    short.reset()
    assert [short.step(np.zeros(1, np.float32)).last for _ in range(5)] == [False] * 4 + [True]


def test_random_state_round_trip_replays_the_same_resets() -> None:
    env = Env(EnvConfig(task="reacher_hard", obs="states"), seed=5)
    saved = env.random_state()
    first = env.reset().obs
    assert not np.array_equal(first, env.reset().obs)
    env.set_random_state(saved)
    assert np.array_equal(first, env.reset().obs)
    env.reseed(5)
    assert np.array_equal(first, env.reset().obs)  # the task's RandomState is all of the env's randomness


def test_reach_duplo_pixels_equal_drqv2s_front_close_observation() -> None:
    from dm_control import manipulation

    env = Env(EnvConfig(task="reach_duplo", episode_frames=2), seed=0)
    reference = manipulation.load("reach_duplo_vision", seed=0)  # what drqv2's dmc.py loads
    first = env.reset()
    assert first.obs.shape == (9, 84, 84) and first.obs.dtype == np.uint8
    assert np.array_equal(first.frame, reference.reset().observation["front_close"][0].transpose(2, 0, 1))
    step = env.step(np.zeros(env.action_dim, np.float32))
    assert step.last and np.isfinite(step.reward)


def _physics_render(env: Env) -> np.ndarray:
    """dm_control's own render of the env's camera (a new Camera and scene per call)."""
    size = env.config.image_size
    return env.physics.render(height=size, width=size, camera_id=env._camera).transpose(2, 0, 1)


@pytest.mark.parametrize("task", ["walker_walk", "quadruped_walk"])
def test_the_persistent_camera_gives_physics_render_pixels_bit_for_bit(task: str) -> None:
    env = Env(EnvConfig(task=task), seed=0)
    rng = np.random.default_rng(0)
    for _ in range(2):  # the suite's reset keeps the physics, so the camera is kept too
        assert np.array_equal(env.reset().frame, _physics_render(env))
        for _ in range(4):
            step = env.step(rng.uniform(-1, 1, env.action_dim).astype(np.float32))
            assert np.array_equal(step.frame, _physics_render(env))
            assert np.array_equal(env.render(), step.frame)  # rendering twice changes nothing
    renderer = env._renderer
    env.reset()
    assert env._renderer is renderer
    env.close()


def test_the_persistent_camera_follows_composer_recompiles() -> None:
    env = Env(EnvConfig(task="reach_duplo", episode_frames=2), seed=0)  # camera given by identifier string
    env.reset()
    first = env._renderer
    for _ in range(2):  # composer builds a new physics at every reset: the camera must follow it
        frame = env.reset().frame
        assert env._renderer is not first and env._renderer._physics is env.physics
        assert np.array_equal(frame, _physics_render(env))
        assert np.array_equal(env.step(np.zeros(env.action_dim, np.float32)).frame, _physics_render(env))
        first = env._renderer
    env.close()


@pytest.mark.parametrize("task", ["walker_walk", "cheetah_run"])
def test_fast_render_is_close_to_the_default(task: str) -> None:
    default = Env(EnvConfig(task=task), seed=0)
    fast = Env(EnvConfig(task=task, fast_render=True), seed=0)
    frames = [(default.reset().frame, fast.reset().frame)]
    rng = np.random.default_rng(0)
    for _ in range(6):
        action = rng.uniform(-1, 1, default.action_dim).astype(np.float32)
        for _ in range(4):
            a, b = default.step(action), fast.step(action)
        frames.append((a.frame, b.frame))
    differences = [np.abs(a.astype(np.float64) - b).mean() for a, b in frames]
    # mean absolute difference in 0..255 pixel units (bench/agent.py reports it): edges, shadow texels
    assert 0 < np.mean(differences) < 2.0 and max(differences) < 3.0


def test_fast_render_is_deterministic() -> None:
    envs = [Env(EnvConfig(task="walker_walk", fast_render=True), seed=1) for _ in range(2)]
    assert np.array_equal(envs[0].reset().frame, envs[1].reset().frame)
    rng = np.random.default_rng(1)
    for _ in range(5):
        action = rng.uniform(-1, 1, envs[0].action_dim).astype(np.float32)
        first, second = (env.step(action).frame for env in envs)
        assert np.array_equal(first, second) and np.array_equal(envs[0].render(), first)


def test_gl_backend_respects_the_caller(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setenv("LP_NUM_THREADS", "2")
    assert ensure_gl_backend() == "osmesa" and os.environ["MUJOCO_GL"] == "osmesa"
    assert os.environ["LP_NUM_THREADS"] == "2"  # llvmpipe's threads: the caller's choice wins
    monkeypatch.delenv("LP_NUM_THREADS")
    ensure_gl_backend()
    assert os.environ["LP_NUM_THREADS"] == "0"  # else render in the calling thread
    monkeypatch.delenv("MUJOCO_GL")
    assert ensure_gl_backend() in ("egl", "osmesa")


def test_render_threads_are_the_runs_cpus_unless_the_caller_chose(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    set_render_threads(3)
    assert os.environ["LP_NUM_THREADS"] == "3"
    monkeypatch.delenv("LP_NUM_THREADS")
    set_render_threads(1)
    assert os.environ["LP_NUM_THREADS"] == "0"  # one CPU: the calling thread renders
    monkeypatch.setenv("LP_NUM_THREADS", "5")
    set_render_threads(2)
    assert os.environ["LP_NUM_THREADS"] == "5"
