"""Training of the Stable-Baselines3 agents declared in agents/sb3.py (read its docstring): the Gymnasium
view of the project's env, SB3's algorithms built from the configs, and the callback that turns SB3's
loop into varstudy's records and checkpoints."""

from __future__ import annotations

import copy
import math
import random
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium
import numpy as np
import torch
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.utils import set_random_seed

from agents import checkpoint
from agents.config import ObsMode
from agents.plugin import AgentContext, Emit
from agents.records import TRACE_METRICS, CheckpointRecord, EpisodeRecord, EvalRecord, TraceRecord
from agents.seeding import numpy_generator_state, set_deterministic, set_numpy_generator_state

VERSION = 1  # of the checkpoint payload below
RECENT_OBSERVATIONS = 256  # the observations traces are computed on


class DmControlGym(gymnasium.Env):
    """A Gymnasium env over agents.envs.Env (states): truncated at the task's episode end, never terminal.

    `reset(seed=...)` ignores the seed: the env is seeded from the run's seed streams when it is made.
    `boundary_state` is the env's RandomState when the last episode ended, before SB3 reset it."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.action_dim = int(env.action_dim)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, shape=env.obs_shape, dtype=np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(env.action_dim,), dtype=np.float32)
        self.recent: deque[np.ndarray] = deque(maxlen=RECENT_OBSERVATIONS)
        self.episode_return, self.episode_frames = 0.0, 0
        self.finished: tuple[float, int] | None = None  # the return and frames of the episode that just ended
        self.boundary_state: dict[str, Any] | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        step = self.env.reset()
        self.episode_return, self.episode_frames = 0.0, 0
        self.recent.append(step.obs)
        return step.obs, {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        step = self.env.step(action)
        self.episode_return += step.reward
        self.episode_frames += self.env.config.action_repeat
        self.recent.append(step.obs)
        if step.last:
            self.finished = (self.episode_return, self.episode_frames)
            self.boundary_state = self.env.random_state()
        return step.obs, step.reward, False, bool(step.last), {}


Builder = Callable[[AgentContext, DmControlGym], BaseAlgorithm]


def _net(config: Any) -> list[int]:
    return [config.hidden_dim] * config.layers


def build_sac(context: AgentContext, env: DmControlGym) -> BaseAlgorithm:
    c = context.config
    return SAC("MlpPolicy", env, learning_rate=c.learning_rate, buffer_size=c.buffer_size,
               learning_starts=c.learning_starts, batch_size=c.batch_size, tau=c.tau, gamma=c.gamma,
               train_freq=c.train_freq, gradient_steps=c.gradient_steps, ent_coef=c.ent_coef,
               policy_kwargs={"net_arch": _net(c)}, seed=context.seed_of("init"), device="cpu", verbose=0)


def build_td3(context: AgentContext, env: DmControlGym) -> BaseAlgorithm:
    c = context.config
    dim = env.action_dim
    noise = NormalActionNoise(np.zeros(dim), c.action_noise * np.ones(dim)) if c.action_noise > 0 else None
    return TD3("MlpPolicy", env, learning_rate=c.learning_rate, buffer_size=c.buffer_size,
               learning_starts=c.learning_starts, batch_size=c.batch_size, tau=c.tau, gamma=c.gamma,
               train_freq=c.train_freq, gradient_steps=c.gradient_steps, policy_delay=c.policy_delay,
               target_policy_noise=c.target_policy_noise, target_noise_clip=c.target_noise_clip,
               action_noise=noise, policy_kwargs={"net_arch": _net(c)}, seed=context.seed_of("init"),
               device="cpu", verbose=0)


def build_ppo(context: AgentContext, env: DmControlGym) -> BaseAlgorithm:
    c = context.config
    return PPO("MlpPolicy", env, learning_rate=c.learning_rate, n_steps=c.n_steps, batch_size=c.batch_size,
               n_epochs=c.n_epochs, gamma=c.gamma, gae_lambda=c.gae_lambda, clip_range=c.clip_range,
               ent_coef=c.ent_coef, policy_kwargs={"net_arch": _net(c)}, seed=context.seed_of("init"),
               device="cpu", verbose=0)


def train(context: AgentContext, emit: Emit, build: Builder) -> None:
    if context.env_config.obs != ObsMode.states:
        raise ValueError(
            f"env.obs: the SB3 agents train from states, found {context.env_config.obs.value!r}; "
            "set env: {obs: states}"
        )
    torch.set_num_threads(context.torch_threads)
    set_deterministic(True)
    env, eval_env = DmControlGym(context.make_env("train")), context.make_env("eval")
    model = build(context, env)  # networks from init_seed (SB3 seeds its global generators with it)
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's own makes a /tmp/SB3-* folder per run
    set_random_seed(context.seed_of("run"))  # everything after: seed
    model.action_space.seed(context.seed_of("data"))  # the learning_starts actions: data_seed
    recorder = _Recorder(context, emit, env, eval_env)
    if context.resume is not None:
        recorder.restore(model, context.resume)
    total = context.run.budget.frames // context.env_config.action_repeat
    remaining = total - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=recorder, reset_num_timesteps=context.resume is None)
    eval_env.close()
    env.env.close()


class _Recorder(BaseCallback):
    """SB3's loop -> varstudy records; returns False from `_on_step` when the run must stop."""

    def __init__(self, context: AgentContext, emit: Emit, env: DmControlGym, eval_env: Any) -> None:
        super().__init__()
        self.context, self.emit_record, self.gym, self.eval_env = context, emit, env, eval_env
        self.repeat = context.env_config.action_repeat
        self.episode = 0
        self.last_eval: int | None = None
        self.traced_updates = 0  # updates at the last trace
        every = context.resumable_every_frames
        self.next_resumable = every or 0
        self.resumable_due = False
        self.stopped = False
        self.logged: dict[str, float] = {}

    @property
    def frame(self) -> int:
        return self.model.num_timesteps * self.repeat

    def emit(self, record: Any) -> None:
        if self.stopped:  # told to stop: nothing more is sent (the step ends, SB3's learn returns)
            return
        if self.emit_record(record) is True:
            self.stopped = True

    def _on_training_start(self) -> None:
        self.model.logger.name_to_value.update(self.logged)
        self.evaluate_if_due()

    def _on_rollout_start(self) -> None:
        """Between steps (the last transition stored and trained on): where a checkpoint is consistent."""
        starts: Any = self.model._last_episode_starts
        if self.resumable_due and bool(starts[0]):  # at an episode boundary
            self.resumable_due = False
            self.emit(CheckpointRecord(self.frame, True, self.payload()))

    def _on_step(self) -> bool:
        self.trace_if_due()
        if self.gym.finished is not None:
            reward, frames = self.gym.finished
            self.gym.finished = None
            self.emit(
                EpisodeRecord(self.frame, self.model.num_timesteps, self.episode, float(reward), frames)
            )
            self.episode += 1
            every = self.context.resumable_every_frames
            if every and self.frame >= self.next_resumable and self.frame < self.context.run.budget.frames:
                self.next_resumable = (self.frame // every + 1) * every
                self.resumable_due = True
        self.evaluate_if_due()
        # an on-policy rollout runs n_steps whatever the budget: it ends at the budget, not past it
        at_budget = isinstance(self.model, OnPolicyAlgorithm) and self.frame >= self.context.run.budget.frames
        return not self.stopped and not at_budget

    # --- evaluation: DrQ-v2's protocol ---
    def evaluate_if_due(self) -> None:
        if self.stopped or not self.context.eval_due(self.frame, self.last_eval):
            return
        self.last_eval = self.frame
        returns = []
        for _ in range(self.context.run.budget.eval_episodes):
            step, total = self.eval_env.reset(), 0.0
            while not step.last:
                action, _ = self.model.predict(step.obs, deterministic=True)
                step = self.eval_env.step(action)
                total += step.reward
            returns.append(total)
        self.emit(EvalRecord(self.frame, self.model.num_timesteps, tuple(returns)))

    # --- traces ---
    def trace_if_due(self) -> None:
        updates = int(getattr(self.model, "_n_updates", 0))
        every = self.context.trace_every_updates
        if updates == 0 or updates // every == self.traced_updates // every:
            return
        self.traced_updates = updates
        self.emit(
            TraceRecord(
                self.frame, self.model.num_timesteps, updates - 1, **_diagnostics(self.model, self.gym)
            )
        )

    # --- checkpoints ---
    def payload(self) -> dict[str, Any]:
        model: Any = self.model
        state: dict[str, Any] = {
            "version": VERSION,
            "frame": self.frame,
            "algorithm": type(model).__name__,
            "policy": model.policy.state_dict(),
            "optimizers": {k: o.state_dict() for k, o in _optimizers(model).items()},
            "counters": {
                "num_timesteps": model.num_timesteps,
                "n_updates": int(getattr(model, "_n_updates", 0)),
                "episode_num": model._episode_num,
                "episode": self.episode,
                "last_eval": self.last_eval,
                "traced_updates": self.traced_updates,
                "next_resumable": self.next_resumable,
            },
            "generators": {
                "python": list(random.getstate()[1]),
                "python_version": random.getstate()[0],
                "python_gauss": random.getstate()[2],
                "numpy": _legacy_state(np.random.get_state()),
                "torch": torch.get_rng_state(),
                "action_space": numpy_generator_state(model.action_space.np_random),
            },
            "train_env": self.gym.boundary_state,
            "eval_env": self.eval_env.random_state(),
            # what the next trace reads of the update before this point: its gradients, losses, observations
            "grads": {k: p.grad for k, p in model.policy.named_parameters() if p.grad is not None},
            "logged": {k: float(v) for k, v in model.logger.name_to_value.items() if k.startswith("train/")},
            "recent": torch.as_tensor(np.stack(list(self.gym.recent))),
        }
        if hasattr(model, "log_ent_coef"):
            state["log_ent_coef"] = model.log_ent_coef.detach().clone()
        if getattr(model, "replay_buffer", None) is not None:
            buffer = model.replay_buffer
            state["replay"] = {"pos": buffer.pos, "full": buffer.full,
                               **{k: torch.from_numpy(getattr(buffer, k).copy()) for k in _REPLAY_ARRAYS}}
        return copy.deepcopy(checkpoint.to_plain(state))  # training goes on changing the live tensors

    def restore(self, model: Any, payload: Mapping[str, Any]) -> None:
        if payload.get("version") != VERSION or payload.get("algorithm") != type(model).__name__:
            raise ValueError(
                f"resume: the checkpoint is not a version-{VERSION} {type(model).__name__} checkpoint"
            )
        model.policy.load_state_dict(payload["policy"])
        for name, optimizer in _optimizers(model).items():
            optimizer.load_state_dict(payload["optimizers"][name])
        if "log_ent_coef" in payload:
            with torch.no_grad():
                model.log_ent_coef.copy_(payload["log_ent_coef"])
        if "replay" in payload:
            buffer, replay = model.replay_buffer, payload["replay"]
            for key in _REPLAY_ARRAYS:
                getattr(buffer, key)[...] = replay[key].numpy()
            buffer.pos, buffer.full = int(replay["pos"]), bool(replay["full"])
        c = payload["counters"]
        model.num_timesteps, model._episode_num = int(c["num_timesteps"]), int(c["episode_num"])
        if hasattr(model, "_n_updates"):
            model._n_updates = int(c["n_updates"])
        self.episode, self.last_eval = int(c["episode"]), c["last_eval"]
        self.traced_updates, self.next_resumable = int(c["traced_updates"]), int(c["next_resumable"])
        # the train env as it was when its episode ended; SB3 then reset it, and so does this
        self.gym.env.set_random_state(payload["train_env"])
        self.eval_env.set_random_state(payload["eval_env"])
        assert model.env is not None
        model._last_obs = model.env.reset()  # type: ignore[assignment]
        model._last_episode_starts = np.ones((1,), dtype=bool)
        parameters = dict(model.policy.named_parameters())
        for name, grad in payload["grads"].items():
            parameters[name].grad = grad.clone()
        self.logged = dict(payload["logged"])  # SB3 makes its logger when learning starts
        self.gym.recent.clear()
        self.gym.recent.extend(np.asarray(payload["recent"]))
        g = payload["generators"]
        random.setstate((int(g["python_version"]), tuple(int(v) for v in g["python"]), g["python_gauss"]))
        np.random.set_state(_legacy_tuple(g["numpy"]))
        torch.set_rng_state(g["torch"])
        set_numpy_generator_state(model.action_space.np_random, g["action_space"])


_REPLAY_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _optimizers(model: Any) -> dict[str, torch.optim.Optimizer]:
    found = {}
    for name in ("actor", "critic"):
        part = getattr(model, name, None)
        if part is not None and getattr(part, "optimizer", None) is not None:
            found[name] = part.optimizer
    if not found:
        found["policy"] = model.policy.optimizer
    if getattr(model, "ent_coef_optimizer", None) is not None:
        found["ent_coef"] = model.ent_coef_optimizer
    return found


def _legacy_state(state: Any) -> dict[str, Any]:
    name, keys, pos, has_gauss, cached = state
    return {"name": str(name), "keys": np.asarray(keys).astype(np.int64), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached_gaussian": float(cached)}


def _legacy_tuple(state: Mapping[str, Any]) -> tuple:
    keys = np.asarray(state["keys"], dtype=np.int64).astype(np.uint32)
    return (state["name"], keys, int(state["pos"]), int(state["has_gauss"]), float(state["cached_gaussian"]))


def _diagnostics(model: Any, gym: DmControlGym) -> dict[str, float]:
    """TraceRecord's values where SB3 has them (the rest NaN), on the latest training observations."""
    nan = math.nan
    values = dict.fromkeys(TRACE_METRICS, nan)
    obs = torch.as_tensor(np.stack(list(gym.recent)), dtype=torch.float32)
    actor = getattr(model, "actor", None)
    with torch.no_grad():
        if actor is not None and hasattr(actor, "get_action_dist_params"):  # SAC: the mean before tanh
            mean, _, _ = actor.get_action_dist_params(obs)
            values["pre_tanh_norm"] = float(mean.abs().mean())
            action = torch.tanh(mean)
        elif actor is not None:  # TD3: tanh inside the network
            action = actor(obs)
        else:  # PPO: the Gaussian's mean, clipped to the action bounds as SB3 acts
            action = model.policy.get_distribution(obs).distribution.mean.clamp(-1, 1)
        values["mean_abs_action"] = float(action.abs().mean())
        critic = getattr(model, "critic", None)
        if critic is not None:
            values["mean_q"] = float(torch.min(torch.cat(critic(obs, action), dim=1), dim=1).values.mean())
    net = actor if actor is not None else model.policy
    values["actor_weight_norm"] = _norm(p.detach() for p in net.parameters())
    values["actor_grad_norm"] = values["actor_grad_norm_clipped"] = _norm(p.grad for p in net.parameters())
    if getattr(model, "critic", None) is not None:
        values["critic_grad_norm"] = _norm(p.grad for p in model.critic.parameters())
    logged = model.logger.name_to_value
    values["critic_loss"] = float(logged.get("train/critic_loss", logged.get("train/value_loss", nan)))
    values["actor_loss"] = float(
        logged.get("train/actor_loss", logged.get("train/policy_gradient_loss", nan))
    )
    values["lr"] = float(model.lr_schedule(model._current_progress_remaining))
    return values


def _norm(tensors: Any) -> float:
    squares = [float(t.pow(2).sum()) for t in tensors if t is not None]
    return math.sqrt(sum(squares)) if squares else math.nan
