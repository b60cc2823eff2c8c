"""write_demo_mcap / read_demo_mcap: exact round trip, a foreign file, and every broken file -> DemoLogError."""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tubenerf_flow.logs import foxglove as fx
from tubenerf_flow.logs.demo_log import DemoLog, DemoLogValidationError
from tubenerf_flow.logs.contract import CONTRACT_VERSION, REQUIRED_TOPICS, TOPIC_SCHEMAS, DemoLogError, DemoReadConfig
from tubenerf_flow.logs.mcap_io import read_demo_mcap
from tubenerf_flow.logs.writer import write_demo_mcap

from .synthetic import HORIZON, N_IMAGES, N_STEPS, make_log
from .foreign import write_foreign

EXACT_FIELDS = ("image_t_s", "est_t_s", "step_t_s", "o_bar", "u", "u_bar", "x_bar", "x_des", "x_hat", "solve_ms",
                "gt_t_s", "x_true")
POSE_FIELDS = ("T_BC", "est_T_IB", "gt_T_IB")


def assert_same_log(a: DemoLog, b: DemoLog, pose_atol: float) -> None:
    for name in EXACT_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
            continue
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), f"{name} differs bit-wise"
    for name in POSE_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
            continue
        np.testing.assert_allclose(y, x, rtol=0, atol=pose_atol, err_msg=name)
    assert a.images_jpeg == b.images_jpeg
    assert a.camera == b.camera


# --- round trip ---------------------------------------------------------------------------------
@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_round_trip_is_exact(tmp_path: Path, demo_log: DemoLog, compression: str) -> None:
    path = write_demo_mcap(tmp_path / "demo.mcap", demo_log, compression=compression)
    back = read_demo_mcap(path)
    # every array bit for bit; poses pass through a quaternion, so they agree to rounding only
    assert_same_log(demo_log, back, pose_atol=2e-15)
    assert back.meta == demo_log.meta
    assert back.horizon == HORIZON and back.n_images == N_IMAGES and back.n_steps == N_STEPS
    assert not list(tmp_path.glob(".*partial")), "the partial file must be renamed away"


def test_round_trip_without_ground_truth(tmp_path: Path) -> None:
    log = make_log(seed=3, ground_truth=False)
    back = read_demo_mcap(write_demo_mcap(tmp_path / "real.mcap", log))
    assert back.gt_t_s is None and back.gt_T_IB is None and back.x_true is None
    assert_same_log(log, back, pose_atol=2e-15)
    with pytest.raises(DemoLogError) as e:
        read_demo_mcap(tmp_path / "real.mcap", DemoReadConfig(require_ground_truth=True))
    assert e.value.topic == "/ground_truth/pose" and "missing" in str(e.value)


def test_times_off_the_ns_grid_round_to_the_nearest_ns(tmp_path: Path, demo_log: DemoLog) -> None:
    from dataclasses import replace

    t = demo_log.step_t_s + 1.23e-10  # off the grid by 0.123 ns
    log = replace(demo_log, step_t_s=t, est_t_s=t, gt_t_s=t)
    back = read_demo_mcap(write_demo_mcap(tmp_path / "d.mcap", log))
    assert not np.array_equal(back.step_t_s, t)
    np.testing.assert_allclose(back.step_t_s, t, rtol=0, atol=0.5e-9)
    np.testing.assert_array_equal(back.step_t_s, demo_log.step_t_s)


def test_writer_refuses_times_that_collide_at_1ns(tmp_path: Path, demo_log: DemoLog) -> None:
    from dataclasses import replace

    t = demo_log.image_t_s.copy()
    t[5] = t[4] + 1e-10
    with pytest.raises(DemoLogValidationError, match="image_t_s.*1 ns"):
        write_demo_mcap(tmp_path / "d.mcap", replace(demo_log, image_t_s=t))
    assert not any(tmp_path.iterdir()), "a refused write leaves no file"


def test_writer_refuses_an_invalid_log(tmp_path: Path, demo_log: DemoLog) -> None:
    from dataclasses import replace

    with pytest.raises(DemoLogValidationError, match="x_hat"):
        write_demo_mcap(tmp_path / "d.mcap", replace(demo_log, x_hat=demo_log.x_hat[:, :7]))
    assert not any(tmp_path.iterdir())


# --- what Foxglove sees -------------------------------------------------------------------------
def test_file_embeds_the_foxglove_schemas_and_metadata(tmp_path: Path, demo_log: DemoLog) -> None:
    path = write_demo_mcap(tmp_path / "demo.mcap", demo_log, calibration_period_s=0.25)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        topics = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
        assert {t: s.name for t, s in topics.items()} == TOPIC_SCHEMAS
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == schema.name
        msgs: dict[str, list[dict]] = {}
        for _, ch, m in reader.iter_messages():
            msgs.setdefault(ch.topic, []).append(json.loads(m.data))
        md = {m.name: m.metadata for m in reader.iter_metadata()}
    img = msgs["/camera/image"][0]
    assert img["format"] == "jpeg" and base64.b64decode(img["data"]) == demo_log.images_jpeg[0]
    assert img["timestamp"] == {"sec": 1, "nsec": int(round(demo_log.image_t_s[0] * 1e9)) - 10**9}
    cal = msgs["/camera/calibration"]
    assert len(cal) == 3  # 0.25 s period over a 0.63 s image span: at 0, 0.25, 0.5 s
    cam = demo_log.camera
    assert cal[0]["distortion_model"] == "plumb_bob" and cal[0]["D"] == [*cam.dist, 0.0]
    assert cal[0]["K"] == [cam.fx, 0, cam.cx - 0.5, 0, cam.fy, cam.cy - 0.5, 0, 0, 1]  # ROS pixel convention
    tf = [m for m in msgs["/tf"] if (m["parent_frame_id"], m["child_frame_id"]) == ("base_link", "camera")]
    assert len(tf) == 1
    np.testing.assert_allclose([tf[0]["translation"][a] for a in "xyz"], demo_log.T_BC[:3, 3])
    assert len(msgs["/tf"]) == 1 + len(demo_log.est_t_s)  # + world -> base_link per estimator pose
    assert len(msgs["/expert/step"]) == N_STEPS and len(msgs["/expert/step"][0]["x_des"]) == HORIZON + 1
    meta = md["tubenerf"]
    assert meta["contract_version"] == CONTRACT_VERSION
    assert json.loads(meta["state_layout"]) == ["px", "py", "pz", "vx", "vy", "vz", "roll", "pitch"]
    assert json.loads(meta["meta"]) == demo_log.meta


# --- a file from someone else's logger ----------------------------------------------------------
@pytest.mark.parametrize("chunking", [True, False])
def test_foreign_file_imports(tmp_path: Path, chunking: bool) -> None:
    log = make_log(seed=5)
    path = write_foreign(tmp_path / "flight.mcap", log, chunking=chunking)
    back = read_demo_mcap(path)
    assert back.meta == {}  # no tubenerf metadata record: fine
    assert back.x_true is None  # the logger wrote no x_true
    for name in ("image_t_s", "step_t_s", "o_bar", "u", "u_bar", "x_bar", "x_des", "x_hat", "solve_ms", "gt_t_s"):
        assert getattr(back, name).tobytes() == getattr(log, name).tobytes(), name
    assert back.images_jpeg == log.images_jpeg and back.camera == log.camera
    # scipy's quaternions, rounded to float32 by the logger
    np.testing.assert_allclose(back.est_T_IB, log.est_T_IB, atol=1e-6)
    np.testing.assert_allclose(back.T_BC, log.T_BC, atol=1e-6)


def test_foreign_file_without_ground_truth_imports(tmp_path: Path) -> None:
    back = read_demo_mcap(write_foreign(tmp_path / "f.mcap", make_log(seed=6), drop=("/ground_truth/pose",)))
    assert back.gt_t_s is None and not back.has_ground_truth


# --- broken files: always one DemoLogError naming the file -------------------------------------
def _read_error(path: Path, config: DemoReadConfig = DemoReadConfig()) -> DemoLogError:
    try:
        read_demo_mcap(path, config)
    except DemoLogError as e:
        assert path.name in str(e) and e.fix in str(e)
        return e
    raise AssertionError(f"{path.name} was read without error")


def test_truncated_files(tmp_path: Path, demo_log: DemoLog) -> None:
    data = (write_demo_mcap(tmp_path / "demo.mcap", demo_log)).read_bytes()
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(b"")
    assert _read_error(bad).problem == "is empty (0 bytes)"
    for n in [4, 8, 9, 30, 500, len(data) // 3, len(data) // 2, len(data) - 40, len(data) - 9, len(data) - 1,
              *range(1, len(data), 211)]:
        bad.write_bytes(data[:n])
        e = _read_error(bad)
        assert "truncated or corrupt" in e.problem and e.topic is None, (n, e)


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, offset of the record's content, content length) of each top-level record."""
    out, off = [], 8
    while off < len(data) - 8:
        opcode, length = data[off], struct.unpack_from("<Q", data, off + 1)[0]
        out.append((opcode, off + 9, length))
        off += 9 + length
    return out


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_bit_flip_inside_a_chunk(tmp_path: Path, demo_log: DemoLog, compression: str) -> None:
    data = write_demo_mcap(tmp_path / "demo.mcap", demo_log, compression=compression).read_bytes()
    chunks = [(o, n) for op, o, n in _records(data) if op == 0x06]
    assert chunks
    bad = tmp_path / "flipped.mcap"
    start, length = chunks[0]
    for off in (start + length // 2, start + length - 1, start + 40):
        b = bytearray(data)
        b[off] ^= 0x01
        bad.write_bytes(bytes(b))
        e = _read_error(bad)
        assert "corrupt" in e.problem
    if compression == "none":  # inside the JSON of an expert step: a digit changes, JSON stays valid
        at = data.index(b'"x_hat":[') + len(b'"x_hat":[') + 3
        b = bytearray(data)
        b[at] = ord("7") if b[at] != ord("7") else ord("3")
        bad.write_bytes(bytes(b))
        assert "crc validation failed" in _read_error(bad).problem


def test_any_single_bit_flip_is_caught(tmp_path: Path, demo_log: DemoLog) -> None:
    """A sweep over the whole file: header, chunks, indexes, summary, footer, magic."""
    data = write_demo_mcap(tmp_path / "demo.mcap", demo_log, compression="lz4").read_bytes()
    bad = tmp_path / "flipped.mcap"
    for off in range(0, len(data), 89):
        b = bytearray(data)
        b[off] ^= 0x10
        bad.write_bytes(bytes(b))
        _read_error(bad)


def test_flipped_data_end_opcode_is_caught(tmp_path: Path, demo_log: DemoLog) -> None:
    """An unknown opcode is skipped by the MCAP reader: a DataEnd turned unknown would skip its CRC check."""
    data = write_demo_mcap(tmp_path / "demo.mcap", demo_log).read_bytes()
    (data_end,) = [o - 9 for op, o, _ in _records(data) if op == 0x0F]
    b = bytearray(data)
    b[data_end] ^= 0x10
    (tmp_path / "demo.mcap").write_bytes(bytes(b))
    assert "no DataEnd record" in _read_error(tmp_path / "demo.mcap").problem


def test_flip_in_unchunked_file_is_caught_by_the_data_section_crc(tmp_path: Path, demo_log: DemoLog) -> None:
    """No chunk CRC here: only the data-section CRC protects the messages (make_reader skips it)."""
    path = write_foreign(tmp_path / "flat.mcap", demo_log, chunking=False, data_crcs=True)
    data = path.read_bytes()
    at = data.index(b'"solve_ms": ') + len(b'"solve_ms": ')
    b = bytearray(data)
    b[at] = ord("9") if b[at] != ord("9") else ord("1")
    path.write_bytes(bytes(b))
    assert "crc validation failed in DataEnd" in _read_error(path).problem


def test_wrong_schema(tmp_path: Path, demo_log: DemoLog) -> None:
    path = write_foreign(tmp_path / "ros.mcap", demo_log, schemas={"/camera/image": ("sensor_msgs/Image", "ros2msg")})
    e = _read_error(path)
    assert e.topic == "/camera/image"
    assert "topic /camera/image" in str(e) and "'sensor_msgs/Image'" in str(e) and "foxglove.CompressedImage" in str(e)


def test_schemaless_channel(tmp_path: Path, demo_log: DemoLog) -> None:
    e = _read_error(write_foreign(tmp_path / "raw.mcap", demo_log, schemas={"/expert/step": ("", "")}))
    assert e.topic == "/expert/step" and "no schema" in e.problem


@pytest.mark.parametrize("topic", REQUIRED_TOPICS)
def test_missing_topic(tmp_path: Path, demo_log: DemoLog, topic: str) -> None:
    e = _read_error(write_foreign(tmp_path / "partial.mcap", demo_log, drop=(topic,)))
    assert e.topic == topic and f"topic {topic}: is missing" in str(e)
    assert "README 'Bring your own flight'" in str(e)


def test_topic_without_messages(tmp_path: Path, demo_log: DemoLog) -> None:
    path = write_foreign(tmp_path / "empty.mcap", demo_log, mutate=lambda t, i, m: None if t == "/expert/step" else m)
    e = _read_error(path)
    assert e.topic == "/expert/step" and "no messages" in e.problem


@pytest.mark.parametrize(
    ("topic", "edit", "needle"),
    [
        ("/expert/step", lambda m: {k: v for k, v in m.items() if k != "x_hat"}, "field 'x_hat' is missing"),
        ("/expert/step", lambda m: {**m, "x_des": [r[:7] for r in m["x_des"]]}, "field 'x_des[0]' has 7 values, expected 8"),
        ("/expert/step", lambda m: {**m, "u": [0.0, "1", 0.0]}, "field 'u[1]' is '1', expected a number"),
        ("/camera/image", lambda m: {**m, "data": "***"}, "field 'data' is not base64"),
        ("/camera/image", lambda m: {**m, "format": "png"}, "format 'png', expected 'jpeg'"),
        ("/camera/calibration", lambda m: {**m, "D": [0.1, 0, 0, 0, 0.02]}, "k3 = 0.02"),
        ("/camera/calibration", lambda m: {**m, "distortion_model": "equidistant"}, "'equidistant'"),
        ("/estimator/pose", lambda m: {**m, "frame_id": "map"}, "frame_id 'map', expected 'world'"),
        ("/estimator/pose", lambda m: {**m, "pose": {**m["pose"], "orientation": {"x": 0, "y": 0, "z": 0, "w": 2}}}, "norm 2"),
        ("/tf", lambda m: {**m, "child_frame_id": "cam0"}, "no base_link->camera transform"),
        ("/expert/step", lambda m: {**m, "timestamp": {"sec": 1, "nsec": 10**9}}, "nsec < 1e9"),
    ],
)
def test_bad_message_names_topic_and_field(tmp_path: Path, demo_log: DemoLog, topic: str, edit, needle: str) -> None:
    path = write_foreign(tmp_path / "bad.mcap", demo_log, mutate=lambda t, i, m: edit(m) if t == topic and i == 0 else m)
    e = _read_error(path)
    assert e.topic == topic and needle in str(e), str(e)


def test_message_that_is_not_json(tmp_path: Path, demo_log: DemoLog) -> None:
    path = write_foreign(tmp_path / "bad.mcap", demo_log, mutate=lambda t, i, m: b"\x00\x01cdr" if t == "/expert/step" and i == 3 else m)
    e = _read_error(path)
    assert e.topic == "/expert/step" and "message 3" in e.problem and "not JSON" in e.problem


def test_timestamps_must_increase(tmp_path: Path, demo_log: DemoLog) -> None:
    dup = demo_log.image_t_s[4]

    def edit(t: str, i: int, m: dict) -> dict:
        if t == "/camera/image" and i == 5:
            ns = int(round(dup * 1e9))
            return {**m, "timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9}}
        return m

    e = _read_error(write_foreign(tmp_path / "dup.mcap", demo_log, mutate=edit))
    assert e.topic == "/camera/image" and "strictly increase" in e.problem and "message 5" in e.problem


def test_calibration_must_match_the_images(tmp_path: Path, demo_log: DemoLog) -> None:
    path = write_foreign(tmp_path / "c.mcap", demo_log,
                         mutate=lambda t, i, m: {**m, "width": 640, "height": 480} if t == "/camera/calibration" else m)
    e = _read_error(path)
    assert e.topic == "/camera/image" and "64x48" in e.problem and "640x480" in e.problem


def test_horizon_must_not_change(tmp_path: Path, demo_log: DemoLog) -> None:
    path = write_foreign(tmp_path / "h.mcap", demo_log,
                         mutate=lambda t, i, m: {**m, "x_des": m["x_des"][:-1]} if t == "/expert/step" and i == 2 else m)
    e = _read_error(path)
    assert e.topic == "/expert/step" and "horizon N must not change" in e.problem


def test_too_short_and_wrong_rate(tmp_path: Path, demo_log: DemoLog) -> None:
    path = write_demo_mcap(tmp_path / "demo.mcap", demo_log)
    e = _read_error(path, DemoReadConfig(min_images=N_IMAGES + 1))
    assert e.topic == "/camera/image" and f"has {N_IMAGES} images" in e.problem
    e = _read_error(path, DemoReadConfig(min_steps=N_STEPS + 1))
    assert e.topic == "/expert/step"
    e = _read_error(path, DemoReadConfig(step_dt_s=0.05))
    assert e.topic == "/expert/step" and "every 0.1 s" in e.problem
    assert read_demo_mcap(path, DemoReadConfig(step_dt_s=0.1)).n_steps == N_STEPS


@pytest.mark.parametrize(("key", "value", "needle"), [("state_layout", '["x", "y"]', "state_layout"),
                                                    ("contract_version", "2.0", "contract_version '2.0'"),
                                                    ("meta", "[1]", "not a JSON object")])
def test_metadata_with_other_layout_or_version(tmp_path: Path, demo_log: DemoLog, key: str, value: str, needle: str) -> None:
    path = write_foreign(tmp_path / "md.mcap", demo_log, metadata={"contract_version": "1.3", key: value})
    e = _read_error(path)
    assert needle in e.problem and e.topic is None


def test_metadata_of_another_minor_version_is_read(tmp_path: Path, demo_log: DemoLog) -> None:
    path = write_foreign(tmp_path / "md.mcap", demo_log, metadata={"contract_version": "1.7", "meta": '{"robot": "x"}'})
    assert read_demo_mcap(path).meta == {"robot": "x"}


def test_missing_file_and_directory(tmp_path: Path) -> None:
    e = _read_error(tmp_path / "nope.mcap")
    assert "no such file" in e.problem and "demo.source" in e.fix
    (tmp_path / "dir.mcap").mkdir()
    assert "cannot be opened" in _read_error(tmp_path / "dir.mcap").problem


def test_read_config_validation() -> None:
    with pytest.raises(ValueError, match="min_steps=1"):
        DemoReadConfig(min_steps=1)
    with pytest.raises(ValueError, match="step_dt_s=-0.1"):
        DemoReadConfig(step_dt_s=-0.1)


def test_every_schema_is_valid_json_schema_with_a_title() -> None:
    for name, schema in fx.SCHEMAS.items():
        assert json.loads(fx.schema_bytes(name))["title"] == name
        assert schema["type"] == "object" and "timestamp" in schema["properties"]


def test_contract_doc_lists_every_topic_and_schema() -> None:
    doc = (Path(fx.__file__).parent / "CONTRACT.md").read_text()
    for topic, schema in TOPIC_SCHEMAS.items():
        assert f"| `{topic}` | `{schema}` |" in doc, topic
    assert f"version {CONTRACT_VERSION}" in doc


def test_the_writer_gives_the_same_bytes_for_the_same_log(tmp_path: Path, demo_log: DemoLog) -> None:
    """No wall time, random id or path goes into the file: the demo's key fixes its bytes (issue 23)."""
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    a = write_demo_mcap(tmp_path / "a" / "demo.mcap", demo_log).read_bytes()
    b = write_demo_mcap(tmp_path / "b" / "demo.mcap", make_log()).read_bytes()  # an equal log, built again
    assert a == b
    from dataclasses import replace

    assert write_demo_mcap(tmp_path / "c.mcap", replace(demo_log, solve_ms=demo_log.solve_ms + 1e-3)).read_bytes() != a
