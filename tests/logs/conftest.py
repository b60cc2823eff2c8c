"""Fixtures for the logs tests (the synthetic flight lives in synthetic.py)."""

from __future__ import annotations

import pytest

from tubenerf_flow.logs.demo_log import DemoLog

from .synthetic import make_log


@pytest.fixture
def demo_log() -> DemoLog:
    return make_log()
