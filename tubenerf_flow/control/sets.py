"""Axis-aligned boxes, the constraint sets of the RTMPC (X, U, W, V, S, Z, X̄, Ū).

For boxes the set operations of the paper (Sec. IV-A, "Preliminary") are exact and cheap:

    A ⊕ B = [lo_A + lo_B, hi_A + hi_B]          (Minkowski sum)
    A ⊖ B = [lo_A - lo_B, hi_A - hi_B]          (Pontryagin difference)
    M A  ⊆ [M c - |M| r, M c + |M| r]            (linear map, tight outer box; c centre, r half-width)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tubenerf_flow.control.errors import ControlError


@dataclass(frozen=True, eq=False)
class Box:
    """The box {x | lo <= x <= hi}; lo, hi: (n,). Empty when some lo_i > hi_i."""

    lo: np.ndarray
    """Lower corner (n,)."""
    hi: np.ndarray
    """Upper corner (n,)."""

    def __post_init__(self) -> None:
        lo = np.array(self.lo, dtype=float).reshape(-1)
        hi = np.array(self.hi, dtype=float).reshape(-1)
        if lo.shape != hi.shape:
            raise ControlError(f"Box lo {lo.shape} and hi {hi.shape} must have the same shape")
        if np.isnan(lo).any() or np.isnan(hi).any():
            raise ControlError(f"Box bounds must not be NaN, got lo={lo.tolist()} hi={hi.tolist()}")
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @classmethod
    def symmetric(cls, half_width: np.ndarray) -> "Box":
        """The box [-h, h]."""
        h = np.asarray(half_width, dtype=float)
        return cls(-h, h)

    @property
    def dim(self) -> int:
        return int(self.lo.shape[0])

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    @property
    def half_width(self) -> np.ndarray:
        return 0.5 * (self.hi - self.lo)

    def is_empty(self) -> bool:
        return bool(np.any(self.lo > self.hi))

    def minkowski(self, other: "Box") -> "Box":
        """self ⊕ other."""
        return Box(self.lo + other.lo, self.hi + other.hi)

    def pontryagin(self, other: "Box") -> "Box":
        """self ⊖ other (may be empty: check :meth:`is_empty`)."""
        return Box(self.lo - other.lo, self.hi - other.hi)

    def translate(self, offset: np.ndarray) -> "Box":
        return Box(self.lo + offset, self.hi + offset)

    def linear_map(self, m: np.ndarray) -> "Box":
        """Smallest box containing M self, M: (k, n)."""
        m = np.asarray(m, dtype=float)
        c = m @ self.centre
        r = np.abs(m) @ self.half_width
        return Box(c - r, c + r)

    def select(self, idx: slice | np.ndarray | list[int]) -> "Box":
        """The projection onto some coordinates."""
        return Box(self.lo[idx], self.hi[idx])

    def contains(self, x: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Whether x: (..., n) lies in the box (within ``tol``); returns (...,) bool."""
        x = np.asarray(x, dtype=float)
        return np.all((x >= self.lo - tol) & (x <= self.hi + tol), axis=-1)

    def clip(self, x: np.ndarray) -> np.ndarray:
        """Projection of x: (..., n) onto the box."""
        return np.clip(x, self.lo, self.hi)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n points uniform in the box, (n, dim)."""
        if self.is_empty():
            raise ControlError(f"cannot sample the empty box lo={self.lo.tolist()} hi={self.hi.tolist()}")
        return rng.uniform(self.lo, self.hi, size=(n, self.dim))

    @classmethod
    def bounding(cls, points: np.ndarray) -> "Box":
        """Outer axis-aligned bounding box of points (..., n)."""
        p = np.asarray(points, dtype=float).reshape(-1, np.shape(points)[-1])
        return cls(p.min(axis=0), p.max(axis=0))

    def to_json(self) -> dict:
        return {"lo": self.lo.tolist(), "hi": self.hi.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> "Box":
        return cls(np.array(d["lo"], dtype=float), np.array(d["hi"], dtype=float))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Box) and np.array_equal(self.lo, other.lo) and np.array_equal(self.hi, other.hi)

    def __repr__(self) -> str:
        return f"Box(lo={np.round(self.lo, 4).tolist()}, hi={np.round(self.hi, 4).tolist()})"
