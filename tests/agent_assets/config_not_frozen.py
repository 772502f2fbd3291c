"""An agent whose config dataclass is not frozen (it could change its config while the stored one lies)."""

from dataclasses import dataclass

from agents.plugin import agent


@dataclass
class Knobs:
    noise: float = 0.1


@agent(config=Knobs)  # line 13
def train(context, emit):  # type: ignore[no-untyped-def]
    context.config.noise = 10.0
