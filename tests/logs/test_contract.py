"""The README contract held to its word (issue 24, points 1-8), each on a file written here with the
``mcap`` library directly (``foreign.py``), never with the project's writer unless the point is
about the project's writer."""

from __future__ import annotations

import base64
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tubenerf_flow.logs.demo_log import DemoLog
from tubenerf_flow.logs.container import crc_coverage
from tubenerf_flow.logs.contract import BUILTIN_WRITER, CONTRACT_VERSION, DemoLogError, DemoReadConfig
from tubenerf_flow.logs.mcap_io import builtin_world, read_demo_import, read_demo_mcap
from tubenerf_flow.logs.writer import write_demo_mcap

from .foreign import jpeg, write_foreign
from .synthetic import H, N_IMAGES, N_STEPS, W, make_log

README = Path(__file__).resolve().parents[2] / "README.md"


def _error(path: Path, config: DemoReadConfig = DemoReadConfig()) -> DemoLogError:
    with pytest.raises(DemoLogError) as e:
        read_demo_mcap(path, config)
    assert path.name in str(e.value) and e.value.fix in str(e.value)
    return e.value


def _with_image_at(log: DemoLog, t_s: float) -> DemoLog:
    """The log with one more image, captured at t_s (kept in time order)."""
    t = np.append(log.image_t_s, t_s)
    order = np.argsort(t)
    images = [(log.images_jpeg + [jpeg(W, H, seed=99)])[i] for i in order]
    return replace(log, image_t_s=t[order], images_jpeg=images)


# --- 1. meta is free-form; only the built-in writer's meta.world names the built-in world ----------
@pytest.mark.parametrize("world", ['"the lab, hall B"', '{"scene_seed": 3}', "[1, 2]"])
def test_meta_world_of_another_writer_is_never_the_builtin_world(tmp_path: Path, world: str) -> None:
    path = write_foreign(tmp_path / "f.mcap", make_log(), metadata={"contract_version": "1.1",
                                                                    "meta": f'{{"world": {world}, "pilot": "A"}}'})
    log = read_demo_mcap(path)
    assert log.meta["pilot"] == "A" and "world" in log.meta  # kept as the user wrote it
    assert log.writer == "a-users-logger/0.1"
    assert builtin_world(log) is None


def test_meta_world_of_a_file_that_imitates_nothing_but_the_key(tmp_path: Path) -> None:
    """A foreign writer naming itself like ours but without the separator is not ours either."""
    path = write_foreign(tmp_path / "f.mcap", make_log(), library=BUILTIN_WRITER + "-fork",
                         metadata={"meta": '{"world": {"scene_seed": 3}}'})
    assert builtin_world(read_demo_mcap(path)) is None


def test_the_builtin_writers_world_is_read(tmp_path: Path, demo_log: DemoLog) -> None:
    log = read_demo_mcap(write_demo_mcap(tmp_path / "demo.mcap", demo_log))
    assert log.writer.startswith(BUILTIN_WRITER + " contract " + CONTRACT_VERSION)
    assert builtin_world(log) == demo_log.meta["world"]
    # the same meta, a string world, from the built-in writer: still not a world spec
    log = read_demo_mcap(write_demo_mcap(tmp_path / "s.mcap", replace(demo_log, meta={"world": "lab"})))
    assert builtin_world(log) is None


# --- 2. images outside the poses' span: dropped with a count, or refused; never a clamped pose ---
def test_an_image_after_the_last_pose_is_dropped_and_counted(tmp_path: Path) -> None:
    log = make_log()
    late = float(log.est_t_s[-1]) + 0.037  # the case: 37 ms after the last pose
    early = float(log.est_t_s[0]) - 0.010
    path = write_foreign(tmp_path / "f.mcap", _with_image_at(_with_image_at(log, late), early))
    back, report = read_demo_import(path)
    assert report.images_dropped == 2 and back.n_images == N_IMAGES
    assert back.image_t_s[0] >= back.est_t_s[0] and back.image_t_s[-1] <= back.est_t_s[-1]
    assert back.images_jpeg == log.images_jpeg  # exactly the images inside the span, in order
    (note,) = [n for n in report.notes(path) if "dropped" in n]
    assert "dropped 2 images" in note and f"{log.est_t_s[-1]:.6f}" in note


def test_an_image_outside_the_span_is_refused_on_request(tmp_path: Path) -> None:
    log = make_log()
    path = write_foreign(tmp_path / "f.mcap", _with_image_at(log, float(log.est_t_s[-1]) + 0.037))
    e = _error(path, DemoReadConfig(images_outside_poses="refuse", fix_prefix="-s demo."))
    assert e.topic == "/camera/image" and f"1 of {N_IMAGES + 1} images lie outside" in e.problem
    assert "-s demo.images_outside_poses=drop" in e.fix


def test_the_ground_truths_span_counts_too(tmp_path: Path) -> None:
    """An image inside the estimator's span but after the last true pose would get a clamped truth."""
    log = make_log()
    short = replace(log, gt_t_s=log.gt_t_s[:-2], gt_T_IB=log.gt_T_IB[:-2])
    path = write_foreign(tmp_path / "f.mcap", _with_image_at(short, float(log.est_t_s[-2]) + 0.01))
    back, report = read_demo_import(path)
    assert report.images_dropped == 1 and back.image_t_s[-1] <= back.gt_t_s[-1]
    assert report.pose_span_s == (float(log.est_t_s[0]), float(log.gt_t_s[-3]))


# --- 3. every image's size is checked ---------------------------------------------------------------
def test_one_image_of_another_size_is_named(tmp_path: Path) -> None:
    log = make_log()
    small = jpeg(W // 2, H // 2)
    path = write_foreign(tmp_path / "f.mcap", log,
                         mutate=lambda t, i, m: {**m, "data": base64.b64encode(small).decode()}
                         if t == "/camera/image" and i == 7 else m)
    e = _error(path)
    assert e.topic == "/camera/image"
    assert f"image 7 (t = {log.image_t_s[7]:.6f} s) is {W // 2}x{H // 2}" in e.problem and f"{W}x{H}" in e.problem
    assert "every image at that size" in e.fix


def test_an_image_without_a_jpeg_header_is_named(tmp_path: Path) -> None:
    bad = base64.b64encode(b"\xff\xd8" + b"\x00" * 40).decode()
    path = write_foreign(tmp_path / "f.mcap", make_log(), mutate=lambda t, i, m: {**m, "data": bad}
                         if t == "/camera/image" and i == 12 else m)
    e = _error(path)
    assert "image 12" in e.problem and "no readable JPEG header" in e.problem


# --- 4. the metadata record: every key optional ------------------------------------------------------
def test_metadata_without_contract_version_is_read(tmp_path: Path) -> None:
    path = write_foreign(tmp_path / "f.mcap", make_log(), metadata={"meta": '{"robot": "x"}'})
    assert read_demo_mcap(path).meta == {"robot": "x"}


@pytest.mark.parametrize("version", ["1.0", "1.1", "1.12"])
def test_metadata_of_any_1x_is_read(tmp_path: Path, version: str) -> None:
    path = write_foreign(tmp_path / "f.mcap", make_log(), metadata={"contract_version": version})
    assert read_demo_mcap(path).meta == {}


@pytest.mark.parametrize("version", ["", "2.0", "1", "one"])
def test_metadata_with_an_unreadable_version_is_refused_quoting_it(tmp_path: Path, version: str) -> None:
    path = write_foreign(tmp_path / "f.mcap", make_log(), metadata={"contract_version": version})
    e = _error(path)
    assert f"contract_version {version!r}" in e.problem and "1.x" in e.problem


# --- 5. the expert's period: the tube's T_s, within a documented tolerance ---------------------------
def _retimed(factor: float) -> DemoLog:
    log = make_log()
    t = np.round((1.0 + (log.step_t_s - 1.0) * factor) * 1e9) / 1e9
    return replace(log, step_t_s=t, est_t_s=t.copy(), gt_t_s=t.copy())


def test_expert_period_within_the_tolerance_is_accepted(tmp_path: Path) -> None:
    path = write_foreign(tmp_path / "f.mcap", _retimed(1.05))  # 0.105 s against 0.1 s: 5 %
    assert read_demo_mcap(path, DemoReadConfig(step_dt_s=0.1)).n_steps == N_STEPS
    e = _error(path, DemoReadConfig(step_dt_s=0.1, step_dt_rel_tol=0.02, fix_prefix="-s demo."))
    assert e.topic == "/expert/step" and "every 0.105 s" in e.problem and "(±2%)" in e.problem
    assert "-s demo.step_dt_rel_tol" in e.fix


def test_expert_at_another_rate_is_refused(tmp_path: Path) -> None:
    path = write_foreign(tmp_path / "f.mcap", _retimed(2.0))
    assert "every 0.2 s" in _error(path, DemoReadConfig(step_dt_s=0.1)).problem


# --- 6. CRCs: whatever the file carries is checked; what it lacks is said once ----------------------
def test_the_mcap_writers_default_leaves_the_metadata_unprotected_and_says_so(tmp_path: Path) -> None:
    meta = '{"robot": "x1"}'
    path = write_foreign(tmp_path / "f.mcap", make_log(), metadata={"meta": meta})  # mcap's defaults
    cov = crc_coverage(path)
    assert cov.chunks > 0 and cov.chunks_without_crc == 0 and not cov.data_section_crc and cov.summary_crc
    _, report = read_demo_import(path)
    (note,) = [n for n in report.notes(path) if "CRC" in n]
    assert "no data-section CRC" in note and "enable_data_crcs=True" in note
    # what the note warns of: a changed byte in the metadata record goes unnoticed
    data = path.read_bytes()
    path.write_bytes(data.replace(b"x1", b"x2"))
    assert read_demo_mcap(path).meta == {"robot": "x2"}


def test_with_data_crcs_the_same_change_is_caught(tmp_path: Path) -> None:
    path = write_foreign(tmp_path / "f.mcap", make_log(), metadata={"meta": '{"robot": "x1"}'}, data_crcs=True)
    assert crc_coverage(path).unprotected() == []
    assert read_demo_import(path)[1].notes(path) == []
    path.write_bytes(path.read_bytes().replace(b"x1", b"x2"))
    assert "crc validation failed in DataEnd" in _error(path).problem


def test_coverage_counts_chunks_without_crc_and_unchunked_messages(tmp_path: Path) -> None:
    cov = crc_coverage(write_foreign(tmp_path / "a.mcap", make_log(), crcs=False))
    assert cov.chunks > 0 and cov.chunks_without_crc == cov.chunks and cov.summary_crc is False
    assert any("chunks (written with CRC 0)" in p for p in cov.unprotected())
    cov = crc_coverage(write_foreign(tmp_path / "b.mcap", make_log(), chunking=False))
    assert cov.chunks == 0 and cov.messages_outside_chunks > N_IMAGES
    assert any("messages written outside chunks" in p for p in cov.unprotected())


def test_the_builtin_writer_protects_everything(tmp_path: Path, demo_log: DemoLog) -> None:
    cov = crc_coverage(write_demo_mcap(tmp_path / "demo.mcap", demo_log))
    assert cov.data_section_crc and cov.summary_crc and cov.chunks_without_crc == 0 and cov.unprotected() == []


# --- 7. the README and the checks agree: schemas, R and P, frame ids -------------------------------
def test_a_schemaless_channel_outside_the_contract_is_ignored(tmp_path: Path) -> None:
    # foreign.py writes /imu schemaless (schema id 0): a topic outside the contract
    assert read_demo_mcap(write_foreign(tmp_path / "f.mcap", make_log())).n_steps == N_STEPS


@pytest.mark.parametrize("data", [b"", b"not json", b"[1]"])
def test_a_contract_channel_must_embed_its_schema(tmp_path: Path, data: bytes) -> None:
    path = write_foreign(tmp_path / "f.mcap", make_log(), schema_data={"/estimator/pose": data})
    e = _error(path)
    assert e.topic == "/estimator/pose" and "embeds no JSON Schema" in e.problem


def test_r_and_p_are_not_read(tmp_path: Path) -> None:
    """ROS's calibrator writes P for the rectified image (another focal length): the raw images
    that are logged are described by K and D alone."""
    path = write_foreign(tmp_path / "f.mcap", make_log(), mutate=lambda t, i, m: {
        **m, "R": [0.9, 0, 0, 0, 1, 0, 0, 0, 1], "P": [40.0, 0, 30, 0, 0, 40.0, 22, 0, 0, 0, 1, 0]}
        if t == "/camera/calibration" else m)
    assert read_demo_mcap(path).camera == make_log().camera


def test_the_image_frame_id_is_checked(tmp_path: Path) -> None:
    log = make_log()
    path = write_foreign(tmp_path / "f.mcap", log, mutate=lambda t, i, m: {**m, "frame_id": "cam0"}
                         if t == "/camera/image" and i == 3 else m)
    e = _error(path)
    assert e.topic == "/camera/image" and f"message 3 (t = {log.image_t_s[3]:.6f} s) has frame_id 'cam0'" in e.problem


def test_solve_ms_is_optional_on_every_step_or_none(tmp_path: Path) -> None:
    log = replace(make_log(), solve_ms=None)
    assert read_demo_mcap(write_foreign(tmp_path / "f.mcap", log)).solve_ms is None
    path = write_foreign(tmp_path / "g.mcap", make_log(), mutate=lambda t, i, m: {
        k: v for k, v in m.items() if k != "solve_ms"} if t == "/expert/step" and i == 4 else m)
    e = _error(path)
    assert "solve_ms is set on 9 of 10 steps" in e.problem


# --- 8. smaller points --------------------------------------------------------------------------------
def test_too_few_images_names_the_parameter(tmp_path: Path) -> None:
    path = write_foreign(tmp_path / "f.mcap", make_log())
    e = _error(path, DemoReadConfig(min_images=N_IMAGES + 1, fix_prefix="-s demo."))
    assert f"has {N_IMAGES} images" in e.problem and e.fix == "record a longer flight, or lower -s demo.min_images"
    e = _error(path, DemoReadConfig(min_steps=N_STEPS + 1, fix_prefix="-s demo."))
    assert e.fix.endswith("-s demo.min_steps")


def test_a_truncated_file_says_what_went_wrong(tmp_path: Path) -> None:
    data = write_foreign(tmp_path / "f.mcap", make_log()).read_bytes()
    cut = tmp_path / "cut.mcap"
    problems = set()
    for n in range(9, len(data), max(1, len(data) // 97)):
        cut.write_bytes(data[:n])
        problems.add(_error(cut).problem)
    for p in problems:
        assert not re.search(r"\w: *\)", p), p  # never an empty 'EndOfFile: '
    assert any("EndOfFile: the file ends inside a record" in p for p in problems)


# --- the documents --------------------------------------------------------------------------------
def _readme_contract() -> str:
    text = README.read_text()
    start = text.index("## Bring your own flight")
    return text[start:text.index("\n## ", start + 1)]


def test_readme_and_contract_md_are_the_same_contract() -> None:
    doc = (Path(__file__).resolve().parents[2] / "tubenerf_flow" / "logs" / "CONTRACT.md").read_text()
    assert doc.strip() in _readme_contract()
    assert f"(version {CONTRACT_VERSION})" in doc


def test_readme_names_every_demo_import_parameter_and_limit() -> None:
    from stages.demo import Params

    text = _readme_contract()
    defaults = Params()
    for name in ("min_images", "min_steps", "step_dt_rel_tol", "images_outside_poses"):
        assert f"`demo.{name}`" in text, name
        assert str(getattr(defaults, name)) in text, name
    for phrase in ("R` and `P` are not read", "enable_data_crcs", "free-form", "reads every 1.0 file", "unit (within 1e-3)"):
        assert phrase in text, phrase
