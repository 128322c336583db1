"""One typed declaration per setting: a dataclass field made by ``setting()`` carries the setting's default, the
values it takes (a ``Check``), a docstring and the reference value its error names. Each algorithm's settings
are one dataclass (``maddpg/settings.py`` and the variants' subclasses, ``mappo/settings.py``); from it come the
config's defaults, ``--set`` names, value checks, the nearest-name hints, ``rma3c-ray settings`` and the table
in docs/settings.md. The update rules read the same dataclass: it is their config, not a second declaration.

Pure Python (no RLlib): the update rules and their unit tests build these dataclasses directly."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Iterable


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _integer(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclass(frozen=True)
class Real:
    """A number in a range: ``ge``/``gt`` below, ``le``/``lt`` above (none: unbounded). ``finite`` False: +inf
    passes too (a clip range of inf is no clipping). ``none_ok``: None also passes (the update rules' "off", e.g.
    grad_clip None; a user cannot set None)."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    none_ok: bool = False
    finite: bool = True

    def ok(self, v) -> bool:
        if v is None:
            return self.none_ok
        return (_number(v) and not math.isnan(v) and (math.isfinite(v) or (not self.finite and v > 0))
                and (self.ge is None or v >= self.ge)
                and (self.gt is None or v > self.gt) and (self.le is None or v <= self.le)
                and (self.lt is None or v < self.lt))

    @property
    def text(self) -> str:
        lo, hi = (self.ge, "[") if self.ge is not None else (self.gt, "("), \
            (self.le, "]") if self.le is not None else (self.lt, ")")
        if lo[0] is not None and hi[0] is not None:
            return f"a number in {lo[1]}{lo[0]:g}, {hi[0]:g}{hi[1]}"
        if lo[0] is not None:
            return f"a{' finite' if self.finite else ''} number {'>=' if self.ge is not None else '>'} {lo[0]:g}"
        if hi[0] is not None:
            return f"a finite number {'<=' if self.le is not None else '<'} {hi[0]:g}"
        return "a finite number"


@dataclass(frozen=True)
class Integer:
    ge: int = 0
    le: int | None = None

    def ok(self, v) -> bool:
        return _integer(v) and v >= self.ge and (self.le is None or v <= self.le)

    @property
    def text(self) -> str:
        return f"an integer >= {self.ge}" if self.le is None else f"an integer in [{self.ge}, {self.le}]"


@dataclass(frozen=True)
class Flag:
    def ok(self, v) -> bool:
        return isinstance(v, bool)

    text = "true or false"


@dataclass(frozen=True)
class OneOf:
    values: tuple

    def ok(self, v) -> bool:
        return isinstance(v, str) and v in self.values

    @property
    def text(self) -> str:
        return f"one of {', '.join(self.values)}"


@dataclass(frozen=True)
class Layers:
    def ok(self, v) -> bool:
        return isinstance(v, (list, tuple)) and len(v) >= 1 and all(_integer(h) and h > 0 for h in v)

    text = "a list of positive layer sizes"


Check = Real | Integer | Flag | OneOf | Layers


def setting(default, check: Check | None, doc: str, ref: str = "", *, user: bool = True) -> Any:
    """A dataclass field for one setting. ``ref``: what its error names beside the range ("paper: 0.01",
    "0: off"); ``user`` False: a field the rule reads that users set elsewhere (d: a task setting) or never."""
    meta = {"check": check, "doc": doc, "ref": ref, "user": user}
    if isinstance(default, list):
        raise TypeError("a setting's default must be immutable (a tuple, not a list)")
    return dataclasses.field(default=default, metadata=meta)


def declared(cls) -> tuple:
    """The user settings of a settings dataclass (class or instance), in declaration order (base first)."""
    return tuple(f for f in dataclasses.fields(cls) if f.metadata.get("user"))


def names(cls) -> tuple:
    return tuple(f.name for f in declared(cls))


def problem(f: dataclasses.Field, value) -> str | None:
    """The one-line reason ``value`` is not a value of setting ``f``, or None."""
    check = f.metadata.get("check")
    if check is None or check.ok(value):
        return None
    ref = f.metadata.get("ref")
    return f"{f.name} must be {check.text}{f' ({ref})' if ref else ''}, got {value!r}"


def first_problem(cls, values, user_only: bool = False) -> str | None:
    """The first field of ``cls`` (``user_only``: of its user settings) whose value, the attribute of ``values``
    of its name, its check refuses."""
    for f in declared(cls) if user_only else dataclasses.fields(cls):
        if f.metadata.get("check") is not None and hasattr(values, f.name):
            why = problem(f, getattr(values, f.name))
            if why:
                return why
    return None


class CheckedSettings:
    """Mixed into a settings dataclass: every field is checked when it is made (a ValueError naming the field),
    so an update rule never runs on values a config would refuse."""

    def __post_init__(self):
        why = first_problem(type(self), self)
        if why:
            raise ValueError(why)


def table(rows: Iterable[tuple]) -> str:
    """A markdown table of (algorithms, settings dataclass[, defaults that differ from the declared]) rows: name,
    default, values, what it does; the algorithms that share a setting's every column share its line."""
    out = ["| setting | algorithms | default | values | what it does |", "|---|---|---|---|---|"]
    seen: dict[str, list] = {}
    for algos, cls, *other in rows:
        defaults = other[0] if other else {}
        for f in declared(cls):
            ref = f" ({f.metadata['ref']})" if f.metadata["ref"] else ""
            key = (f.name, repr(defaults.get(f.name, f.default)), f.metadata["check"].text + ref, f.metadata["doc"])
            seen.setdefault(key, []).append(algos)
    for (name, default, text, doc), algos in seen.items():
        out.append(f"| `{name}` | {', '.join(algos)} | `{default}` | {text} | {doc} |")
    return "\n".join(out) + "\n"
