"""Which agent a study-level value reaches: every method whose own agent's config has the field.

A study's (or block's, sweep's, command line's) `agent:` values apply to each of its methods whose
agent declares that field (README "Bring your own agent"): `batch_size` reaches DrQ-v2 and SB3's SAC
alike, `learning_starts` only SAC. A field that none of the study's agents has is an error at its
place. `defaults.agent` and a method's own fields are its agent's alone (checked where written).
Where agents read one value differently, DrQ-v2 is listed first, so a study of DrQ-v2 methods reads
its values exactly as before (run ids unchanged).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable

from agents import plugin
from varstudy.spec import fields as fieldtypes


@functools.cache
def schema(agent_name: str) -> type | None:
    """The agent's config dataclass: DrQ-v2's AgentConfig, or the one a plugin declares (None: none)."""
    if agent_name == plugin.BUILTIN:
        return fieldtypes.SECTIONS["agent"]
    return plugin.resolve(agent_name).config


def fields_of(agent_name: str) -> tuple[str, ...]:
    config = schema(agent_name)
    return tuple(fieldtypes.field_types(config)) if config is not None else ()


def ordered(agent_names: Iterable[str]) -> tuple[str, ...]:
    """Distinct agent names, DrQ-v2 first (it reads a shared value first), then as they come."""
    names = tuple(dict.fromkeys(agent_names))
    return tuple(sorted(names, key=lambda name: name != plugin.BUILTIN))


def having(field: str, agent_names: Iterable[str]) -> tuple[str, ...]:
    """Those of the agents whose config has `field`."""
    return tuple(name for name in agent_names if field in fields_of(name))


def all_fields(agent_names: Iterable[str]) -> list[str]:
    """Every field of the agents, for a "did you mean" among them."""
    return list(dict.fromkeys(field for name in agent_names for field in fields_of(name)))


def described(agent_names: Iterable[str]) -> str:
    """The agents as a message names them: 'drqv2 (AgentConfig), sb3-sac (SacConfig)'."""
    parts = []
    for name in agent_names:
        config = schema(name)
        parts.append(f"{name} ({config.__name__ if config is not None else 'no config'})")
    return ", ".join(parts)
