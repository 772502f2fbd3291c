"""An agent whose config is a plain class, not a dataclass: refused at the decorator's line."""

from agents.plugin import agent


class Knobs:
    noise = 0.1


@agent(config=Knobs)  # line 10
def train(context, emit):  # type: ignore[no-untyped-def]
    return None
