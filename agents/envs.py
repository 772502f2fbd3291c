"""dm-control environments as the agent sees them: drqv2's `dmc.py` wrappers, written for this loop.

Pixels mode is drqv2's: 84x84 RGB from camera 0 (camera 2 for quadruped), frame stack 3 (the
stack starts as the first frame repeated), action repeat 2 with the reward summed over repeats,
actions in [-1, 1] rescaled to the task's bounds. States mode flattens the task's proprioceptive
observation dict into one float32 vector (no stack). Episodes are the task's own (1000 frames for
the suite, 250 for reach_duplo as in the reference) and never terminal (discount 1).

`Env.step` returns both the stacked observation (for the agent) and the newest single frame (for
the replay, which stores each frame once). The env's randomness lives in one
`np.random.RandomState` (the task's), which the loop reseeds and checkpoints at episode boundaries.
"""

from __future__ import annotations

import ctypes.util
import os
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.config import EnvConfig, ObsMode

SUITE_TASKS: tuple[str, ...] = (
    "acrobot_swingup", "cartpole_balance", "cartpole_balance_sparse", "cartpole_swingup",
    "cartpole_swingup_sparse", "cheetah_run", "cup_catch", "finger_spin", "finger_turn_easy",
    "finger_turn_hard", "hopper_hop", "hopper_stand", "pendulum_swingup", "quadruped_run",
    "quadruped_walk", "reacher_easy", "reacher_hard", "walker_run", "walker_stand", "walker_walk",
)
MANIPULATION_TASKS: tuple[str, ...] = ("reach_duplo",)
TASKS: tuple[str, ...] = SUITE_TASKS + MANIPULATION_TASKS  # the 21 tasks of the paper's appendix table

# Fast render (opt-in, EnvConfig.fast_render): Mesa's llvmpipe spends most of an 84x84 frame on
# vertices, so the built-in shapes get coarser meshes; shadows, reflections and the skybox stay.
# bench/README-agent-speed.md lists what was measured.
FAST_SHADOW_SIZE = 256  # shadow map side (dm-control default 2048); offsamples 0 (default 4)
FAST_NUM_SLICES = 16  # slices of the built-in spheres, capsules, cylinders (default 28)
FAST_NUM_STACKS = 8  # their stacks (default 16)


def ensure_gl_backend() -> str:
    """Respect the caller's MUJOCO_GL; otherwise pick EGL, else OSMesa (both render without a display).

    Without a GPU both are Mesa's llvmpipe. Unless the caller (or `set_render_threads`) set
    LP_NUM_THREADS, llvmpipe renders in the calling thread (LP_NUM_THREADS=0). Like MUJOCO_GL, this
    only works before dm_control (and so Mesa) is first imported, which is why Env calls this before
    loading a task.
    """
    if "MUJOCO_GL" not in os.environ:
        if ctypes.util.find_library("EGL"):
            os.environ["MUJOCO_GL"] = "egl"
        elif ctypes.util.find_library("OSMesa"):
            os.environ["MUJOCO_GL"] = "osmesa"
    if os.environ.get("MUJOCO_GL") in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
        os.environ.setdefault("LP_NUM_THREADS", "0")
    return os.environ.get("MUJOCO_GL", "")


def set_render_threads(cpus: int) -> None:
    """llvmpipe renders with the run's CPUs, as torch computes with them, unless the caller chose.

    A default-quality frame is mostly its 2048x2048 shadow map, which llvmpipe splits into tiles over
    its threads: on 2 idle cores 2 threads render cartpole in ~12 ms against ~16 ms in the calling
    thread (bench/README-agent-speed.md). One CPU renders in the calling thread (a thread of its own
    gains nothing there). Pixels are the same either way. Call before the first env is made.
    """
    os.environ.setdefault("LP_NUM_THREADS", str(cpus) if cpus > 1 else "0")


def check_task(task: str) -> None:
    """Raise a ValueError naming the valid tasks for an unknown one."""
    if task not in TASKS:
        raise ValueError(f"env.task: unknown task {task!r}; expected one of {', '.join(TASKS)}")


class NonFiniteAction(ValueError):
    """An action with a NaN or infinite component: the agent diverged (MuJoCo would refuse it with a
    PhysicsError). DrQ-v2's loop and agents/plugin.py end the run `diverged` on it, not retried."""

    def __init__(self, value: float) -> None:
        super().__init__(f"the agent's action is not finite ({value}): the agent diverged")
        self.value = value


@dataclass(frozen=True, slots=True)
class Step:
    """One agent step: `obs` is what the agent sees, `frame` the newest single frame (or state)."""

    obs: np.ndarray
    frame: np.ndarray
    reward: float
    discount: float
    first: bool
    last: bool


class Env:
    """A dm-control task with drqv2's wrappers (action repeat, [-1, 1] actions, pixels, frame stack)."""

    def __init__(self, config: EnvConfig, seed: int) -> None:
        check_task(config.task)
        ensure_gl_backend()
        self.config = config
        self._pixels = config.obs == ObsMode.pixels
        self._stack: deque[np.ndarray] = deque(maxlen=config.frame_stack if self._pixels else 1)
        self._env, self._random, self._camera = _load(config, seed)
        self._renderer: Any = None  # a dm_control Camera, made at the first render (see `render`)
        self._renderer_model: Any = None  # the compiled model it was made for
        spec = self._env.action_spec()
        self._scale = (spec.maximum - spec.minimum) / 2.0
        self._offset = spec.minimum + self._scale
        self.action_dim = int(spec.shape[0])
        self._frames = 0
        self.total_frames = 0  # frames stepped over the env's life (for frames per second)
        self.frame_shape = self._frame_shape()
        stack = self._stack.maxlen or 1
        self.obs_shape = (self.frame_shape[0] * stack, *self.frame_shape[1:])

    # --- the dm_env-like interface the loop uses ---
    def reset(self) -> Step:
        self._frames = 0
        frame = self._observe(self._env.reset())
        for _ in range(self._stack.maxlen or 1):
            self._stack.append(frame)
        return Step(self._stacked(), frame, 0.0, 1.0, True, False)

    def step(self, action: np.ndarray) -> Step:
        """Repeat `action` config.action_repeat times; the reward is summed, as drqv2's wrapper does.

        A non-finite action raises NonFiniteAction before it reaches the physics (and changes nothing)."""
        scaled = self._scale * np.asarray(action, dtype=np.float64) + self._offset
        if not np.isfinite(scaled).all():
            raise NonFiniteAction(float(scaled[~np.isfinite(scaled)].flat[0]))
        reward, discount = 0.0, 1.0
        for _ in range(self.config.action_repeat):
            time_step = self._env.step(scaled)
            self._frames += 1
            self.total_frames += 1
            reward += (time_step.reward or 0.0) * discount
            discount *= time_step.discount
            last = time_step.last() or self._truncated()
            if last:
                break
        frame = self._observe(time_step)
        self._stack.append(frame)
        return Step(self._stacked(), frame, float(reward), float(discount), False, bool(last))

    # --- randomness (the task's RandomState), for seed-stream switches and checkpoints ---
    def reseed(self, seed: int) -> None:
        self._random.seed(seed)

    def random_state(self) -> dict[str, Any]:
        name, keys, pos, has_gauss, cached = self._random.get_state(legacy=True)
        return {"name": str(name), "keys": np.asarray(keys).astype(np.int64), "pos": int(pos),
                "has_gauss": int(has_gauss), "cached_gaussian": float(cached)}

    def set_random_state(self, state: dict[str, Any]) -> None:
        keys = np.asarray(state["keys"], dtype=np.int64).astype(np.uint32)
        self._random.set_state((state["name"], keys, int(state["pos"]), int(state["has_gauss"]),
                                float(state["cached_gaussian"])))

    @property
    def physics(self) -> Any:
        return self._env.physics

    def render(self) -> np.ndarray:
        """The newest frame as the agent sees it: (3, size, size) uint8 from the task's camera.

        The pixels are exactly `physics.render(size, size, camera_id)`'s, but dm_control's
        `Physics.render` builds a new `Camera` (and allocates a new `MjvScene`) on every call; we keep
        one per env and rebuild it only when the physics or its compiled model is replaced (composer
        tasks recompile a new physics at every reset; the suite's reset keeps the same one).
        """
        physics = self._env.physics
        renderer = self._renderer
        if (
            renderer is None
            or renderer._physics is not physics
            or self._renderer_model is not physics.model.ptr
        ):
            renderer = self._make_renderer(physics)
        image = renderer.render()  # a view of the camera's buffer, flipped: copied below
        return np.ascontiguousarray(image.transpose(2, 0, 1))

    def close(self) -> None:
        self._free_renderer()
        self._env.close()

    # --- plumbing ---
    def _make_renderer(self, physics: Any) -> Any:
        from dm_control.mujoco.engine import Camera

        self._free_renderer()
        size = self.config.image_size
        self._renderer = Camera(physics, height=size, width=size, camera_id=self._camera)
        self._renderer_model = physics.model.ptr
        return self._renderer

    def _free_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.scene.free()  # as Physics.render does with its throwaway camera
            self._renderer = self._renderer_model = None

    def _frame_shape(self) -> tuple[int, ...]:
        if self._pixels:
            return (3, self.config.image_size, self.config.image_size)
        specs = self._env.observation_spec().values()
        return (int(sum(np.prod(spec.shape, dtype=np.int64) for spec in specs)),)

    def _truncated(self) -> bool:
        limit = self.config.episode_frames
        return limit is not None and self._frames >= limit

    def _stacked(self) -> np.ndarray:
        if len(self._stack) == 1:
            return self._stack[0]
        return np.concatenate(list(self._stack), axis=0)

    def _observe(self, time_step: Any) -> np.ndarray:
        if not self._pixels:
            return flatten_observation(time_step.observation)
        return self.render()


def flatten_observation(observation: Any) -> np.ndarray:
    """States mode: every entry of the observation dict, raveled and concatenated, as float32."""
    return np.concatenate([np.asarray(v, dtype=np.float32).ravel() for v in observation.values()])


def _load(config: EnvConfig, seed: int) -> tuple[Any, np.random.RandomState, int | str]:
    """The raw dm-control env, the RandomState that drives its resets, and the camera to render."""
    if config.task in MANIPULATION_TASKS:
        return _load_manipulation(config, seed)
    from dm_control import suite

    domain, task = config.task.split("_", 1)
    domain = {"cup": "ball_in_cup"}.get(domain, domain)
    env = suite.load(domain, task, task_kwargs={"random": seed}, visualize_reward=False)
    if config.fast_render:
        apply_fast_render(env.physics.model.vis, config.image_size)
    return env, env.task.random, 2 if domain == "quadruped" else 0  # drqv2 zooms in on the quadruped


def _load_manipulation(config: EnvConfig, seed: int) -> tuple[Any, np.random.RandomState, int | str]:
    """drqv2 uses `{task}_vision` and its `front_close` camera; states mode uses `{task}_features`.

    The camera observable would render at every control step (twice per agent step at action
    repeat 2); we render the same camera once, after the repeat, as the suite tasks do.
    """
    from dm_control import composer
    from dm_control.manipulation.shared import registry

    pixels = config.obs == ObsMode.pixels
    task = registry.get_constructor(f"{config.task}_{'vision' if pixels else 'features'}")()
    camera: int | str = 0
    if pixels:
        task.task_observables["front_close"].enabled = False
        camera = task.root_entity.mjcf_model.find("camera", "front_close").full_identifier
    if config.fast_render:
        apply_fast_render(task.root_entity.mjcf_model.visual, config.image_size)
    env = composer.Environment(task, time_limit=10.0, random_state=seed)  # manipulation.load's limit
    return env, env.random_state, camera


def apply_fast_render(visual: Any, image_size: int) -> None:
    """Opt-in fast render: no multisampling, a small shadow map, coarser built-in meshes, an offscreen
    buffer of the image's size (at 84x84 a 16-sided capsule looks like a 28-sided one).

    `visual` is a compiled model's `vis` or an MJCF model's `visual`; it must be set before the first
    render, when the rendering context (which holds the meshes) is made. bench/agent.py measures the
    cost and the pixel change; tests/test_envs.py bounds the change.
    """
    global_ = visual.global_ if hasattr(visual, "global_") else getattr(visual, "global")
    visual.quality.offsamples = 0
    visual.quality.shadowsize = FAST_SHADOW_SIZE
    visual.quality.numslices = FAST_NUM_SLICES
    visual.quality.numstacks = FAST_NUM_STACKS
    global_.offwidth = max(image_size, 1)
    global_.offheight = max(image_size, 1)


def make_env(config: EnvConfig, seed: int) -> Env:
    return Env(config, seed)
