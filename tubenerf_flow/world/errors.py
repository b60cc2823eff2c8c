"""Typed errors of the world package; each message names the fix."""

from __future__ import annotations


class WorldError(Exception):
    """Base class of the errors raised by :mod:`tubenerf_flow.world`."""


class WorldConfigError(WorldError, ValueError):
    """A world configuration value is out of range (the message quotes it)."""


class WorldStateError(WorldError):
    """The world was used in the wrong order (for example stepped before ``reset``)."""


class RenderError(WorldError):
    """PyBullet could not render the requested view (bad pose, camera or client)."""
