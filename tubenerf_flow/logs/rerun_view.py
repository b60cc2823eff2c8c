"""Write one Rerun recording of several stages' artifacts, with a default blueprint.

Each stage module may define ``view(rec, artifact) -> list[blueprint views]``: it logs its
artifact (images as ``EncodedImage``, time on the ``step`` timeline) under ``/<stage>/``
and returns the views that show it. The recording is written to a temporary file and
renamed into place only when every stage logged completely, so a failure never leaves a
half-logged file. ``stream_artifact`` is the engine's after-stage hook for ``run --rerun``: it
sends each stage's output, as it finishes, to a viewer that is listening.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from tubenerf_flow.flow.graph import load_module

if TYPE_CHECKING:
    import numpy as np


def write_recording(out: Path, stages: list[tuple[str, Path, dict]]) -> None:
    import rerun as rr
    import rerun.blueprint as rrb

    from tubenerf_flow.flow.api import Artifact

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    rec = rr.RecordingStream("tubenerf-flow")
    views = []
    rec.save(tmp)
    try:
        for name, file, m in stages:
            mod = load_module(name, file)
            art = Artifact(name, Path(m["output_path"]), m["output_digest"], m["params"], m["metrics"])
            rec.log(f"{name}/manifest", rr.TextDocument(_manifest_text(m), media_type="text/markdown"), static=True)
            hook = getattr(mod, "view", None)
            stage_views = hook(rec, art) if hook else []
            views.append(rrb.Tabs(*stage_views, rrb.TextDocumentView(origin=f"{name}/manifest"), name=name)
                         if stage_views else rrb.TextDocumentView(origin=f"{name}/manifest", name=name))
        rec.send_blueprint(rrb.Blueprint(rrb.Tabs(*views), collapse_panels=False))
    except BaseException:
        rec.disconnect()
        tmp.unlink(missing_ok=True)
        raise
    rec.disconnect()
    os.replace(tmp, out)


def stream_artifact(addr: str, module, artifact) -> None:
    """Log a finished stage output through its module's ``view`` to the Rerun viewer at ``addr``
    (the worker calls this after a stage when the CLI was given ``run --rerun``)."""
    hook = getattr(module, "view", None)
    if hook is None:
        return
    _check_listening(addr)
    import rerun as rr

    rec = rr.RecordingStream(application_id="tubenerf-flow", recording_id="tubenerf-flow-run")
    rec.connect_grpc(addr)
    try:
        hook(rec, artifact)
        rec.flush()
    finally:
        rec.disconnect()


def _check_listening(addr: str, timeout_s: float = 1.0) -> None:
    """Fail fast where nothing listens at ``addr`` (the SDK would retry for about 10 s a stage)."""
    import socket
    from urllib.parse import urlsplit

    url = urlsplit(addr.removeprefix("rerun+"))
    try:
        socket.create_connection((url.hostname or "127.0.0.1", url.port or 9876), timeout=timeout_s).close()
    except OSError as e:
        why = e.strerror or e
        raise ConnectionError(f"no Rerun viewer listening at {addr} ({why}); start one with: rerun") from None


def spawn_viewer(rrd: Path) -> str:
    """Open ``rrd`` in the Rerun viewer, detached; returns what happened, in one line.

    The viewer is the ``rerun`` on PATH, else the one beside this Python (rerun-sdk ships it).
    Without a display (Linux without $DISPLAY or $WAYLAND_DISPLAY) nothing is started.
    """
    import shutil
    import subprocess
    import sys

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return f"no display here: copy the file to a machine with one and run: rerun {rrd}"
    viewer = shutil.which("rerun") or shutil.which("rerun", path=os.path.dirname(sys.executable))
    if viewer is None:
        return f"no rerun viewer found: pip install rerun-sdk, then: rerun {rrd}"
    subprocess.Popen([viewer, str(rrd)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL, start_new_session=True)
    return f"opened in the viewer: {viewer} {rrd}"


def _manifest_text(m: dict) -> str:
    rows = "\n".join(f"| `{k}` | `{v}` |" for k, v in sorted(m["metrics"].items()))
    return (f"# {m['stage']}\n\nkey `{m['key'][:16]}` · {m['seconds']} s · output `{m['output_path']}`\n\n"
            f"| metric | value |\n|---|---|\n{rows}\n")


# --- helpers the stage view hooks share ------------------------------------------------------
def log_jpeg(rec, path: str, jpeg: bytes) -> None:
    import rerun as rr

    rec.log(path, rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))


def log_rgb(rec, path: str, rgb: np.ndarray, quality: int = 90) -> None:
    """An (H,W,3) uint8 RGB image as an EncodedImage (JPEG)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    log_jpeg(rec, path, buf.tobytes())


def log_pinhole(rec, path: str, camera, T_IC: np.ndarray) -> None:
    """A camera frustum: pose T_IC (4,4) camera-to-world, OpenCV convention (RDF)."""
    import rerun as rr

    rec.log(path, rr.Transform3D(translation=T_IC[:3, 3], mat3x3=T_IC[:3, :3]))
    rec.log(path, rr.Pinhole(image_from_camera=camera.K, width=camera.width, height=camera.height,
                             camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.3))
