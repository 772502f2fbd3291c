"""How tests/agent_assets/v1-*.pt were made (run once, with the agent at commit 6e8c0c8: payload version 1).

Version 1 is the checkpoint layout before named layers: positional state-dict keys ("trunk.0.weight",
"Q1.5.bias") and the encoder stored twice (payload["encoder"] beside payload["agent"]["nets"]).
tests/test_checkpoint_layout.py reads these files with today's code: they must keep loading,
resuming and evaluating, and where the machine and library versions match the ones recorded in
`v1-updates.pt`'s "platform", today's fast CPU path must reproduce them bit for bit.
Run from the repository root: `PYTHONPATH=. python tests/agent_assets/make_v1_checkpoints.py`.
Rerunning this with later code would not reproduce the assets; keep the committed files.
"""

from __future__ import annotations

import dataclasses
import platform
from pathlib import Path

import torch

from agents import checkpoint
from agents.loop import train
from agents.records import CheckpointRecord
from tests.agent_helpers import make_agent, make_batch

HERE = Path(__file__).resolve().parent
# the agent-state cases of v1-updates.pt: (name, obs mode, batch size, AgentConfig overrides)
SMALL = {"hidden_dim": 8, "feature_dim": 4, "encoder_channels": 4, "ssl_head_dim": 8}
UPDATE_CASES = (
    ("pixels", "pixels", 72, {}),  # batch > 64: the chunked gradient-free encoding is exercised
    ("pixels_ssl_spectral", "pixels", 16, {"ssl_steps": "all", "normalization": "spectral"}),
    ("pixels_bf16_avg", "pixels", 16, {"precision": "bf16", "actor_q": "avg"}),
    ("states_layer_norm", "states", 16, {"normalization": "layer_norm"}),
)


def platform_key() -> dict[str, object]:
    """What bit-for-bit equality of CPU kernels depends on (compared before asserting it)."""
    model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                  if line.startswith("model name")), platform.processor())
    return {"torch": str(torch.__version__), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "cpu": model, "threads": 1}


def agent_updates() -> dict[str, object]:
    """Networks after three updates of each case (one torch thread)."""
    states = {}
    for name, mode, n, overrides in UPDATE_CASES:
        agent = make_agent(mode, **SMALL, **overrides)
        g = torch.Generator().manual_seed(11)
        for i in range(3):
            agent.update(make_batch(mode, n=n, seed=i), 1000 + i, g, trace=i == 1)
        states[name] = agent.state_dict()["nets"]  # the networks (the optimisers follow from them)
    return {"platform": platform_key(), "states": states}


def runs() -> dict[str, dict]:
    """Loop payloads: a resumable states checkpoint and a final pixel one with SSL and spectral norm."""
    from tests.test_loop import BASELINE, tiny

    small = {"hidden_dim": 8, "feature_dim": 4, "encoder_channels": 4, "ssl_head_dim": 8, "batch_size": 8}
    records: list = []
    train(tiny(eval_every=600, **small), records.append, **BASELINE)
    resumable = next(r.payload for r in records if isinstance(r, CheckpointRecord) and r.resumable)
    config = tiny(
        obs="pixels",
        frames=200,
        episode_frames=100,
        image_size=20,
        eval_every=200,
        eval_episodes=1,
        num_seed_frames=100,
        num_expl_steps=50,
        ssl_steps="all",
        normalization="spectral",
        **small,
    )
    config = dataclasses.replace(config, env=dataclasses.replace(config.env, fast_render=True))
    records = []
    train(config, records.append, trace_every_updates=10)
    final = [r.payload for r in records if isinstance(r, CheckpointRecord)][-1]
    return {"v1-states-resume.pt": resumable, "v1-pixels-ssl-spectral.pt": final}


def main() -> None:
    torch.set_num_threads(1)
    checkpoint.save(HERE / "v1-updates.pt", agent_updates())
    for name, payload in runs().items():
        checkpoint.save(HERE / name, payload)
    for path in sorted(HERE.glob("v1-*.pt")):
        print(path.name, path.stat().st_size)


if __name__ == "__main__":
    main()
