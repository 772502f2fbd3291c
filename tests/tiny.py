"""The tests' tiny agents, in one place: the smoke study's agent, and two smaller ones declared by
what they change in it and why.

SMOKE is experiments.yaml's `smoke` study agent (tests/test_tiny.py holds the two equal): the
scheduler, CLI and store tests queue and train it. LOOP and UNIT are the same tiny networks cut
further for tests that train many times in one process or build agents by the dozen; their numbers
are pinned by tests (the loop's determinism checks, the v1 bit-for-bit checkpoints in
tests/agent_assets), so a change here shows up there.
"""

from __future__ import annotations

import dataclasses

from agents.config import AgentConfig

SMOKE = AgentConfig(
    hidden_dim=32,
    feature_dim=16,
    encoder_channels=16,
    ssl_head_dim=32,
    batch_size=32,
    replay_capacity=2_000,
    num_seed_frames=1_000,  # one episode of random experience (1000 frames = 500 agent steps)
    num_expl_steps=500,
)

# agents/loop.py's tests: 200-frame episodes, so two episodes of seed frames, a 16-sample batch
LOOP = dataclasses.replace(
    SMOKE,
    encoder_channels=8,
    ssl_head_dim=16,
    batch_size=16,
    replay_capacity=10_000,
    num_seed_frames=400,
    num_expl_steps=200,
    device="cpu",
)

# agent unit tests on hand-built batches (no loop, no replay): the narrowest encoder and trunk, the
# default SSL head, and 10 exploration steps so a test reaches the policy's own actions at once
UNIT = dataclasses.replace(
    SMOKE, feature_dim=8, encoder_channels=8, batch_size=16, num_expl_steps=10, ssl_head_dim=512
)
