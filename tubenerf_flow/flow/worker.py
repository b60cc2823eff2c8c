"""Runs one stage in its own process: ``python -m tubenerf_flow.flow.worker SPEC FD``.

Its stdout, stderr and logging go to the stage log; progress events go to the pipe FD as
JSON lines; the outcome goes to the spec's result file. The runner points TMPDIR at a folder
beside the staging folder (``spec["tmp"]``), which this process empties on any exit it sees and the
runner removes after it: a stage process that dies leaves only folders inside the store's staging
area behind, never anything in the system temp directory.

The spec may name an after-stage hook, ``{"call": "package.module:function", "arg": ...}``: once
the stage's output is finished, ``function(arg, stage_module, artifact)`` runs in this process
(the CLI streams each output to a viewer this way). The engine only resolves and calls it; a hook that
fails is a warning in the stage log, never a failed stage.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import threading
import traceback
from pathlib import Path


def main(spec_path: str, fd: int) -> int:
    try:
        spec = json.loads(Path(spec_path).read_text())
        log = open(spec["log_path"], "w", buffering=1)
    except OSError as e:  # the disk filled before the stage could start: say so to the runner, never a traceback
        with os.fdopen(fd, "w") as pipe:
            result = no_space_result(e, spec_path) or {"status": "error", "message": f"{type(e).__name__}: {e}"}
            pipe.write(json.dumps({"event": "result", "result": result}) + "\n")
        return 1
    os.dup2(log.fileno(), 1)
    os.dup2(log.fileno(), 2)
    sys.stdout = sys.stderr = log
    logging.basicConfig(level=logging.INFO, stream=log, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    signal.signal(signal.SIGTERM, lambda *a: (_ for _ in ()).throw(KeyboardInterrupt()))
    _stop_with_runner(spec["runner_pid"])
    events = os.fdopen(fd, "w", buffering=1)
    lock = threading.Lock()

    def emit(event: dict) -> None:
        with lock:
            try:
                events.write(json.dumps(event) + "\n")
            except (BrokenPipeError, ValueError):
                pass

    from tubenerf_flow.flow.api import Artifact, Context, QualityError, StageError
    from tubenerf_flow.flow.executors import make_executor
    from tubenerf_flow.flow.graph import import_path, load_module, load_stage

    path = import_path(Path(spec["root"]))
    if path:
        sys.path.insert(0, path)
    result: dict = {"status": "error"}
    executor = None
    try:
        stage = load_stage(spec["stage"], Path(spec["file"]))
        params = stage.params_cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec["params"].items()})
        inputs = {n: Artifact(n, Path(a["path"]), a["digest"], a["params"], a["metrics"]) for n, a in spec["inputs"].items()}
        inputs.update({n: None for n in spec["unused"]})
        executor = make_executor(spec["executor"])
        ctx = Context(stage=spec["stage"], out=Path(spec["out"]), device=spec["device"], executor=executor,
                      emit=emit, log=logging.getLogger(f"stage.{spec['stage']}"))
        logging.getLogger(f"stage.{spec['stage']}").info("running with params %s; inputs in %s", spec["params"],
                                                          {n: a["path"] for n, a in spec["inputs"].items()})
        _run_profiled(stage.run, ctx, params, inputs, os.environ.get("TUBENERF_FLOW_PROFILE"), spec["log_path"])
        result = {"status": "ok", "metrics": json.loads(json.dumps(ctx.metrics, default=_plain))}
        if spec.get("after_stage"):
            _after_stage(spec["after_stage"], load_module(spec["stage"], Path(spec["file"])),
                         Artifact(spec["stage"], Path(spec["out"]), "", spec["params"], result["metrics"]))
    except StageError as e:
        result = {"status": "bad_input", "message": str(e)}
        _print_exc()
    except QualityError as e:
        result = {"status": "error", "message": str(e)}
        logging.getLogger(f"stage.{spec['stage']}").error("%s", e)
    except KeyboardInterrupt:
        result = {"status": "error", "message": "interrupted"}
    except Exception as e:  # noqa: BLE001 - a stage bug: the message and the log path go to the user
        result = no_space_result(e, spec["out"]) or {"status": "error", "message": f"{type(e).__name__}: {e}"}
        _print_exc()
    finally:
        if executor is not None:
            executor.close()
        if result.get("status") != "ok":
            _stop_children()
        if spec.get("tmp"):
            import shutil

            shutil.rmtree(spec["tmp"], ignore_errors=True)
    result["cpu_s"] = _cpu_seconds()
    emit({"event": "result", "result": result})  # the runner's copy where result.json cannot be written (a full disk)
    try:
        Path(spec["result"]).write_text(json.dumps(result))
        log.flush()
    except OSError:
        pass
    return 0 if result["status"] == "ok" else 1


def _cpu_seconds() -> float:
    """CPU seconds (user + system) of this stage process and of the children it waited for (its pool
    workers): beside the wall seconds, a stage's cost that does not grow with the machine's load."""
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return round(own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime, 3)


def spawn(spec_path: Path, env: dict, on_progress=lambda event: None, track=None) -> tuple[int, dict]:
    """Run ``python -m tubenerf_flow.flow.worker SPEC FD`` to its end, its progress events passed to
    ``on_progress``: (exit code, the result it sent down the pipe, ``{}`` if none). ``track(proc)``, a
    context manager, holds while the process runs (the runner's, to stop it on an interrupt)."""
    import contextlib
    import subprocess

    r, w = os.pipe()
    proc = subprocess.Popen([sys.executable, "-m", "tubenerf_flow.flow.worker", str(spec_path), str(w)],
                            pass_fds=(w,), env=env, stdin=subprocess.DEVNULL)
    os.close(w)
    with (track or contextlib.nullcontext)(proc):
        piped: dict = {}
        with os.fdopen(r) as events:
            for line in events:
                try:
                    event = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if event.get("event") == "result":  # also sent down the pipe: a full disk may lose the file
                    piped = event.get("result") or {}
                else:
                    on_progress(event)
        return proc.wait(), piped


def _print_exc() -> None:
    """The traceback into the stage log, unless the log cannot be written (a full disk)."""
    try:
        traceback.print_exc()
    except OSError:
        pass


def no_space_result(e: BaseException, out: str) -> dict | None:
    """``{"status": "no_space", "message"}`` when ``e`` comes from a full disk: an ENOSPC (or EDQUOT) on
    its chain of causes (a pool worker's comes back as its cause), or a pool broken while the disk that
    holds ``out`` is full (a worker that died writing). None otherwise."""
    from tubenerf_flow.flow.paths import NO_SPACE, nearly_full, no_space_message

    seen, x = set(), e
    while x is not None and id(x) not in seen:
        seen.add(id(x))
        if isinstance(x, OSError) and x.errno in NO_SPACE:
            return {"status": "no_space", "message": no_space_message(x.filename, out)}
        x = x.__cause__ or x.__context__
    if type(e).__name__ == "BrokenProcessPool" and nearly_full(out):
        return {"status": "no_space", "message": no_space_message(None, out)}
    return None


def _run_profiled(run, ctx, params, inputs: dict, profile: str | None, log_path: str) -> None:
    """Run the stage; with ``TUBENERF_FLOW_PROFILE=1`` under cProfile, its statistics written beside the
    stage log as ``<log>.pstats`` (read them with ``python -m pstats``). Pool workers are not profiled."""
    if not profile:
        return run(ctx, params, **inputs)
    import cProfile

    prof = cProfile.Profile()
    try:
        prof.runcall(run, ctx, params, **inputs)
    finally:
        prof.dump_stats(str(Path(log_path).with_suffix(".pstats")))


def _stop_children(grace_s: float = 2.0) -> None:
    """Stop every process this stage started that is still running (a pool worker the fork server was
    still forking when the pool was stopped, a child of the stage's own), SIGTERM then SIGKILL after
    ``grace_s``, before the stage's TMPDIR goes: none is left writing into it as it is removed."""
    import contextlib

    import psutil

    kids = psutil.Process().children(recursive=True)
    for k in kids:
        with contextlib.suppress(psutil.Error):
            k.terminate()
    _, alive = psutil.wait_procs(kids, timeout=grace_s)
    for k in alive:
        with contextlib.suppress(psutil.Error):
            k.kill()
    psutil.wait_procs(alive, timeout=1.0)


def _stop_with_runner(runner: int, poll_s: float = 0.5, grace_s: float = 10.0) -> None:
    """Interrupt the stage once the runner that started it is gone (killed on its own, not with its
    process group): nobody would commit its output, and it would hold the CPU for nothing. The stage
    gets SIGTERM, a KeyboardInterrupt here (its executor's pool is closed on the way out), then
    ``grace_s`` before the process exits regardless."""
    import time

    def watch() -> None:
        while os.getppid() == runner:
            time.sleep(poll_s)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace_s)
        os._exit(130)

    threading.Thread(target=watch, name="stop-with-runner", daemon=True).start()


def _plain(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"metric of type {type(o).__name__} is not JSON")


def _after_stage(hook: dict, module, artifact) -> None:
    """Resolve ``hook["call"]`` (``package.module:function``) and call it on the finished output."""
    import importlib

    try:
        modname, _, name = hook["call"].partition(":")
        getattr(importlib.import_module(modname), name)(hook.get("arg"), module, artifact)
    except Exception as e:  # noqa: BLE001 - a hook is best effort: the output is already complete
        logging.getLogger("tubenerf_flow.flow.worker").warning("after-stage hook %s failed: %s: %s",
                                                               hook.get("call"), type(e).__name__, e)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], int(sys.argv[2])))
