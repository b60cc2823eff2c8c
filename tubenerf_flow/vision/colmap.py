"""Camera poses and intrinsics from the demonstration images by COLMAP (pycolmap 4.x).

The paper's Section V-A (ii): "the extrinsic and intrinsic parameters of the camera are
estimated from the dataset using structure-from-motion (COLMAP, RADTAN camera model)".
RADTAN is COLMAP's ``OPENCV`` model (k1, k2, p1, p2), the model of
:class:`tubenerf_flow.camera.Camera`.

Pipeline: CPU SIFT extraction into one shared camera (with the intrinsics prior when one is
known), sequential matching (images ordered by frame index), incremental mapping with
``multiple_models`` on, and the largest model kept (pycolmap may return an empty dict or a
small junk model first), judged by outcome floors (registered share, reprojection error, points,
track length; a low keypoint count is only a warning), with one retry at ``first_octave = -1``
when a floor fails at 0. Matching is multi-threaded and not bit-deterministic: with a
fixed thread count and seed, reruns agree within tolerance, not to the byte.

Conventions: COLMAP puts pixel centres at +0.5 (the centre of the top-left pixel is
(0.5, 0.5)), as :class:`Camera` does, so intrinsics copy across unchanged. COLMAP's
``cam_from_world`` maps world points to an OpenCV camera; we return its inverse, the
camera-to-world pose ``T_WC`` (4, 4), in COLMAP's arbitrary world frame and scale (see
:mod:`tubenerf_flow.vision.align` for the Sim(3) into the robot's frame).

Outputs written under ``workdir``::

    images/000000.png ...      the input frames, named by frame index
    database.db                COLMAP database (features, matches), with ``keep_database``
    sparse/0/cameras.bin images.bin points3D.bin   the kept model (opens in the COLMAP GUI)
    colmap.json                intrinsics, poses keyed by frame index and metrics (no timings: those are the stage's metrics)
                               and the warnings (few keypoints; a retry at first_octave -1)
    points3d.npz               sparse points: xyz (P, 3) float64, rgb (P, 3) uint8, error_px (P,)
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
import pycolmap

from tubenerf_flow.camera import Camera
from tubenerf_flow.npz import save_npz
from tubenerf_flow.vision.colmap_config import SUPPORTED_MODELS, ColmapOptions
from tubenerf_flow.vision.texture import KEYPOINT_WARNING

RESULT_JSON = "colmap.json"
POINTS_NPZ = "points3d.npz"
SPARSE_DIR = "sparse/0"
IMAGES_DIR = "images"
DATABASE = "database.db"

ImageInput = np.ndarray | str | os.PathLike


class ColmapInputError(ValueError):
    """The inputs cannot be reconstructed as given (bad images, prior, or options)."""


class ColmapError(RuntimeError):
    """COLMAP ran but its reconstruction is below a floor: too few frames registered (or none), a
    high reprojection error, too few points, too short tracks.

    ``registered`` and ``total`` are frame counts; ``failures`` names each floor that failed (the
    figure, the floor, the option); ``causes`` lists likely causes, each with what to try.
    """

    def __init__(self, registered: int, total: int, causes: Sequence[str], failures: Sequence[str] = ()):
        self.registered, self.total = registered, total
        self.causes, self.failures = tuple(causes), tuple(failures)
        lines = [f"COLMAP registered {registered} of {total} frames" + (": a reconstruction below its floors."
                                                                         if failures else ".")]
        lines += [f"  - {f}" for f in self.failures]
        if self.failures and self.causes:
            lines.append("What to try:")
        lines += [f"  - {c}" for c in self.causes]
        super().__init__("\n".join(lines))


@dataclass(frozen=True)
class ColmapResult:
    """The kept COLMAP model, in COLMAP's world frame (arbitrary origin, rotation, scale)."""

    camera: Camera
    """Estimated intrinsics and distortion (OPENCV convention, pixel centres at +0.5)."""
    T_wc: dict[int, np.ndarray]
    """Camera-to-world pose (4, 4), OpenCV camera axes, per registered input frame index."""
    total: int
    """Number of input frames."""
    reprojection_px: float
    """Mean reprojection error over all observations of the kept model, px."""
    points_xyz: np.ndarray
    """Sparse points (P, 3), COLMAP world frame."""
    points_rgb: np.ndarray
    """Their colours (P, 3) uint8."""
    timings_s: dict[str, float]
    """Seconds spent in ``extraction``, ``matching`` and ``mapping``: the stage's metrics, not
    written to ``colmap.json`` (an output must not depend on how busy the machine was)."""
    model_sizes: tuple[int, ...] = ()
    """Registered frames of every model COLMAP returned (the largest is kept)."""
    workdir: Path | None = None
    """Where the sparse model, JSON and point file were written."""
    colmap_params: tuple[float, ...] = field(default=())
    """The raw COLMAP camera parameters of ``options.camera_model``."""
    image_files: tuple[str, ...] = ()
    """Every input frame's image file, relative to ``workdir`` (``images/000000.png`` ...)."""
    mean_track_length: float = 0.0
    """Mean observations per 3D point of the kept model."""
    median_keypoints: float = 0.0
    """SIFT keypoints of the median input frame."""
    first_octave_used: int = -1
    """SIFT's first octave of the kept model (-1 after a retry of ``first_octave = 0``)."""
    retried: bool = False
    """The first attempt failed a floor and this model is the retry's (``retry_first_octave``)."""
    warnings: tuple[str, ...] = ()
    """What passed the floors but deserves a look (few keypoints; a retry and why)."""

    @property
    def registered(self) -> list[int]:
        """Registered input frame indices, sorted."""
        return sorted(self.T_wc)

    def poses_array(self) -> tuple[np.ndarray, np.ndarray]:
        """(indices (R,), T_wc (R, 4, 4)) of the registered frames in index order."""
        idx = np.array(self.registered, dtype=int)
        poses = np.stack([self.T_wc[i] for i in idx]) if len(idx) else np.zeros((0, 4, 4))
        return idx, poses

    def to_json(self) -> dict:
        return {
            "camera": self.camera.to_json(),
            "colmap_camera": {"params": list(self.colmap_params)},
            "frames": {str(i): {"T_wc": self.T_wc[i].tolist(),
                                **({"file_path": self.image_files[i]} if self.image_files else {})}
                       for i in self.registered},
            "image_files": list(self.image_files),
            "registered": self.registered,
            "total": self.total,
            "reprojection_px": self.reprojection_px,
            "num_points": int(len(self.points_xyz)),
            "mean_track_length": self.mean_track_length,
            "median_keypoints": self.median_keypoints,
            "first_octave_used": self.first_octave_used,
            "retried": self.retried,
            "warnings": list(self.warnings),
            "model_sizes": list(self.model_sizes),
            "sparse_dir": SPARSE_DIR,
            "points_file": POINTS_NPZ,
        }


def load_result(workdir: str | os.PathLike) -> ColmapResult:
    """Read back what :func:`reconstruct` wrote to ``workdir``."""
    workdir = Path(workdir)
    d = json.loads((workdir / RESULT_JSON).read_text())
    pts = np.load(workdir / d["points_file"])
    return ColmapResult(
        camera=Camera.from_json(d["camera"]),
        T_wc={int(k): np.array(v["T_wc"]) for k, v in d["frames"].items()},
        total=int(d["total"]), reprojection_px=float(d["reprojection_px"]),
        points_xyz=pts["xyz"], points_rgb=pts["rgb"], timings_s={},
        model_sizes=tuple(d["model_sizes"]), workdir=workdir,
        colmap_params=tuple(d["colmap_camera"]["params"]), image_files=tuple(d["image_files"]),
        mean_track_length=float(d.get("mean_track_length", 0.0)), median_keypoints=float(d.get("median_keypoints", 0.0)),
        first_octave_used=int(d.get("first_octave_used", -1)), retried=bool(d.get("retried", False)),
        warnings=tuple(d.get("warnings", ())),
    )


# --- intrinsics conversion ---------------------------------------------------------------------
def colmap_params_from_camera(camera: Camera, model: str) -> list[float]:
    """COLMAP parameters of ``model`` nearest to a :class:`Camera` (same pixel convention)."""
    f = 0.5 * (camera.fx + camera.fy)
    k1, k2, p1, p2 = camera.dist
    return {
        "SIMPLE_PINHOLE": [f, camera.cx, camera.cy],
        "PINHOLE": [camera.fx, camera.fy, camera.cx, camera.cy],
        "SIMPLE_RADIAL": [f, camera.cx, camera.cy, k1],
        "RADIAL": [f, camera.cx, camera.cy, k1, k2],
        "OPENCV": [camera.fx, camera.fy, camera.cx, camera.cy, k1, k2, p1, p2],
    }[model]


def camera_from_colmap(model: str, params: Sequence[float], width: int, height: int) -> Camera:
    """A :class:`Camera` from COLMAP parameters; every supported model is a special case of OPENCV."""
    q = [float(v) for v in params]
    if model == "SIMPLE_PINHOLE":
        fx = fy = q[0]; cx, cy = q[1:3]; dist = (0.0, 0.0, 0.0, 0.0)
    elif model == "PINHOLE":
        fx, fy, cx, cy = q; dist = (0.0, 0.0, 0.0, 0.0)
    elif model == "SIMPLE_RADIAL":
        fx = fy = q[0]; cx, cy = q[1:3]; dist = (q[3], 0.0, 0.0, 0.0)
    elif model == "RADIAL":
        fx = fy = q[0]; cx, cy = q[1:3]; dist = (q[3], q[4], 0.0, 0.0)
    elif model == "OPENCV":
        fx, fy, cx, cy = q[:4]; dist = (q[4], q[5], q[6], q[7])
    else:
        raise ColmapInputError(f"camera model {model!r} is not one of {SUPPORTED_MODELS}")
    return Camera(int(width), int(height), fx, fy, cx, cy, dist)


# --- the pipeline ------------------------------------------------------------------------------
def _stage_images(images: Sequence[ImageInput], image_dir: Path) -> tuple[list[str], tuple[int, int]]:
    """Write/copy the frames as images/{index:06d}.png; return names and (width, height)."""
    if len(images) < 2:
        raise ColmapInputError(f"COLMAP needs at least 2 images, got {len(images)}")
    if image_dir.exists():
        shutil.rmtree(image_dir)
    image_dir.mkdir(parents=True)
    names, sizes = [], set()
    for i, img in enumerate(images):
        if isinstance(img, np.ndarray):
            if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
                raise ColmapInputError(f"image {i} must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
            name = f"{i:06d}.png"
            cv2.imwrite(str(image_dir / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            sizes.add((img.shape[1], img.shape[0]))
        else:
            src = Path(img)
            probe = cv2.imread(str(src), cv2.IMREAD_UNCHANGED)
            if probe is None:
                raise ColmapInputError(f"image {i} ({src}) is missing or not a readable image file")
            name = f"{i:06d}{src.suffix.lower()}"
            shutil.copyfile(src, image_dir / name)
            sizes.add((probe.shape[1], probe.shape[0]))
        names.append(name)
    if len(sizes) != 1:
        raise ColmapInputError(f"all frames must share one resolution for one camera, got sizes {sorted(sizes)}")
    return names, sizes.pop()


def _camera_params_string(camera: Camera, model: str) -> str:
    """COLMAP's comma-separated camera parameters of ``camera`` in ``model`` (plain floats: a
    NumPy scalar's repr, ``np.float64(320.0)``, fails COLMAP's option check)."""
    return ",".join(repr(float(v)) for v in colmap_params_from_camera(camera, model))


def _extract(db: Path, image_dir: Path, names: list[str], size: tuple[int, int],
             prior: Camera | None, options: ColmapOptions) -> None:
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = options.camera_model
    if prior is not None:
        if (prior.width, prior.height) != size:
            raise ColmapInputError(f"prior camera is {prior.width}x{prior.height} but the images are "
                                   f"{size[0]}x{size[1]}; pass prior.scaled({size[0]}, {size[1]})")
        # Setting camera_params marks the camera has_prior_focal_length in COLMAP.
        reader.camera_params = _camera_params_string(prior, options.camera_model)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = options.threads
    extraction.use_gpu = False
    extraction.sift.max_num_features = options.max_features
    extraction.sift.first_octave = options.first_octave
    pycolmap.extract_features(db, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction,
                              device=pycolmap.Device.cpu)


def _match(db: Path, options: ColmapOptions) -> None:
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = options.threads
    matching.use_gpu = False
    pairing = pycolmap.SequentialPairingOptions()
    pairing.overlap = options.overlap
    pairing.quadratic_overlap = options.quadratic_overlap
    pairing.num_threads = options.threads
    pairing.loop_detection = options.loop_detection
    if options.loop_detection:
        vocab = Path(options.vocab_tree_path)
        if not vocab.is_file():
            raise ColmapInputError(f"vocab_tree_path {vocab} is not a file: loop detection needs a local "
                                   "COLMAP vocabulary tree (it is never downloaded); fix the path or "
                                   "set loop_detection=False")
        pairing.vocab_tree_path = str(vocab)
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = options.seed
    pycolmap.match_sequential(db, matching_options=matching, pairing_options=pairing,
                              verification_options=verification, device=pycolmap.Device.cpu)


def _map(db: Path, image_dir: Path, out_dir: Path, options: ColmapOptions) -> dict[int, pycolmap.Reconstruction]:
    pipe = pycolmap.IncrementalPipelineOptions()
    pipe.multiple_models = True
    pipe.min_num_matches = options.min_num_matches
    pipe.num_threads = options.threads
    pipe.random_seed = options.seed
    pipe.mapper.random_seed = options.seed
    pipe.mapper.num_threads = options.threads
    pipe.triangulation.random_seed = options.seed
    pipe.mapper.init_min_tri_angle = options.init_min_tri_angle_deg
    pipe.ba_global_frames_ratio = pipe.ba_global_points_ratio = options.ba_global_ratio
    pipe.ba_global_max_num_iterations = options.ba_global_iterations
    distortion = options.refine_intrinsics and options.refine_distortion
    pipe.ba_refine_focal_length = options.refine_intrinsics
    pipe.ba_refine_principal_point = options.refine_principal_point
    pipe.ba_refine_extra_params = distortion
    pipe.mapper.abs_pose_refine_focal_length = options.refine_intrinsics
    pipe.mapper.abs_pose_refine_extra_params = distortion
    out_dir.mkdir(parents=True, exist_ok=True)
    return pycolmap.incremental_mapping(db, image_dir, out_dir, options=pipe)


def _median_keypoints(db_path: Path) -> float:
    db = pycolmap.Database.open(db_path)
    try:
        return float(np.median([db.num_keypoints_for_image(im.image_id) for im in db.read_all_images()] or [0]))
    finally:
        db.close()


def _setting(o: ColmapOptions, key: str, value) -> str:
    """How a user sets option ``key``: ``-s colmap.key=value`` through the stage, ``key=value`` here."""
    return f"-s {o.fix_prefix}{key}={value}" if o.fix_prefix else f"{key}={value}"


def _texture_cause(median_kps: float, o: ColmapOptions) -> str | None:
    if median_kps >= KEYPOINT_WARNING:
        return None
    return (f"too little texture: median {median_kps:.0f} SIFT keypoints a frame (COLMAP wants hundreds): add "
            "texture to the scene (posters, rugs, patterned surfaces) or raise the image resolution"
            + (f"; {_octave_hint(o)}" if o.first_octave == 0 else ""))


def _octave_hint(o: ColmapOptions) -> str:
    return f"SIFT on the frames upsampled 2x finds more keypoints in the same frames: {_setting(o, 'first_octave', -1)}"


def _diagnose(db_path: Path, names: list[str], registered: int, o: ColmapOptions) -> list[str]:
    """Likely causes of too few registered frames, from the inlier counts of consecutive pairs."""
    db = pycolmap.Database.open(db_path)
    try:
        images = {im.image_id: im.name for im in db.read_all_images()}
        pair_ids, inliers = db.read_two_view_geometry_num_inliers()
        order = {n: k for k, n in enumerate(sorted(names))}
        consecutive: dict[int, int] = {}
        for pid, n_in in zip(pair_ids, inliers):
            a, b = pycolmap.pair_id_to_image_pair(pid)
            ka, kb = order.get(images.get(a, ""), -9), order.get(images.get(b, ""), -9)
            if abs(ka - kb) == 1:
                consecutive[min(ka, kb)] = int(n_in)
    finally:
        db.close()
    n_pairs = max(len(names) - 1, 1)
    cons = np.array([consecutive.get(k, 0) for k in range(n_pairs)])
    weak = int(np.sum(cons < 30))
    causes = []
    if weak:
        causes.append(f"too little overlap between consecutive frames: {weak} of {n_pairs} consecutive "
                      f"pairs have < 30 verified matches (median {np.median(cons):.0f}); record "
                      f"frames closer together, move slower, or raise {o.fix_prefix}overlap")
    causes.append("motion blur or exposure changes also starve matching: use shorter exposure or "
                  "drop blurred frames")
    return causes


def floor_failures(rec: pycolmap.Reconstruction | None, total: int, median_kps: float,
                   o: ColmapOptions) -> list[str]:
    """Each floor of ``o`` that the model ``rec`` (None: no model) of ``total`` input frames, whose median
    frame has ``median_kps`` SIFT keypoints, fails: one line each, naming the figure, the floor and the
    option (empty: the model passes)."""
    p, n_reg = o.fix_prefix, rec.num_reg_images() if rec is not None else 0
    out = []
    if n_reg < o.min_registered_ratio * total:
        out.append(f"{n_reg} of {total} frames registered ({n_reg / total:.0%}), below the floor "
                   f"{p}min_registered_ratio = {o.min_registered_ratio:g}")
    if n_reg:
        reproj, points = rec.compute_mean_reprojection_error(), rec.num_points3D()
        track = rec.compute_mean_track_length() if points else 0.0
        if o.max_reproj_px and not reproj <= o.max_reproj_px:
            out.append(f"mean reprojection error {reproj:.2f} px, above the floor {p}max_reproj_px = "
                       f"{o.max_reproj_px:g} px")
        if points < o.min_points:
            out.append(f"{points} 3D points, below the floor {p}min_points = {o.min_points}")
        if o.min_track_length and not track >= o.min_track_length:
            out.append(f"mean track length {track:.2f} frames a point, below the floor {p}min_track_length = "
                       f"{o.min_track_length:g}")
    if median_kps < o.min_median_keypoints:
        out.append(f"median {median_kps:.0f} SIFT keypoints a frame, below the floor {p}min_median_keypoints = "
                   f"{o.min_median_keypoints}")
    return out


@dataclass
class _Attempt:
    """One extraction, matching and mapping, and its judgement."""

    options: ColmapOptions
    models: dict[int, pycolmap.Reconstruction]
    rec: pycolmap.Reconstruction | None
    timings: dict[str, float]
    median_kps: float
    failures: list[str]


def _attempt(db: Path, image_dir: Path, mapper_dir: Path, names: list[str], size: tuple[int, int],
             prior: Camera | None, options: ColmapOptions) -> _Attempt:
    pycolmap.set_random_seed(options.seed)
    db.unlink(missing_ok=True)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    _extract(db, image_dir, names, size, prior, options)
    timings["extraction"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    _match(db, options)
    timings["matching"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    models = _map(db, image_dir, mapper_dir, options)
    timings["mapping"] = time.perf_counter() - t0
    shutil.rmtree(mapper_dir, ignore_errors=True)
    rec, kps = _largest(models), _median_keypoints(db)
    return _Attempt(options, models, rec, timings, kps, floor_failures(rec, len(names), kps, options))


def _largest(models: dict[int, pycolmap.Reconstruction]) -> pycolmap.Reconstruction | None:
    if not models:
        return None
    return max(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()))


def reconstruct(images: Sequence[ImageInput], workdir: str | os.PathLike, prior: Camera | None = None,
                options: ColmapOptions = ColmapOptions()) -> ColmapResult:
    """Run COLMAP on ordered frames and keep the largest model (paper Sec. V-A (ii)).

    Args:
        images: frames in temporal order, each (H, W, 3) uint8 RGB or an image file path.
        workdir: output folder (created; its ``images/``, ``sparse/`` and database are replaced).
        prior: known intrinsics at the images' resolution, used as COLMAP's initial camera
            (``has_prior_focal_length``); None starts from focal = 1.2 max(W, H).
        options: see :class:`ColmapOptions`.

    Raises:
        ColmapInputError: unreadable images, mixed sizes, a prior of another resolution.
        ColmapError: no model, or one below a floor of ``options`` (``min_registered_ratio``,
            ``max_reproj_px``, ``min_points``, ``min_track_length``, ``min_median_keypoints``), after
            the one retry at ``first_octave = -1`` that ``retry_first_octave`` allows from 0.

    The result is the same for the same inputs: the retry is decided by the first attempt's figures.
    """
    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 3  # COLMAP's own failures come back as ColmapError instead
    try:
        return _reconstruct(images, Path(workdir), prior, options)
    finally:
        pycolmap.logging.minloglevel = level


def _reconstruct(images: Sequence[ImageInput], workdir: Path, prior: Camera | None,
                 options: ColmapOptions) -> ColmapResult:
    workdir.mkdir(parents=True, exist_ok=True)
    image_dir, db, mapper_dir = workdir / IMAGES_DIR, workdir / DATABASE, workdir / "_mapper"
    for stale in (db, mapper_dir, workdir / "sparse", workdir / RESULT_JSON, workdir / POINTS_NPZ):
        if stale.is_dir():
            shutil.rmtree(stale)
        elif stale.exists():
            stale.unlink()
    names, (width, height) = _stage_images(images, image_dir)
    index_of = {name: i for i, name in enumerate(names)}

    run = _attempt(db, image_dir, mapper_dir, names, (width, height), prior, options)
    first = None
    if run.failures and options.first_octave == 0 and options.retry_first_octave:
        first = run  # thin at the frames' resolution: SIFT on them upsampled 2x finds more
        run = _attempt(db, image_dir, mapper_dir, names, (width, height), prior, replace(options, first_octave=-1))
    if run.failures:
        _refuse(run, first, db, names, options)
    rec, models, timings = run.rec, run.models, dict(run.timings)
    warnings = [w for w in [_texture_cause(run.median_kps, run.options)] if w]
    if first is not None:
        timings["first_attempt"] = sum(first.timings.values())
        warnings.append(f"at {options.fix_prefix}first_octave = 0 the reconstruction failed its floors "
                        f"({'; '.join(first.failures)}); kept the retry at first_octave = -1, which passed them "
                        f"({_setting(options, 'first_octave', -1)} skips the first attempt)")

    result = replace(_result_from_model(rec, index_of, len(names), timings,
                                        tuple(sorted((m.num_reg_images() for m in models.values()), reverse=True)),
                                        options.camera_model, workdir),
                     median_keypoints=run.median_kps, first_octave_used=run.options.first_octave,
                     retried=first is not None, warnings=tuple(warnings))
    sparse = workdir / SPARSE_DIR
    sparse.mkdir(parents=True)
    rec.write_binary(sparse)
    save_npz(workdir / POINTS_NPZ, xyz=result.points_xyz, rgb=result.points_rgb,
             error_px=np.array([p.error for p in rec.points3D.values()], dtype=float))
    _write_json_atomic(workdir / RESULT_JSON, result.to_json())
    if not options.keep_database:
        db.unlink(missing_ok=True)
    return result


def _refuse(run: _Attempt, first: _Attempt | None, db: Path, names: list[str], o: ColmapOptions) -> None:
    """Raise the :class:`ColmapError` of a model below its floors: each failed floor, then what to try."""
    n_reg = run.rec.num_reg_images() if run.rec is not None else 0
    failures = list(run.failures)
    if first is not None:
        failures = [f"at first_octave = 0: {'; '.join(first.failures)}; retried at first_octave = -1 (SIFT on "
                    "the frames upsampled 2x):", *failures]
    texture = _texture_cause(run.median_kps, run.options)
    causes = [texture] if texture else [_octave_hint(o)] if run.options.first_octave == 0 else []
    if n_reg < o.min_registered_ratio * len(names):
        causes += _diagnose(db, names, n_reg, o)
    causes.append("a longer or slower flight (more frames of the room), or, if the reconstruction is good enough "
                  "for you, lower the floor that failed")
    if not o.keep_database:
        db.unlink(missing_ok=True)
    raise ColmapError(n_reg, len(names), causes, failures)


def _result_from_model(rec: pycolmap.Reconstruction, index_of: dict[str, int], total: int,
                       timings: dict[str, float], model_sizes: tuple[int, ...], model: str,
                       workdir: Path) -> ColmapResult:
    cams = list(rec.cameras.values())
    if len(cams) != 1:
        raise ColmapError(rec.num_reg_images(), total, [f"expected one shared camera, the model has {len(cams)}"])
    cam = cams[0]
    T_wc = {}
    for image in rec.images.values():
        if image.has_pose:
            T_wc[index_of[image.name]] = np.linalg.inv(_rigid_to_4x4(image.cam_from_world()))
    pts = list(rec.points3D.values())
    xyz = np.array([p.xyz for p in pts], dtype=float).reshape(-1, 3)
    rgb = np.array([p.color for p in pts], dtype=np.uint8).reshape(-1, 3)
    return ColmapResult(
        camera=camera_from_colmap(model, cam.params, cam.width, cam.height), T_wc=T_wc, total=total,
        reprojection_px=float(rec.compute_mean_reprojection_error()), points_xyz=xyz, points_rgb=rgb,
        mean_track_length=float(rec.compute_mean_track_length()) if len(pts) else 0.0,
        timings_s=timings, model_sizes=model_sizes, workdir=workdir,
        colmap_params=tuple(float(v) for v in cam.params),
        image_files=tuple(f"{IMAGES_DIR}/{name}" for name in sorted(index_of, key=index_of.get)))


def _rigid_to_4x4(rigid: pycolmap.Rigid3d) -> np.ndarray:
    """cam_from_world as a (4, 4) matrix (Rigid3d.matrix() is (3, 4))."""
    m = np.eye(4)
    m[:3, :4] = np.asarray(rigid.matrix())
    return m


def _write_json_atomic(path: Path, obj: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)
