"""Checkpoint files: plain payloads (tensors, numbers, strings, dicts, lists), loaded with weights_only.

A payload is built by the loop (`agents.loop`); the worker decides where it lives. Loading never
unpickles arbitrary objects, so a checkpoint from an untrusted run cannot execute code.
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
    raise TypeError(f"checkpoint: cannot store a {type(value).__name__} (only tensors, numbers, str, dicts, lists)")
