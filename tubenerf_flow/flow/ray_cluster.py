"""Whole stages built as Ray tasks on a cluster (``--executor ray --ray-address ADDR``); the fan-out
inside a stage is flow/ray_executor.py's.

The runner stays the one committer. For each stage it builds, it sends the stage's spec
and its inputs (each input folder a tar, put in Ray's object store once per run and shared by every
task that reads it) to a task, which unpacks them in a scratch folder on its node, runs the stage's
worker process there (its fan-out a process pool on that node), and returns the output folder as a
tar with the stage log and the node's id. The runner unpacks it into its staging folder and commits
it as a local build: same digests, same manifests, and no file system is shared. The project's code
travels as Ray's ``runtime_env`` (``working_dir`` the project, ``py_modules`` this package where the
project does not hold it). A node that dies mid-stage loses only its task: Ray runs it again
(``max_retries``) elsewhere, and nothing of the lost attempt reaches the store.
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import tarfile
import threading
import time
from pathlib import Path
from typing import Any

MAX_RETRIES = 3
"""Attempts Ray makes again at a stage whose node or worker died (a stage's own error is not retried)."""
STOP_GRACE_S = 5.0
"""Seconds a cancelled stage task gets to stop its stage and remove its scratch before it is killed."""
SCRATCH = "tubenerf-raytask-"
"""A task's scratch folder on its node, in the temporary directory: SCRATCH + ``STAGE-NODE.PID.RANDOM``."""


class RayStages:
    """Builds stages as Ray tasks on the cluster at ``executor["address"]`` (see the module's notes).
    ``executor["resources"]``: what each stage task asks for (default ``{"CPU": 1}``; ``CPU`` and ``GPU``
    are Ray's, other names custom resources of the nodes); the stage's fan-out gets that many CPUs."""

    def __init__(self, executor: dict, root: Path, store: Path):
        self.address, self.root, self.store = executor["address"], Path(root), Path(store)
        self.resources = {"CPU": 1, **executor.get("resources", {})}
        self._ray: Any = None
        self._task: Any = None
        self._blobs: dict[str, Any] = {}  # input digest -> its tar in the object store
        self._refs: set = set()  # tasks in flight, cancelled on an interrupt
        self._cancelled_at = 0.0  # when cancel() asked them to stop (time.monotonic)
        self._lock = threading.Lock()

    def start(self) -> None:
        """Join the cluster, the project's code sent with it; an address nobody answers is bad input."""
        import logging

        try:
            import ray
        except ImportError:
            from tubenerf_flow.flow.config import ConfigError

            raise ConfigError("--ray-address needs Ray: pip install '.[ray]' (or leave the address out)") from None
        check_address(self.address)
        try:
            ray.init(address=self.address, runtime_env=self._runtime_env(), log_to_driver=False,
                     logging_level=logging.WARNING)
        except (ConnectionError, ValueError, RuntimeError, OSError) as e:
            raise _refused(self.address, e) from None
        res = dict(self.resources)
        self._task = ray.remote(_build_on_node).options(
            num_cpus=res.pop("CPU"), num_gpus=res.pop("GPU", 0), resources=res or None, max_retries=MAX_RETRIES)
        self._ray = ray

    def _runtime_env(self) -> dict:
        """The project (``working_dir``, less the store, .git, .venv and what .gitignore names) and,
        where the project does not hold it, this package (``py_modules``): every node runs the driver's code."""
        package = Path(__file__).resolve().parents[1]
        env: dict = {"excludes": ["*.pyc"]}  # Ray leaves out .git, .venv, __pycache__ and what .gitignore names
        if not _inside(self.root, package):
            env["working_dir"] = str(self.root)
            if _inside(self.store, self.root):
                env["excludes"].append("/" + self.store.resolve().relative_to(self.root.resolve()).as_posix())
        if not _inside(package, self.root):
            env["py_modules"] = [str(package)]
        return env

    def build(self, spec: dict, staging: Path, log_path: Path, stop: threading.Event) -> tuple[dict, int]:
        """Build the stage ``spec`` names on the cluster; its output lands in ``staging`` and its log at
        ``log_path``. Returns (the worker's result, its exit code), as a local build does."""
        ray = self._ray
        if stop.is_set():
            return {"status": "error", "message": "interrupted"}, 1
        names = list(spec["inputs"])
        blobs = [self._blob(spec["inputs"][n]["digest"], Path(spec["inputs"][n]["path"])) for n in names]
        code = self._code_paths(spec)
        send = {k: v for k, v in spec.items() if k not in ("root", "file", "out", "log_path", "result", "tmp")}
        send.update(code, after_stage=None, workers=max(1, int(self.resources["CPU"])))
        ref = self._task.remote(send, names, *blobs)
        with self._lock:
            self._refs.add(ref)
        try:
            while not ray.wait([ref], timeout=0.5)[0]:
                if self._cancelled_at and time.monotonic() - self._cancelled_at > STOP_GRACE_S:  # still running: kill it
                    ray.cancel(ref, force=True)
                    return {"status": "error", "message": "interrupted"}, 1
            done = ray.get(ref)
        except ray.exceptions.RayError as e:
            why = str(e).strip().splitlines()[0] if str(e).strip() else ""
            return {"status": "error", "message": f"stage {spec['stage']} failed on the Ray cluster ({type(e).__name__}: "
                                                  f"{why}); a stage whose node dies is retried {MAX_RETRIES} times"}, 1
        finally:
            with self._lock:
                self._refs.discard(ref)
        log_path.write_text(f"ran on Ray node {done['node']} ({done['ip']})\n{done['log']}")
        if done["out"]:
            _unpack(done["out"], staging)
        return done["result"], done["rc"]

    def _blob(self, digest: str, path: Path) -> Any:
        with self._lock:
            if digest not in self._blobs:
                self._blobs[digest] = self._ray.put(_pack(path))
            return self._blobs[digest]

    def _code_paths(self, spec: dict) -> dict:
        """Where the stage's file and the project root are on a node: relative to the project
        (``working_dir``) or, for a project inside this package (a wheel's), to the package."""
        package = Path(__file__).resolve().parents[1]
        base, where = (package, "package") if _inside(self.root, package) else (self.root.resolve(), "project")
        return {"code": where, "root": self.root.resolve().relative_to(base).as_posix(),
                "file": Path(spec["file"]).resolve().relative_to(base).as_posix()}

    def cancel(self) -> None:
        """Stop the stages in flight (an interrupt): each task stops its stage process and sends nothing."""
        self._cancelled_at = time.monotonic()
        with self._lock:
            refs = list(self._refs)
        for ref in refs:
            try:  # not forced: the task stops its stage process and removes its scratch folder
                self._ray.cancel(ref)
            except Exception:  # noqa: BLE001 - already finished or lost: nothing to stop
                pass

    def close(self) -> None:
        if self._ray is not None:
            self._ray.shutdown()
            self._ray = None


def _build_on_node(spec: dict, names: list[str], *blobs: bytes) -> dict:
    """The Ray task: the stage's inputs unpacked in a scratch folder on this node, its worker process
    run there, and back ``{"result", "rc", "out": the output folder as a tar, "log", "node", "ip"}``."""
    import json
    import shutil
    import tempfile

    import ray

    from tubenerf_flow.flow.graph import import_path
    from tubenerf_flow.flow.store import _read_json
    from tubenerf_flow.flow.worker import spawn

    node, ip = ray.get_runtime_context().get_node_id(), ray.util.get_node_ip_address()
    _sweep_scratch(Path(tempfile.gettempdir()))
    scratch = Path(tempfile.mkdtemp(prefix=f"{SCRATCH}{spec['stage']}-{node[:12]}.{os.getpid()}."))
    try:
        mismatch = _version_mismatch(spec["versions"])
        if mismatch:
            return {"result": {"status": "error", "message": f"Ray node {ip}: {mismatch}; install the driver's lock "
                               "(requirements.txt) on every node"}, "rc": 1, "out": b"", "log": "", "node": node, "ip": ip}
        for name, blob in zip(names, blobs):
            spec["inputs"][name]["path"] = str(_unpack(blob, scratch / "in" / name))
        base = Path(__file__).resolve().parents[1] if spec["code"] == "package" else Path.cwd()
        root, out, tmp = base / spec["root"], scratch / "out", scratch / "tmp"
        out.mkdir()
        tmp.mkdir()
        spec.update(root=str(root), file=str(base / spec["file"]), out=str(out), log_path=str(scratch / "stage.log"),
                    result=str(scratch / "result.json"), tmp=str(tmp), runner_pid=os.getpid(),
                    executor={"kind": "local", "workers": spec["workers"]})
        (scratch / "spec.json").write_text(json.dumps(spec))
        package_parent = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ, TMPDIR=str(tmp),
                   PYTHONPATH=os.pathsep.join(filter(None, [import_path(root), package_parent, os.environ.get("PYTHONPATH")])))
        rc, piped = spawn(scratch / "spec.json", env, track=_stopped_on_exit)
        result = _read_json(scratch / "result.json") or piped
        log = (scratch / "stage.log").read_text(errors="replace") if (scratch / "stage.log").is_file() else ""
        return {"result": result, "rc": rc, "out": _pack(out) if result.get("status") == "ok" else b"",
                "log": log, "node": node, "ip": ip}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _sweep_scratch(tmp: Path) -> None:
    """Remove the scratch folders of tasks whose process is gone (a worker killed, a cancel forced)."""
    import re
    import shutil

    from tubenerf_flow.flow.store import _pid_alive

    for p in tmp.glob(SCRATCH + "*"):
        if re.fullmatch(r"\w+-[0-9a-f]{12}\.\d+\.\w+", p.name[len(SCRATCH):]) and not _pid_alive(p.name):
            shutil.rmtree(p, ignore_errors=True)


@contextlib.contextmanager
def _stopped_on_exit(proc):
    """The stage process does not outlive the task: a cancelled task (KeyboardInterrupt) stops it."""
    try:
        yield
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()


def _version_mismatch(versions: dict[str, str]) -> str:
    """The first library whose version here differs from the driver's (they enter the stage key)."""
    from importlib import metadata

    for name, want in versions.items():
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            have = "absent"
        if have != want:
            return f"{name} {have} here, {want} on the driver"
    return ""


def _pack(folder: Path) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(folder, arcname=".")
    return buf.getvalue()


def _unpack(blob: bytes, dest: Path) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(blob)) as tar:
        tar.extractall(dest, filter="data")
    return dest


def check_address(address: str, timeout_s: float = 10.0) -> None:
    """Refuse (ConfigError) a ``HOST:PORT`` where nothing listens: Ray itself would wait for ever
    (``auto`` and ``ray://`` addresses are left to Ray to find)."""
    import socket

    host, _, port = address.rpartition(":")
    if address == "auto" or "://" in address or not port.isdigit():
        return
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise _refused(address, e) from None


def _refused(address: str, e: BaseException) -> Exception:
    from tubenerf_flow.flow.config import ConfigError

    why = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return ConfigError(f"Ray address {address!r} (--ray-address or [executor] address): no cluster joined ({why}); "
                       "start one with `ray start --head` and give its address, HEAD:6379")


def _inside(path: Path, folder: Path) -> bool:
    return Path(path).resolve().is_relative_to(Path(folder).resolve())
