"""Executors: same results in the same order whatever the executor; setup once per worker."""

from __future__ import annotations

import os

from tubenerf_flow.flow.executors import LocalExecutor, SerialExecutor, make_executor


def _setup(base):
    return {"base": base, "pid": os.getpid()}


def _task(state, item):
    return state["base"] + item * item, state["pid"]


def test_local_pool_matches_serial_and_sets_up_once_per_worker():
    items = list(range(40))
    serial = SerialExecutor().map(_task, items, setup=_setup, setup_args=(10,))
    pool = LocalExecutor(workers=2).map(_task, items, setup=_setup, setup_args=(10,))
    assert [r for r, _ in pool] == [r for r, _ in serial] == [10 + i * i for i in items]
    assert len({pid for _, pid in pool}) <= 2 and os.getpid() not in {pid for _, pid in pool}


def test_make_executor_kinds():
    assert make_executor({"kind": "serial"}).kind == "serial"
    assert make_executor({"kind": "local", "workers": 3}).workers == 3
