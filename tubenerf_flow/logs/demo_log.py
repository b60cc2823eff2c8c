"""The demonstration log: one expert flight as arrays, independent of any file format.

The paper's demonstration (Sec. "Demonstration collection")

    τ̄ = {(o_t, u_t, ū*_t, x̄*_t, X^des_t, x̂_t) | t = 0, …, T}

is held here as one :class:`DemoLog`: the camera images I_t (the image part of o_t, logged at
their own rate, ~30 Hz), the expert's per-step record at the MPC rate (10 Hz), the estimator's
body pose, the camera calibration and extrinsic, and, in simulation only, the ground truth.
``tubenerf_flow.logs.writer`` writes it as MCAP, ``tubenerf_flow.logs.mcap_io`` reads it.

Frames and layouts are those of :mod:`tubenerf_flow.frames`: world I z-up, body B FLU,
camera C OpenCV; x = [px, py, pz, vx, vy, vz, roll, pitch] (m, m/s, rad);
u = [roll_cmd, pitch_cmd, thrust] (rad, rad, m/s², thrust = collective/mass − g).

Times are seconds on the flight's own clock. MCAP stores them as integer nanoseconds, so a
time survives write → read bit for bit when it already lies on the 1 ns grid
(``t_s == round(t_s * 1e9) / 1e9``); any other time comes back rounded to the nearest ns.

Any reader (MCAP JSON here, another encoding elsewhere) builds a DemoLog, then runs the same
checks on it: :meth:`DemoLog.validate` (shapes, finiteness, strictly increasing times),
:func:`check_image_sizes` (every image against the calibration) and
:func:`images_outside_poses` with :func:`drop_images` (no image gets a pose from outside the
pose tracks' span). ``tubenerf_flow.logs.accept.accept_demo_log`` runs them all.

This module imports numpy only; :func:`decode_jpeg` and :func:`encode_jpeg` import cv2, and
:func:`jpeg_size` Pillow, when called.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import NU, NX

JPEG_SOI = b"\xff\xd8"
"""Every JPEG stream starts with the start-of-image marker."""


class DemoLogValidationError(ValueError):
    """A :class:`DemoLog` whose arrays disagree in shape, order or finiteness.

    ``field`` names the offending attribute; the message says what was found and expected.
    """

    def __init__(self, field_name: str, problem: str):
        self.field = field_name
        self.problem = problem
        super().__init__(f"DemoLog.{field_name}: {problem}")


@dataclass(frozen=True, eq=False)
class DemoLog:
    """One demonstration flight τ̄ (see the module docstring for frames and units).

    M images, K estimator poses, G ground-truth poses, T expert steps, horizon N.
    """

    camera: Camera
    """Calibration of the logged images (OPENCV model, pixel centres at +0.5)."""
    T_BC: np.ndarray
    """(4, 4) camera-to-body extrinsic (camera OpenCV, body FLU)."""
    image_t_s: np.ndarray
    """(M,) capture time of each image, s, strictly increasing."""
    images_jpeg: list[bytes]
    """M encoded JPEG images exactly as logged (decode with :func:`decode_jpeg`)."""
    est_t_s: np.ndarray
    """(K,) time of each estimator pose, s, strictly increasing."""
    est_T_IB: np.ndarray
    """(K, 4, 4) estimated body-to-world pose (from x̂, eq. estimator)."""
    step_t_s: np.ndarray
    """(T,) time of each expert step t, s, strictly increasing (10 Hz in the paper)."""
    o_bar: np.ndarray
    """(T, 8) the expert's measurement ō_t = C x_t + v_t (eq. obs_model; here C = I, state layout)."""
    u: np.ndarray
    """(T, 3) applied input u_t = ū*_t + K (x̂_t − x̄*_t) (eq. ancillary_controller)."""
    u_bar: np.ndarray
    """(T, 3) safe nominal input ū*_t = ū*_{0|t} of the RTMPC (eq. ofrtmpc)."""
    x_bar: np.ndarray
    """(T, 8) safe nominal state x̄*_t = x̄*_{0|t} of the RTMPC (eq. ofrtmpc)."""
    x_des: np.ndarray
    """(T, N+1, 8) reference X^des_t = {x^des_{0|t}, …, x^des_{N|t}} given to the expert."""
    x_hat: np.ndarray
    """(T, 8) estimated state x̂_t (eq. estimator)."""
    solve_ms: np.ndarray | None = None
    """(T,) wall-clock time of the RTMPC solve at each step, ms; None where not logged (the built-in
    demo keeps it in the stage's metrics, out of the file, so that the file is reproducible)."""
    gt_t_s: np.ndarray | None = None
    """(G,) time of each ground-truth pose, s; simulation only, else None."""
    gt_T_IB: np.ndarray | None = None
    """(G, 4, 4) true body-to-world pose; simulation only, else None."""
    x_true: np.ndarray | None = None
    """(T, 8) true state x_t at each step; simulation only, else None."""
    meta: dict[str, Any] = field(default_factory=dict)
    """JSON-serializable facts about the flight (trajectory name, seed, world info, …), free-form:
    only :func:`tubenerf_flow.logs.mcap_io.builtin_world` gives a key a meaning."""
    writer: str = ""
    """Who wrote the file this log was read from (the MCAP header's ``library``); "" for a log
    built in memory."""

    # --- sizes ---------------------------------------------------------------------------
    @property
    def n_images(self) -> int:
        return len(self.images_jpeg)

    @property
    def n_steps(self) -> int:
        return int(np.shape(self.step_t_s)[0])

    @property
    def horizon(self) -> int:
        """N: the reference X^des_t has N + 1 rows."""
        return int(np.shape(self.x_des)[1]) - 1

    @property
    def has_ground_truth(self) -> bool:
        return self.gt_t_s is not None

    # --- images --------------------------------------------------------------------------
    def image_rgb(self, i: int) -> np.ndarray:
        """Image i decoded to (H, W, 3) uint8 RGB."""
        return decode_jpeg(self.images_jpeg[i])

    def nearest_image_index(self, t_s: float) -> int:
        """Index of the image whose capture time is nearest ``t_s`` (ties go to the earlier)."""
        return int(nearest_indices(self.image_t_s, np.array([t_s], dtype=float))[0])

    def nearest_image(self, t_s: float) -> tuple[int, np.ndarray]:
        """(index, (H, W, 3) uint8 RGB) of the image nearest ``t_s``."""
        i = self.nearest_image_index(t_s)
        return i, self.image_rgb(i)

    def step_image_indices(self) -> np.ndarray:
        """(T,) index of the image nearest each expert step: the I_t of o_t."""
        return nearest_indices(self.image_t_s, self.step_t_s)

    # --- checks --------------------------------------------------------------------------
    def validate(self) -> None:
        """Raise :class:`DemoLogValidationError` unless every array has the documented shape,
        is finite, and every time axis strictly increases (and is ≥ 0, as MCAP times are)."""
        if not isinstance(self.camera, Camera):
            raise DemoLogValidationError("camera", f"is a {type(self.camera).__name__}, expected tubenerf_flow.camera.Camera")
        _check_pose("T_BC", self.T_BC, batch=False)
        m = _check_times("image_t_s", self.image_t_s)
        if not isinstance(self.images_jpeg, list) or len(self.images_jpeg) != m:
            n = len(self.images_jpeg) if hasattr(self.images_jpeg, "__len__") else "?"
            raise DemoLogValidationError("images_jpeg", f"holds {n} images but image_t_s has {m} times")
        for i, b in enumerate(self.images_jpeg):
            if not isinstance(b, bytes) or not b.startswith(JPEG_SOI):
                raise DemoLogValidationError("images_jpeg", f"image {i} is not JPEG bytes (no FF D8 start marker)")
        k = _check_times("est_t_s", self.est_t_s)
        _check_pose("est_T_IB", self.est_T_IB, batch=True, n=k, n_name="est_t_s")
        if (self.gt_t_s is None) != (self.gt_T_IB is None):
            raise DemoLogValidationError("gt_T_IB", "gt_t_s and gt_T_IB must both be set (simulation) or both be None")
        if self.gt_t_s is not None:
            g = _check_times("gt_t_s", self.gt_t_s)
            _check_pose("gt_T_IB", self.gt_T_IB, batch=True, n=g, n_name="gt_t_s")
        t = _check_times("step_t_s", self.step_t_s)
        for name, width in (("o_bar", NX), ("u", NU), ("u_bar", NU), ("x_bar", NX), ("x_hat", NX)):
            _check_array(name, getattr(self, name), (t, width))
        x_des = _check_array("x_des", self.x_des, (t, None, NX))
        if x_des.shape[1] < 1:
            raise DemoLogValidationError("x_des", f"has shape {x_des.shape}: the reference needs N + 1 ≥ 1 rows")
        if self.solve_ms is not None:
            _check_array("solve_ms", self.solve_ms, (t,))
        if self.x_true is not None:
            _check_array("x_true", self.x_true, (t, NX))
        if not isinstance(self.meta, dict):
            raise DemoLogValidationError("meta", f"is a {type(self.meta).__name__}, expected a dict")
        try:
            json.dumps(self.meta, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise DemoLogValidationError("meta", f"is not plain JSON ({e}): keep str/int/float/list/dict values") from e


# --- checks any reader runs after building a DemoLog ------------------------------------------
def check_image_sizes(log: DemoLog) -> None:
    """Raise :class:`DemoLogValidationError` naming the first image (index and time) whose encoded
    size differs from the calibration's, or whose bytes have no readable JPEG header.

    Reads each JPEG's header only (Pillow opens lazily), not its pixels.
    """
    want = (log.camera.width, log.camera.height)
    for i, b in enumerate(log.images_jpeg):
        size = jpeg_size(b)
        where = f"image {i} (t = {float(log.image_t_s[i]):.6f} s)"
        if size is None:
            raise DemoLogValidationError("images_jpeg", f"{where} has no readable JPEG header")
        if size != want:
            raise DemoLogValidationError("images_jpeg", f"{where} is {size[0]}x{size[1]} but the calibration says "
                                                        f"{want[0]}x{want[1]}")


def jpeg_size(jpeg: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's header, without decoding its pixels; None if unreadable."""
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(jpeg), formats=["JPEG"]) as im:
            return im.size
    except (UnidentifiedImageError, OSError, ValueError):
        return None


def pose_span_s(log: DemoLog) -> tuple[float, float]:
    """(first, last) time at which every logged pose track has a sample: the estimator's and, where
    logged, the ground truth's. An image outside it would get an extrapolated (clamped) pose."""
    lo, hi = float(log.est_t_s[0]), float(log.est_t_s[-1])
    if log.gt_t_s is not None:
        lo, hi = max(lo, float(log.gt_t_s[0])), min(hi, float(log.gt_t_s[-1]))
    return lo, hi


def images_outside_poses(log: DemoLog) -> np.ndarray:
    """(M,) bool: the images captured before or after :func:`pose_span_s`."""
    lo, hi = pose_span_s(log)
    t = np.asarray(log.image_t_s, dtype=float)
    return (t < lo) | (t > hi)


def drop_images(log: DemoLog, drop: np.ndarray) -> DemoLog:
    """The same log without the images where ``drop`` (M,) bool is True."""
    from dataclasses import replace

    keep = ~np.asarray(drop, dtype=bool)
    return replace(log, image_t_s=log.image_t_s[keep], images_jpeg=[b for b, k in zip(log.images_jpeg, keep) if k])


def time_ns(name: str, t_s: np.ndarray) -> np.ndarray:
    """Seconds (n,) -> integer nanoseconds (n,), refusing times that collide at 1 ns."""
    t_ns = np.rint(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)
    if np.any(np.diff(t_ns) <= 0):
        raise DemoLogValidationError(name, "has two times closer than 1 ns: MCAP stores integer nanoseconds")
    return t_ns


def time_s(t_ns: Any) -> np.ndarray:
    """Integer nanoseconds (n,) -> seconds (n,) float64 (exact inverse of :func:`time_ns` on the ns grid)."""
    return np.asarray(list(t_ns), dtype=np.int64) / 1e9


def nearest_indices(t_s: np.ndarray, query_s: np.ndarray) -> np.ndarray:
    """For sorted times t_s (M,), the index of the nearest entry to each query (Q,) -> (Q,) int."""
    t_s = np.asarray(t_s, dtype=float)
    query_s = np.asarray(query_s, dtype=float)
    if t_s.size == 0:
        raise ValueError("nearest_indices: no times to search")
    if len(t_s) == 1:
        return np.zeros(query_s.shape, dtype=int)
    hi = np.clip(np.searchsorted(t_s, query_s), 1, len(t_s) - 1)
    lo = hi - 1
    return np.where(t_s[hi] - query_s < query_s - t_s[lo], hi, lo)


def decode_jpeg(jpeg: bytes) -> np.ndarray:
    """JPEG bytes -> (H, W, 3) uint8 RGB; ValueError if the bytes do not decode."""
    import cv2

    bgr = cv2.imdecode(np.frombuffer(jpeg, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("decode_jpeg: the bytes are not a decodable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def encode_jpeg(rgb: np.ndarray, quality: int = 95) -> bytes:
    """(H, W, 3) uint8 RGB -> JPEG bytes at ``quality`` (1..100)."""
    import cv2

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"encode_jpeg: expected (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    if not 1 <= quality <= 100:
        raise ValueError(f"encode_jpeg: quality={quality} is outside 1..100")
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("encode_jpeg: cv2.imencode failed")
    return buf.tobytes()


# --- private checks ----------------------------------------------------------------------
def _check_array(name: str, a: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    if not isinstance(a, np.ndarray):
        raise DemoLogValidationError(name, f"is a {type(a).__name__}, expected a numpy array of shape {_shape_str(shape)}")
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        raise DemoLogValidationError(name, f"has shape {a.shape}, expected {_shape_str(shape)}")
    if not np.issubdtype(a.dtype, np.floating):
        raise DemoLogValidationError(name, f"has dtype {a.dtype}, expected float")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0].tolist()
        raise DemoLogValidationError(name, f"has a non-finite value at index {bad}")
    return a


def _check_times(name: str, t: Any) -> int:
    t = _check_array(name, t, (None,))
    if t.size and t[0] < 0:
        raise DemoLogValidationError(name, f"starts at {float(t[0])!r} s: MCAP times are unsigned, shift the clock to start ≥ 0")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        raise DemoLogValidationError(name, f"does not strictly increase: [{i}] = {float(t[i])!r} s, [{i + 1}] = {float(t[i + 1])!r} s")
    return int(t.shape[0])


def _check_pose(name: str, T: Any, batch: bool, n: int | None = None, n_name: str = "") -> None:
    shape = (n, 4, 4) if batch else (4, 4)
    T = _check_array(name, T, shape)
    Ts = T.reshape(-1, 4, 4)
    if not np.allclose(Ts[:, 3, :], [0.0, 0.0, 0.0, 1.0], atol=1e-12):
        raise DemoLogValidationError(name, "last row is not [0, 0, 0, 1]: pass homogeneous 4x4 poses")
    R = Ts[:, :3, :3]
    err = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > 1e-6) | (det <= 0))
    if bad.size:
        raise DemoLogValidationError(
            name, f"pose {int(bad[0])} has a rotation that is not proper orthonormal (|RRᵀ − I| = {err[bad[0]]:.2e}, det = {det[bad[0]]:.3f})"
        )


def _shape_str(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
