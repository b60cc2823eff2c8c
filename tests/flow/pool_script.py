"""A process that fans slow tasks out on the local executor's pool, as a stage worker does
(SIGTERM raises KeyboardInterrupt, as in ``tubenerf_flow.flow.worker``); it prints its pool's
pids once every worker has started. Run: python pool_script.py SECONDS_PER_TASK."""

from __future__ import annotations

import os
import signal
import sys
import time


def nap(state, seconds: float) -> int:
    print(f"pid {os.getpid()}", flush=True)
    time.sleep(seconds)
    return os.getpid()


def _interrupt(*_):
    raise KeyboardInterrupt


if __name__ == "__main__":
    from tubenerf_flow.flow.executors import LocalExecutor

    signal.signal(signal.SIGTERM, _interrupt)
    try:
        LocalExecutor(workers=2).map(nap, [float(sys.argv[1])] * 8)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(130)
