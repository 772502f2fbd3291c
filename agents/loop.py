"""The train/eval loop: drqv2's `Workspace.train`, reporting typed records through a callback.

Order within one agent step, as the reference: (episode boundary: record, reset) -> evaluate when
due -> act -> update when due -> env step -> store the transition. The global step counts agent
steps; frame = step * action_repeat. Evaluations run at frame 0, every `eval_every_frames`,
and at the budget's last frame when it is an evaluation frame (the reference's budgets run one
interval past the last frame they report, 1,100,000 frames for a 1M curve; a budget here ends on the
frame it reports); updates run every
`update_every_steps` once frame >= num_seed_frames (and a completed episode is in the replay).

The loop never prints or writes files. Every record goes to `on_record`; returning True stops the
run. The run ends with a `RunSummary`, which is both sent to `on_record` (last) and returned.
Resumable checkpoints are made only at episode boundaries (before the next reset), where the env
state is nothing but its RandomState, so a resumed run continues bit for bit.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from agents import checkpoint
from agents.config import ConfigError, ObsMode, RunConfig, hashed_form
from agents.digest import sha256_hex
from agents.drqv2_utils import resolve_device
from agents.envs import Env, NonFiniteAction, make_env
from agents.records import (
    TRACE_METRICS,
    CheckpointRecord,
    Diverged,
    EpisodeRecord,
    EvalRecord,
    RecordCallback,
    RunSummary,
    TraceRecord,
)
from agents.replay import ReplayBuffer
from agents.seeding import Generators, env_seeds, make_generators, set_deterministic
from agents.settings import RunSettings


class _Stop(Exception):
    """Raised inside the loop when the callback asks to stop or a loss is non-finite."""

    def __init__(self, outcome: str) -> None:
        super().__init__(outcome)
        self.outcome = outcome


@dataclass
class _Counters:
    """The loop's position; saved in resumable checkpoints."""

    step: int = 0
    episode: int = 0
    updates: int = 0
    seed_phase_over: bool = False
    nonzero_reward_seen: bool = False
    next_resumable_frame: int = 0


def config_hash(config: RunConfig) -> str:
    """What a resumable checkpoint must match: the hashed form run ids are made from."""
    return sha256_hex(json.dumps(hashed_form(config), sort_keys=True))


def build_agent(config: RunConfig, obs_shape: tuple[int, ...], action_dim: int,
                init_generator: torch.Generator, device: torch.device, kernels: str = "auto") -> Any:
    """The agent of a run, on `kernels` (agents/kernels.py: the same modules, plain or with CPU kernels)."""
    from agents.drqv2 import DrQV2Agent

    return DrQV2Agent(config.agent, tuple(obs_shape), action_dim, obs_mode=config.env.obs,
                      init_generator=init_generator, device=device, kernels=kernels)


class _Run:
    """One training run's objects; methods are the loop's phases."""

    def __init__(self, config: RunConfig, on_record: RecordCallback, trace_every_updates: int,
                 checkpoint_frames: Sequence[int], resumable_every_frames: int | None,
                 kernels: str = "auto") -> None:
        set_deterministic(True)
        self.config, self.on_record = config, on_record
        self.trace_every = trace_every_updates
        self.device = resolve_device(config.agent)
        self.gens: Generators = make_generators(config.seeds, self.device)
        self.env_seeds = env_seeds(config.seeds)
        self.train_env = make_env(config.env, self.env_seeds.train_seed_phase)
        self.eval_env = make_env(config.env, self.env_seeds.eval)
        agent_cfg = config.agent
        stack = config.env.frame_stack if config.env.obs == ObsMode.pixels else 1
        self.replay = ReplayBuffer(agent_cfg.replay_capacity, agent_cfg.nstep, agent_cfg.discount, stack,
                                   adjacent=agent_cfg.ssl_adjacent)
        self.agent = build_agent(config, self.train_env.obs_shape, self.train_env.action_dim,
                                 self.gens.init, self.device, kernels)
        repeat = config.env.action_repeat
        self.total_steps = config.budget.frames // repeat
        self.eval_every_steps = max(config.budget.eval_every_frames // repeat, 1)
        self.seed_steps = agent_cfg.num_seed_frames // repeat
        self.checkpoint_frames = sorted({f for f in checkpoint_frames if 0 <= f < config.budget.frames})
        self.resumable_every = resumable_every_frames
        self.counters = _Counters(next_resumable_frame=resumable_every_frames or 0)

    # --- plumbing: records ---
    def emit(self, record: Any) -> None:
        if self.on_record(record) is True:
            raise _Stop("stopped")

    @property
    def frame(self) -> int:
        return self.counters.step * self.config.env.action_repeat

    # --- the loop ---
    def run(self) -> None:
        c = self.counters
        while c.step < self.total_steps:
            self.episode_boundary()
            step_result = self.train_env.reset()
            self.replay.add_first(step_result.frame)
            episode_reward, episode_frames = 0.0, 0
            while not step_result.last and c.step < self.total_steps:
                step_result = self.agent_step(step_result)
                episode_reward += step_result.reward
                episode_frames += self.config.env.action_repeat
            if step_result.last:
                self.emit(EpisodeRecord(self.frame, c.step, c.episode, episode_reward, episode_frames))
                c.episode += 1

    def episode_boundary(self) -> None:
        """Resumable checkpoint when due, then the seed-stream switch of the train env."""
        c = self.counters
        if (
            self.resumable_every
            and 0 < self.frame < self.config.budget.frames
            and self.frame >= c.next_resumable_frame
        ):
            c.next_resumable_frame = (self.frame // self.resumable_every + 1) * self.resumable_every
            self.emit(CheckpointRecord(self.frame, True, self.payload(resumable=True)))
        if not c.seed_phase_over and c.step >= self.seed_steps:
            # ---- seed phase over: from here on the train env's resets come from `seed` ----
            self.train_env.reseed(self.env_seeds.train)
            c.seed_phase_over = True

    def agent_step(self, current: Any) -> Any:
        c = self.counters
        if self.checkpoint_frames and self.checkpoint_frames[0] <= self.frame:  # first step at or past it
            self.checkpoint_frames = [f for f in self.checkpoint_frames if f > self.frame]
            self.emit(CheckpointRecord(self.frame, False, self.payload(resumable=False)))
        self.evaluate_if_due()
        # ---- ALGO LOGIC: act (uniform random from the data stream during exploration), update, step ----
        explore = c.step < self.config.agent.num_expl_steps
        generator = self.gens.data if explore else self.gens.run
        action = self.agent.act(current.obs, c.step, False, generator)
        if self.update_due():
            self.update()
        try:
            result = self.train_env.step(action)  # a non-finite action is refused before the physics
        except NonFiniteAction as error:
            self.diverged("action", error.value)
        self.replay.add(action, result.reward, result.discount, result.frame, result.last)
        if result.reward != 0.0:
            c.nonzero_reward_seen = True
        c.step += 1
        return result

    def diverged(self, metric: str, value: float) -> None:
        """A non-finite loss or action ends the run `diverged`, once (the store never retries it; a NaN
        action reaching MuJoCo would have been a PhysicsError, a failure retried the same way)."""
        self.on_record(Diverged(self.frame, self.counters.step, metric, value))
        raise _Stop("diverged")

    def evaluate_if_due(self) -> None:
        c = self.counters
        if c.step % self.eval_every_steps == 0:
            try:
                returns = evaluate(self.agent, self.eval_env, self.config.budget.eval_episodes, c.step,
                                   self.gens)
            except NonFiniteAction as error:
                self.diverged("eval_action", error.value)
            self.emit(EvalRecord(self.frame, c.step, returns))

    def update_due(self) -> bool:
        c = self.counters
        if c.step < self.seed_steps or c.step % self.config.agent.update_every_steps != 0:
            return False
        if self.config.agent.wait_for_nonzero_reward and not c.nonzero_reward_seen:
            return False  # nz: no gradient updates until the first non-zero reward
        return self.replay.can_sample()

    def update(self) -> None:
        c = self.counters
        batch = self.replay.sample(self.config.agent.batch_size, self.gens.sample, self.device)
        trace = c.updates % self.trace_every == 0
        metrics = self.agent.update(batch, c.step, self.gens.run, trace)
        for name in ("critic_loss", "actor_loss"):
            value = float(metrics[name])
            if not math.isfinite(value):
                self.diverged(name, value)
        if trace:
            values = {name: float(metrics.get(name, math.nan)) for name in TRACE_METRICS}
            self.emit(TraceRecord(self.frame, c.step, c.updates, **values))
        c.updates += 1

    # --- checkpoints ---
    def payload(self, resumable: bool) -> dict[str, Any]:
        payload: dict[str, Any] = {
            "version": checkpoint.VERSION, "frame": self.frame, "step": self.counters.step,
            "config": self.config.to_dict(), "config_hash": config_hash(self.config),
            "obs_shape": list(self.train_env.obs_shape), "action_dim": self.train_env.action_dim,
            "agent": _clone(self.agent.state_dict()), "resumable": resumable,
        }
        if resumable:
            payload.update(
                counters=asdict(self.counters), generators=_clone(self.gens.state()),
                train_env=self.train_env.random_state(), eval_env=self.eval_env.random_state(),
                replay=self.replay.export(),
            )
        return checkpoint.to_plain(payload)

    def restore(self, payload: Mapping[str, Any]) -> None:
        if not payload.get("resumable"):
            raise ValueError("resume_from: the checkpoint is not resumable (no replay and generator states)")
        if payload["config_hash"] != config_hash(self.config):
            raise ValueError("resume_from: the checkpoint was made by a run with a different config")
        self.agent.load_state_dict(checkpoint.agent_state(payload))
        self.gens.load_state(payload["generators"])
        self.train_env.set_random_state(payload["train_env"])
        self.eval_env.set_random_state(payload["eval_env"])
        self.replay.load(payload["replay"])
        self.counters = _Counters(**payload["counters"])
        self.checkpoint_frames = [f for f in self.checkpoint_frames if f >= self.frame]


def evaluate(agent: Any, env: Env, episodes: int, step: int, gens: Generators,
             random_action_prob: float = 0.0) -> tuple[float, ...]:
    """Episode returns acting with the mean action; each action uniform w.p. random_action_prob."""
    returns = []
    for _ in range(episodes):
        result, total = env.reset(), 0.0
        while not result.last:
            action = agent.act(result.obs, step, True, gens.run)
            if random_action_prob > 0 and gens.sample.random() < random_action_prob:
                action = gens.sample.uniform(-1.0, 1.0, size=env.action_dim).astype(np.float32)
            result = env.step(action)
            total += result.reward
        returns.append(total)
    return tuple(returns)


def train(config: RunConfig, on_record: RecordCallback, *,
          trace_every_updates: int = RunSettings().trace_every_updates,
          checkpoint_frames: Sequence[int] = (), resumable_every_frames: int | None = None,
          resume_from: Mapping | None = None, pretrained_encoder: Mapping | None = None,
          kernels: str = RunSettings().kernels) -> RunSummary:
    """Train one run to budget.frames, reporting records; see the module docstring for the order."""
    _check_train_args(config, trace_every_updates, resumable_every_frames, pretrained_encoder)
    start = time.perf_counter()
    run = _Run(config, on_record, trace_every_updates, checkpoint_frames, resumable_every_frames, kernels)
    if pretrained_encoder is not None:
        run.agent.load_pretrained_encoder(pretrained_encoder)
    if resume_from is not None:
        run.restore(resume_from)
    first_frame, outcome = run.frame, "done"
    try:
        run.run()
        run.evaluate_if_due()  # the budget's last frame
        run.emit(CheckpointRecord(config.budget.frames, False, run.payload(resumable=False)))
    except _Stop as stop:
        outcome = stop.outcome
    wall = time.perf_counter() - start
    summary = RunSummary(
        run.frame, outcome, wall, (run.frame - first_frame) / max(wall, 1e-9), run.agent.precision,
        run.agent.kernels,
    )
    on_record(summary)
    run.train_env.close()
    run.eval_env.close()
    return summary


def evaluate_policy(payload: Mapping, config: RunConfig, on_record: RecordCallback, *,
                    kernels: str = RunSettings().kernels) -> RunSummary:
    """Evaluate a saved policy with each action replaced by a uniform one w.p. config.random_action_prob."""
    start = time.perf_counter()
    set_deterministic(True)
    device = resolve_device(config.agent)
    trained = RunConfig.from_dict(payload["config"])
    gens = make_generators(config.seeds, device)
    env = make_env(config.env, env_seeds(config.seeds).eval)
    agent = build_agent(trained, env.obs_shape, env.action_dim, gens.init, device, kernels)
    agent.load_state_dict(checkpoint.agent_state(payload))
    frame, step = int(payload["frame"]), int(payload["step"])
    outcome = "done"
    try:
        returns = evaluate(agent, env, config.budget.eval_episodes, step, gens, config.random_action_prob)
        on_record(EvalRecord(frame, step, returns, random_action_prob=config.random_action_prob))
    except NonFiniteAction as error:  # the saved policy acts NaN: diverged, as a training run would be
        on_record(Diverged(frame, step, "eval_action", error.value))
        outcome = "diverged"
    env.close()
    wall = time.perf_counter() - start
    summary = RunSummary(frame, outcome, wall, env.total_frames / max(wall, 1e-9), agent.precision,
                         agent.kernels)
    on_record(summary)
    return summary


def _check_train_args(config: RunConfig, trace_every: int, resumable_every: int | None,
                      pretrained: Mapping | None) -> None:
    if config.kind != "train":
        raise ConfigError(f"kind: train() needs kind 'train', found {config.kind!r}; use evaluate_policy")
    if trace_every < 1:
        raise ValueError(f"trace_every_updates: expected a positive integer, found {trace_every!r}")
    if resumable_every is not None and resumable_every < 1:
        raise ValueError(
            f"resumable_every_frames: expected a positive integer or None, found {resumable_every!r}"
        )
    wants = config.agent.pretrained_encoder
    if wants != (pretrained is not None):
        raise ConfigError("agent.encoder_init: 'pretrained' needs pretrained_encoder (and only then)")


def _clone(value: Any) -> Any:
    """Deep copy of tensors, so a checkpoint record does not change as training goes on."""
    if isinstance(value, torch.Tensor):
        return value.detach().clone().cpu()
    if isinstance(value, Mapping):
        return {k: _clone(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clone(v) for v in value]
    return value
