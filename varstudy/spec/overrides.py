"""Command-line overrides: `--set agent.lr=3e-4`, `--seeds 3`, `--obs states`, `--task T`, `--method M`.

They shrink or vary any study without editing the file (`--set budget.frames=20000` for a CPU;
`--task cartpole_balance` for one task of a study that a machine cannot train whole at once).
They apply last, on top of the file's defaults, method, study and sweep values, so the effective
values are what each run's id hashes: a study submitted with `--obs states` is a different set of
runs from the same study in pixels. `run.*` keys set worker settings (not hashed). `agent.*` keys reach
every method of the study whose agent's config has the field (varstudy/spec/agent_fields.py), so they
are checked when the study is expanded, against its agents.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from agents.config import RENAMED, renamed_message
from agents.settings import KERNELS
from varstudy.spec import fields as fieldtypes
from varstudy.spec.errors import Loc, SpecError, closest, describe_value
from varstudy.spec.model import Layer, Overlay, Setting
from varstudy.spec.schema_base import RUN_KEYS
from varstudy.spec.yaml_loader import NumberTooLong, resolve_plain


@dataclass(frozen=True, slots=True)
class Overrides:
    """What the command line changes; `sets` are "section.field=value" strings."""

    sets: tuple[str, ...] = ()
    seeds: int | None = None  # each block keeps its first N seeds (a range grows or shrinks to N)
    obs: str | None = None  # shorthand for --set env.obs=...
    # only these tasks' / methods' runs (and the runs they depend on); their ids do not change
    tasks: tuple[str, ...] = ()
    methods: tuple[str, ...] = ()

    def arguments(self) -> tuple[str, ...]:
        """The overrides as command-line words, for the study's record."""
        words = [f"--set {text}" for text in self.sets]
        words += [f"--seeds {self.seeds}"] if self.seeds is not None else []
        words += [f"--obs {self.obs}"] if self.obs is not None else []
        words += [f"--task {task}" for task in self.tasks] + [f"--method {method}" for method in self.methods]
        return tuple(words)

    def parsed(self) -> tuple[Overlay, Layer]:
        """The hashed overlay (agent/env/budget) and the worker settings; SpecError on a bad argument."""
        if self.seeds is not None and (isinstance(self.seeds, bool) or not isinstance(self.seeds, int)
                                       or self.seeds <= 0):
            raise SpecError(f"--seeds: expected a positive integer, found {self.seeds!r}",
                            loc=Loc(f"--seeds {self.seeds}", 0, 0), key_path="--seeds",
                            expected="a positive integer", found=repr(self.seeds))
        sections: dict[str, dict[str, Setting]] = {"agent": {}, "env": {}, "budget": {}, "run": {}}
        items = [(text, text) for text in self.sets]
        if self.obs is not None:
            items.append((f"env.obs={self.obs}", f"--obs {self.obs}"))
        for text, shown in items:
            section, name, setting = _parse_one(text, shown)
            if name in sections[section]:
                raise SpecError(f"{section}.{name} is set twice on the command line", loc=setting.loc,
                                key_path=f"{section}.{name}", expected="one value", found="two")
            sections[section][name] = setting
        run = sections.pop("run")
        return Overlay(**sections), run


def _parse_one(text: str, shown: str) -> tuple[str, str, Setting]:
    loc = Loc(shown if shown.startswith("--") else f"--set {shown}", 0, 0)
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise SpecError(f"--set {text!r}: expected key=value, e.g. budget.frames=20000", loc=loc,
                        key_path=key, expected="key=value", found=text)
    section, _, name = key.partition(".")
    allowed = known_keys(fieldtypes.field_types(fieldtypes.SECTIONS["agent"]))
    renamed = renamed_message(name, section) if section == "agent" else None
    if renamed:
        raise SpecError(f"--set {renamed}", loc=loc, key_path=key, expected=RENAMED[name][0], found=key)
    if section == "agent" and name.isidentifier():  # checked against the study's agents (expansion.py)
        allowed.append(key)
    if key not in allowed or key == "env.task":
        hint = "; tasks are chosen by the study (--task T keeps one of them)" if key == "env.task" else ""
        raise unknown_key(key, loc, allowed, hint)
    try:
        value = resolve_plain(raw.strip())
        if section == "run":
            return section, name, Setting(_run_value(name, value, loc), loc, key)
        if section == "agent":  # as written: each agent it reaches reads it with its own field's type
            return section, name, Setting(value, loc, key)
    except NumberTooLong as error:
        raise SpecError(f"{key}: {error}", loc=loc, key_path=key, expected="a shorter number",
                        found=error.text[:20] + "...") from None
    cls = fieldtypes.SECTIONS[section]
    try:
        value = fieldtypes.coerce_field(cls, name, value)
    except fieldtypes.FieldProblem as problem:
        raise SpecError(f"{key}: {problem}", loc=loc, key_path=key, expected=problem.expected,
                        found=problem.found, suggestion=problem.suggestion) from None
    return section, name, Setting(value, loc, key)


def known_keys(agent_fields: Iterable[str]) -> list[str]:
    """Every key `--set` takes, with these agent fields (a study's agents' fields, or DrQ-v2's)."""
    keys = [f"agent.{field}" for field in agent_fields]
    keys += [f"{s}.{f}" for s in ("env", "budget") for f in fieldtypes.field_types(fieldtypes.SECTIONS[s])]
    return keys + [f"run.{k}" for k in RUN_KEYS]


def unknown_key(key: str, loc: Loc, allowed: Sequence[str], hint: str = "") -> SpecError:
    return SpecError(f"--set: unknown key '{key}'{hint}", loc=loc, key_path=key,
                     expected="agent.X, env.X, budget.X or run.X", found=key,
                     suggestion=closest(key, allowed))


def _run_value(name: str, value: object, loc: Loc) -> object:
    if name == "resumable_every_frames" and value is None:
        return None
    if name == "kernels":
        if value in KERNELS:
            return value
        found = describe_value(value)
        raise SpecError(f"run.kernels: expected one of {', '.join(KERNELS)}, found {found}", loc=loc,
                        key_path="run.kernels", expected=", ".join(KERNELS), found=found,
                        suggestion=closest(str(value), KERNELS))
    if name == "checkpoint_frames":
        parts = [] if value in (None, "") else [resolve_plain(p) for p in str(value).split(",")]
        if all(isinstance(p, int) and not isinstance(p, bool) and p > 0 for p in parts):
            return tuple(parts)
    elif isinstance(value, int) and not isinstance(value, bool) and value > 0:
        return value
    raise SpecError(f"run.{name}: expected a positive integer, found {describe_value(value)}", loc=loc,
                    key_path=f"run.{name}", expected="a positive integer", found=describe_value(value))
