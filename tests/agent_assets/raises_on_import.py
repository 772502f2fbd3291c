"""An agent module that raises while it is imported (a missing setting, say)."""

from agents.plugin import agent

SETTINGS: dict[str, str] = {}
WIDTH = int(SETTINGS["width"])  # line 6: KeyError at import


@agent()
def train(context, emit):  # type: ignore[no-untyped-def]
    return None
