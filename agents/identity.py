"""What a run's identity covers: a config's fields in the form run ids and checkpoint hashes are made of.

A run id is forever (design.md): a field added to a config later must not change the id of any run
that does not use it. So the fields each config had when run ids were first versioned (`r1-`) are
hashed whatever their value, as they always were, and every field added since enters the hash only
when its value differs from its default: adding `new_knob: float = 0.5` changes no stored id, and a
run with `new_knob: 0.7` is a new run. To change identity on purpose (the computation behind an
existing value changed), bump `varstudy.runspec.HASH_PREFIX`.

Fields are keyed by the config class's module and name; an agent's own config not listed here (a
plugin's) hashes only the fields whose values differ from their defaults.
"""

from __future__ import annotations

import dataclasses
from typing import Any

# Every field each config had at r1: never edit these lists (add no name, remove none). RunConfig's
# `plugin` is gone: its agent's name is `agent_name` now, hashed off its default ("drqv2") only, which
# is where and when the name was hashed before.
FIRST_FIELDS: dict[str, frozenset[str]] = {
    "agents.config.RunConfig": frozenset(
        ("agent", "env", "budget", "seeds", "kind", "random_action_prob", "plugin")),
    "agents.config.AgentConfig": frozenset((
        "lr", "critic_target_tau", "update_every_steps", "stddev_schedule", "stddev_clip",
        "num_expl_steps", "num_seed_frames", "batch_size", "nstep", "discount", "feature_dim",
        "hidden_dim", "replay_capacity", "encoder_channels", "normalization", "output_norm_beta",
        "action_penalty", "lr_warmup_steps", "final_layer_scale", "grad_clip_norm", "ssl_steps",
        "ssl_head_dim", "encoder_init", "pretrained_encoder_lr_scale", "critic_target_q", "actor_q",
        "wait_for_nonzero_reward", "device", "precision")),
    "agents.config.EnvConfig": frozenset(
        ("task", "obs", "image_size", "frame_stack", "action_repeat", "fast_render", "episode_frames")),
    "agents.config.Budget": frozenset(("frames", "eval_every_frames", "eval_episodes")),
    "agents.config.SeedStreams": frozenset(("seed", "init_seed", "data_seed")),
    "agents.sb3.SacConfig": frozenset((
        "learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma", "train_freq",
        "gradient_steps", "ent_coef", "hidden_dim", "layers")),
    "agents.sb3.Td3Config": frozenset((
        "learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma", "train_freq",
        "gradient_steps", "policy_delay", "target_policy_noise", "target_noise_clip", "action_noise",
        "hidden_dim", "layers")),
    "agents.sb3.PpoConfig": frozenset((
        "learning_rate", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "clip_range",
        "ent_coef", "hidden_dim", "layers")),
}


def first_fields(config_type: type) -> frozenset[str]:
    """The fields of `config_type` (and of the configs it extends) hashed whatever their value; none
    for a config not listed."""
    listed = [FIRST_FIELDS.get(f"{base.__module__}.{base.__qualname__}", frozenset())
              for base in config_type.__mro__]
    return frozenset().union(*listed)


def identity_names(config: Any, plain: Any = None) -> list[str]:
    """The fields of the dataclass instance `config` that enter its run's hash, in declaration order.

    `plain` turns a value into the form that is compared with its default (enums as values, ...)."""
    first = first_fields(type(config))
    convert = plain or (lambda value: value)
    return [f.name for f in dataclasses.fields(config)
            if f.name in first or convert(getattr(config, f.name)) != convert(_default(f))]


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING  # a required field: always differs, always hashed
