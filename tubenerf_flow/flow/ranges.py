"""A setting's range, declared once beside its field: ``steps: Annotated[int, Range(10, 300)] = 300``.

The engine reads it to check ``-s`` and profile values (naming the key and the range), ``params``
prints it, and a config's ``__post_init__`` calls :func:`check_ranges` so that the library refuses
the same values when it is used without the engine. Imports nothing but the standard library: every
layer may import it (README "Imports go one way").
"""

from __future__ import annotations

import functools
import math
import typing
from dataclasses import dataclass


@dataclass(frozen=True)
class Range:
    """``lo <= value <= hi``, None for no bound; ``ends`` as in mathematics: ``"(]"`` leaves ``lo``
    itself out, ``"[)"`` ``hi``. In steps of ``step`` from ``lo`` (or from 0) where given; for a tuple,
    each item, and ``n`` items where given."""

    lo: float | None = None
    hi: float | None = None
    ends: str = "[]"
    step: int | None = None
    n: int | None = None

    def __post_init__(self) -> None:
        if self.ends not in ("[]", "[)", "(]", "()"):
            raise ValueError(f"Range ends must be one of [], [), (], (), got {self.ends!r}")

    @property
    def open_lo(self) -> bool:
        return self.ends[0] == "("

    @property
    def open_hi(self) -> bool:
        return self.ends[1] == ")"

    def __str__(self) -> str:
        if self.lo is not None and self.hi is not None:
            s = f"in {self.ends[0]}{self.lo:g}, {self.hi:g}{self.ends[1]}"
        elif self.lo is not None:
            s = f"{'>' if self.open_lo else '>='} {self.lo:g}"
        elif self.hi is not None:
            s = f"{'<' if self.open_hi else '<='} {self.hi:g}"
        else:
            s = "any number"
        if self.step and (self.lo or 0) % self.step == 0:
            s = f"a multiple of {self.step} {s}"
        elif self.step:
            s = f"{s}, in steps of {self.step} from {self.lo:g}"
        if self.n is None:
            return s
        return f"{self.n} values" + ("" if s == "any number" else f", each {s}")

    def holds(self, x: float) -> bool:
        """Whether one number is in the range (NaN never is)."""
        return (not math.isnan(x)
                and (self.lo is None or (x > self.lo if self.open_lo else x >= self.lo))
                and (self.hi is None or (x < self.hi if self.open_hi else x <= self.hi))
                and (not self.step or (x - (self.lo or 0)) % self.step == 0))

    def refusal(self, name: str, value) -> str | None:
        """The message refusing ``value`` for the setting ``name``, or None where it is in range
        (None, an unset optional, always is)."""
        if value is None:
            return None
        items = value if isinstance(value, (tuple, list)) else (value,)
        if (self.n is None or len(items) == self.n) and all(self.holds(float(x)) for x in items):
            return None
        shown = list(value) if isinstance(value, tuple) else value
        return f"{name} must be {self}, got {shown!r}"


@functools.cache
def field_ranges(cls: type) -> dict[str, Range]:
    """The :class:`Range` of each field of the dataclass ``cls`` that declares one (its MRO's too)."""
    out = {}
    for name, hint in typing.get_type_hints(cls, include_extras=True).items():
        found = [m for m in getattr(hint, "__metadata__", ()) if isinstance(m, Range)]
        if found:
            out[name] = found[0]
    return out


def check_ranges(obj) -> None:
    """Raise ``ValueError`` naming the first field of the dataclass instance ``obj`` outside its range."""
    for name, r in field_ranges(type(obj)).items():
        msg = r.refusal(name, getattr(obj, name))
        if msg:
            raise ValueError(msg)

