"""Ray executor: fans a stage's work items out over a Ray cluster (``--executor ray``).

Each worker is a Ray actor that calls ``setup`` once (a NeRF or a policy stays loaded per
actor) and then ``task(state, item)`` for the items it is given. Items come back in order,
so results are identical to the local executor's. Ray starts only when a stage that fans
out actually runs (the first ``map``): a no-op run never imports it. With ``address`` it
joins a running cluster; without it, a local Ray with ``workers`` CPUs is started for the stage.
Tasks must write big results to the stage's output folder and return small things (file names and
digests), never big arrays. (The runner, given a Ray address, builds whole stages on the cluster
instead, each with a process pool on its node: flow/ray_cluster.py.)
"""

from __future__ import annotations

import os
from typing import Any, Callable, Iterable


class RayExecutor:
    kind = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None):
        self.address, self.workers = address, workers
        self._ray: Any = None

    def _start(self):
        if self._ray is None:
            try:
                import ray
            except ImportError:
                raise RuntimeError("the ray executor needs Ray: pip install '.[ray]' (or use --executor local)") from None
            if not ray.is_initialized():
                env = {"env_vars": {"PYTHONPATH": os.environ.get("PYTHONPATH", "")}}
                if self.address:
                    ray.init(address=self.address, runtime_env=env, log_to_driver=False)
                else:
                    ray.init(num_cpus=self.workers or os.cpu_count(), include_dashboard=False,
                             runtime_env=env, log_to_driver=False, configure_logging=False, _temp_dir=_ray_tmp())
            self._ray = ray
        return self._ray

    def map(self, task: Callable, items: Iterable, setup: Callable | None = None, setup_args: tuple = ()) -> list:
        items = list(items)
        if not items:
            return []
        ray = self._start()
        from ray.util import ActorPool

        @ray.remote(num_cpus=1)
        class Worker:
            def __init__(self, setup_fn, args):
                self.state = setup_fn(*args) if setup_fn else None

            def run(self, fn, item):
                return fn(self.state, item)

        n = max(1, min(len(items), int(self.workers or ray.cluster_resources().get("CPU", 1))))
        actors = [Worker.remote(setup, setup_args) for _ in range(n)]
        try:
            return list(ActorPool(actors).map(lambda a, it: a.run.remote(task, it), items))
        finally:
            for a in actors:
                ray.kill(a)

    def close(self) -> None:
        if self._ray is not None and not self.address:
            self._ray.shutdown()


def _ray_tmp() -> str:
    """Ray's session folder: under the temporary directory, unless that path is too long for the
    Unix sockets Ray puts there (107 bytes): a stage's TMPDIR lies deep inside the store."""
    import tempfile

    tmp = tempfile.gettempdir()
    return os.path.join(tmp if len(tmp) <= 40 else "/tmp", "ray")
