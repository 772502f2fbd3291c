"""The three seed streams of a run, each its own generator, passed explicitly to what consumes it.

- `init_seed` -> `init`: the torch generator that initialises the networks.
- `data_seed` -> `data`: the uniform random actions of the first `num_expl_steps` agent steps and
  the train env's resets during the seed frames (`train_env_seed_phase`), so two runs with equal
  init_seed and data_seed share their initial experience exactly.
- `seed` -> `run` (torch: exploration noise, augmentation) and `sample` (numpy: minibatches); the
  train env after the seed phase (`train_env`) and the eval env (`eval_env`, a distinct seed).

Every integer seed handed out is derived through `np.random.SeedSequence((stream, purpose))`, so
equal stream values (the default: all three equal `seed`) never give identical generator streams.
Nothing here touches global RNG state; `set_deterministic` is the one place for torch's switches.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from agents.config import SeedStreams

_PURPOSES = {
    "init": 1,
    "data": 2,
    "run": 3,
    "sample": 4,
    "train_env_seed_phase": 5,
    "train_env": 6,
    "eval_env": 7,
}


def derive(stream_value: int, purpose: str) -> int:
    """A 63-bit seed for one purpose of one stream."""
    words = np.random.SeedSequence((stream_value, _PURPOSES[purpose])).generate_state(2, np.uint32)
    return int((int(words[0]) << 31) ^ int(words[1])) & ((1 << 63) - 1)


@dataclass
class Generators:
    """All generators of a run; `state()`/`load_state()` make a checkpoint resume exactly."""

    init: torch.Generator
    data: torch.Generator
    run: torch.Generator
    sample: np.random.Generator

    def state(self) -> dict[str, Any]:
        return {
            "init": self.init.get_state(), "data": self.data.get_state(), "run": self.run.get_state(),
            "sample": numpy_generator_state(self.sample),
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.init.set_state(state["init"])
        self.data.set_state(state["data"])
        self.run.set_state(state["run"])
        set_numpy_generator_state(self.sample, state["sample"])


@dataclass(frozen=True, slots=True)
class EnvSeeds:
    train_seed_phase: int  # from data_seed: resets during the seed frames
    train: int  # from seed: resets after the seed phase
    eval: int  # from seed, distinct from train


def make_generators(seeds: SeedStreams, device: torch.device) -> Generators:
    """Fresh generators for the resolved streams; init on CPU, the others on the agent's device."""
    s = seeds.resolved()
    assert s.init_seed is not None and s.data_seed is not None
    return Generators(
        init=_torch_generator(derive(s.init_seed, "init"), torch.device("cpu")),
        data=_torch_generator(derive(s.data_seed, "data"), device),
        run=_torch_generator(derive(s.seed, "run"), device),
        sample=np.random.Generator(np.random.PCG64(derive(s.seed, "sample"))),
    )


def env_seeds(seeds: SeedStreams) -> EnvSeeds:
    s = seeds.resolved()
    assert s.data_seed is not None
    # dm-control's RandomState takes 32-bit seeds
    return EnvSeeds(
        train_seed_phase=derive(s.data_seed, "train_env_seed_phase") % 2**32,
        train=derive(s.seed, "train_env") % 2**32,
        eval=derive(s.seed, "eval_env") % 2**32,
    )


def set_deterministic(enabled: bool = True) -> None:
    """Torch's determinism switches, in one place; the loop calls it, importing never does.

    On CUDA, cuBLAS needs CUBLAS_WORKSPACE_CONFIG before its first use; ops without a deterministic
    kernel warn rather than fail, so a GPU run is not refused for lack of one.
    """
    if enabled:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    if torch.are_deterministic_algorithms_enabled() != enabled:
        # torch.use_deterministic_algorithms imports torch._inductor (~1.6 s at a run's start) to set
        # inductor's flag, which matters only to torch.compile: set it only where inductor is loaded
        inductor = sys.modules.get("torch._inductor.config")
        if inductor is not None:
            inductor.deterministic = enabled  # type: ignore[attr-defined]
        torch._C._set_deterministic_algorithms(enabled, warn_only=True)
    torch.backends.cudnn.deterministic = enabled
    torch.backends.cudnn.benchmark = not enabled


def numpy_generator_state(generator: np.random.Generator) -> dict[str, Any]:
    """PCG64 state as plain ints and strings (loadable with torch.load(weights_only=True))."""
    state = generator.bit_generator.state
    return {
        "bit_generator": state["bit_generator"],
        "state": str(state["state"]["state"]), "inc": str(state["state"]["inc"]),
        "has_uint32": int(state["has_uint32"]), "uinteger": int(state["uinteger"]),
    }


def set_numpy_generator_state(generator: np.random.Generator, state: dict[str, Any]) -> None:
    generator.bit_generator.state = {
        "bit_generator": state["bit_generator"],
        "state": {"state": int(state["state"]), "inc": int(state["inc"])},
        "has_uint32": int(state["has_uint32"]), "uinteger": int(state["uinteger"]),
    }


def _torch_generator(seed: int, device: torch.device) -> torch.Generator:
    generator = torch.Generator(device=device)
    generator.manual_seed(seed)
    return generator
