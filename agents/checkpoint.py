"""Checkpoint files: plain payloads (tensors, numbers, strings, dicts, lists), loaded with weights_only.

A payload is built by the loop (`agents.loop`); the worker decides where it lives. Loading never
unpickles arbitrary objects, so a checkpoint from an untrusted run cannot execute code.

Only agents/ knows what is inside: others read a payload through `agent_state` and
`encoder_state`, which read every version. Version 2: the agent's state (`DrQV2Agent.state_dict`)
under "agent", with named layers, the encoder stored once. Version 1 (before 2026-12-16): positional
layer keys ("trunk.0.weight", "Q1.5.bias") and a second copy of the encoder under "encoder".
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch


def save(path: str | os.PathLike[str], payload: Mapping[str, Any]) -> None:
    """Write atomically (temp file + rename) so a crash never leaves a half checkpoint."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    temp = target.with_name(target.name + ".tmp")
    torch.save(to_plain(payload), temp)
    os.replace(temp, target)


def load(path: str | os.PathLike[str]) -> dict[str, Any]:
    return torch.load(Path(path), map_location="cpu", weights_only=True)


VERSION = 2
# version 1's positional layer keys -> version 2's names, per network (the parameters' order is unchanged,
# so the optimiser states carry over as they are)
_HEAD_V1 = ((0, "fc1"), (2, "fc2"), (4, "penultimate"), (5, "out"))
_TRUNK_V1 = {"trunk.0.": "trunk.linear.", "trunk.1.": "trunk.norm."}
_V1_KEYS = {
    "actor": {**_TRUNK_V1, **{f"policy.{i}.": f"policy.{name}." for i, name in _HEAD_V1}},
    "critic": {**_TRUNK_V1, **{f"{q}.{i}.": f"{q}.{name}." for q in ("Q1", "Q2") for i, name in _HEAD_V1}},
    "ssl_head": {"net.0.": "fc1.", "net.2.": "fc2."},
}
_V1_KEYS["critic_target"] = _V1_KEYS["critic"]


def agent_state(payload: Mapping[str, Any]) -> dict[str, Any]:
    """The agent's state (for `DrQV2Agent.load_state_dict`) in a payload of any version."""
    return upgrade(payload)["agent"]


def encoder_state(payload: Mapping[str, Any]) -> Mapping[str, Any]:
    """The encoder's state dict in a payload of any version (a pretrain run's starting encoder)."""
    try:
        return agent_state(payload)["nets"]["encoder"]
    except (KeyError, TypeError):
        raise ValueError("checkpoint: the payload holds no encoder state (agent.nets.encoder)") from None


def upgrade(payload: Mapping[str, Any]) -> dict[str, Any]:
    """The payload in the current version's layout (a new dict; tensors are shared, not copied)."""
    version = payload.get("version", 1)
    if version == VERSION:
        return dict(payload)
    if version != 1:
        raise ValueError(f"checkpoint: version {version!r} is not one this code reads (1 or {VERSION})")
    new = {k: v for k, v in payload.items() if k != "encoder"}  # the encoder's copy of version 1
    if "agent" in payload:
        agent = dict(payload["agent"])
        agent["nets"] = {
            name: _renamed(state, _V1_KEYS.get(name, {})) for name, state in agent["nets"].items()
        }
        new["agent"] = agent
    new["version"] = VERSION
    return new


def _renamed(state: Mapping[str, Any], prefixes: Mapping[str, str]) -> dict[str, Any]:
    out = {}
    for key, value in state.items():
        old = next((p for p in prefixes if key.startswith(p)), None)
        out[key if old is None else prefixes[old] + key[len(old):]] = value
    return out


def to_plain(value: Any) -> Any:
    """numpy arrays and scalars -> tensors / python scalars; tuples -> lists; mappings -> dicts."""
    if isinstance(value, Mapping):
        return {k if isinstance(k, (int, str)) else str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(value))
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, torch.Tensor) or value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(
        f"checkpoint: cannot store a {type(value).__name__} (only tensors, numbers, str, dicts, lists)"
    )
