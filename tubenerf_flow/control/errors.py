"""Typed errors of the control package; each message names the fix."""

from __future__ import annotations


class ControlError(Exception):
    """Base class of the errors raised by :mod:`tubenerf_flow.control`."""


class EmptySetError(ControlError):
    """A tightened constraint set (X̄ = X ⊖ Z or Ū = U ⊖ K S) is empty."""


class UnstableDesignError(ControlError):
    """An observer or ancillary gain does not give a Schur-stable matrix."""


class ReferenceOutsideError(ControlError):
    """A reference trajectory leaves the tightened state set X̄."""

    def __init__(self, step: int, message: str):
        super().__init__(message)
        self.step = step


class InfeasibleMPCError(ControlError):
    """The RTMPC QP (eq. ofrtmpc) has no solution at a step.

    ``step`` is the time step t of the closed loop and ``binding`` a short description of the
    constraint that cannot be met (for example ``"x̄_0 pz"``).
    """

    def __init__(self, step: int, binding: str, message: str):
        super().__init__(message)
        self.step = step
        self.binding = binding
