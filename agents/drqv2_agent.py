"""DrQ-v2 as an agent like any other: `train(context, emit)`, the entry point `drqv2` of varstudy.agents.

It enters through agents/plugin.py's seam as every agent does, and hands the run to agents/loop.py: a
train run (resumed from `context.resume`, or from the encoder of its dependency's checkpoint for the
paper's pretrain method) or an evaluate run (the random-action study: its dependency's saved policy,
evaluated with random actions mixed in). The loop and torch are imported when a run starts, so naming
the agent (the spec resolving it) stays cheap.
"""

from __future__ import annotations

from agents.config import AgentConfig
from agents.plugin import AgentContext, Emit, agent
from agents.records import RunSummary


@agent(config=AgentConfig)
def train(context: AgentContext, emit: Emit) -> RunSummary:
    from agents import checkpoint, loop

    config, settings = context.run, context.settings
    if config.kind == "evaluate":
        return loop.evaluate_policy(context.load_dependency(0), config, emit, kernels=settings.kernels)
    encoder = checkpoint.encoder_state(context.load_dependency(0)) if config.pretrained_encoder else None
    return loop.train(
        config,
        emit,
        trace_every_updates=settings.trace_every_updates,
        checkpoint_frames=settings.checkpoint_frames,
        resumable_every_frames=settings.resumable_every_frames,
        resume_from=context.resume,
        pretrained_encoder=encoder,
        kernels=settings.kernels,
    )
