"""ROS 2 flights (rosbag2 MCAP, cdr with ros2msg schemas) read as DemoLogs, on bags written here with
mcap_ros2's writer and the standard message definitions (tests/logs/rosbag.py)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tubenerf_flow.frames import T_IB_batch, camera_extrinsic, rot_rpy
from tubenerf_flow.logs.demo_log import decode_jpeg
from tubenerf_flow.logs.container import read_container
from tubenerf_flow.logs.contract import ROS2, DemoLogError, DemoReadConfig, Ros2Mapping
from tubenerf_flow.logs.mcap_io import read_demo_mcap, scan_flight
from tubenerf_flow.logs.read_ros2 import scan as scan_ros2
from tubenerf_flow.logs.ros2_msgs import estimator_states
from tubenerf_flow.logs.writer import write_demo_mcap

from .rosbag import MSGS, SEPARATOR, schema_text, tf_chain, write_ros2_bag
from .synthetic import make_log

RAW = Ros2Mapping(ros_image_topic="/camera/color/image_raw")
POSE = Ros2Mapping(ros_estimator_topic="/pose")


def _fields_equal(a, b, skip=()) -> list[str]:
    """Names of the DemoLog fields that differ (arrays compared bit for bit)."""
    bad = []
    for f in dataclasses.fields(a):
        if f.name in skip:
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        same = np.array_equal(x, y) if isinstance(x, np.ndarray) or isinstance(y, np.ndarray) else x == y
        bad += [] if same else [f.name]
    return bad


def test_schema_texts_follow_rosbag2s_concatenation():
    text = schema_text("nav_msgs/Odometry")
    blocks = text.split(f"\n{SEPARATOR}\nMSG: ")
    assert blocks[0] == MSGS["nav_msgs/Odometry"]
    names = [b.split("\n", 1)[0] for b in blocks[1:]]
    assert len(names) == len(set(names)) and {"std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Quaternion",
                                              "geometry_msgs/TwistWithCovariance"} <= set(names)


@pytest.mark.parametrize("image,mapping", [("compressed", Ros2Mapping()), ("png", Ros2Mapping()), ("raw", RAW)])
def test_a_ros2_bag_reads_as_the_same_flight_as_its_foxglove_file(tmp_path, image, mapping):
    log = make_log()
    foxglove = read_demo_mcap(write_demo_mcap(tmp_path / "fx.mcap", log))
    bag = write_ros2_bag(tmp_path / "flight.mcap", log, image=image)
    for file, ros in ((bag, True), (tmp_path / "fx.mcap", False)):
        assert (read_container(file).profile == ROS2) is ros
    got = read_demo_mcap(bag, ros2_mapping=mapping)
    # the 3-link chain composes to T_BC up to rounding; every other field is bit for bit the Foxglove file's
    assert np.abs(got.T_BC - foxglove.T_BC).max() < 1e-12
    assert _fields_equal(got, foxglove, skip=("T_BC", "images_jpeg", "writer")) == []  # writer: the MCAP header of each file
    if image == "compressed":
        assert got.images_jpeg == log.images_jpeg  # jpeg passes through untouched
    else:  # png and rgb8 are lossless copies of the decoded jpeg, re-encoded at quality 95
        err = [np.abs(decode_jpeg(a).astype(int) - decode_jpeg(b).astype(int)).mean()
               for a, b in zip(got.images_jpeg, log.images_jpeg)]
        assert max(err) < 4.0 and got.images_jpeg != log.images_jpeg


def test_posestamped_estimator_reads_the_same_poses(tmp_path):
    log = make_log()
    got = read_demo_mcap(write_ros2_bag(tmp_path / "p.mcap", log, estimator="pose"), ros2_mapping=POSE)
    want = read_demo_mcap(write_demo_mcap(tmp_path / "fx.mcap", log))
    assert np.array_equal(got.est_T_IB, want.est_T_IB) and np.array_equal(got.est_t_s, want.est_t_s)


def test_rep103_optical_frame_three_links_below_base_link_is_the_projects_camera_frame(tmp_path):
    """base_link -> camera_link (mount: 45° nose down about y, 8 cm forward) -> camera_color_frame
    (15 mm left) -> camera_color_optical_frame (REP 103 quaternion (-0.5, 0.5, -0.5, 0.5)), written
    as a robot's static_transform_publisher would, must give frames.camera_extrinsic's OpenCV camera."""
    def T(R=np.eye(3), t=(0, 0, 0)):
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = R, t
        return out

    from tubenerf_flow.logs.foxglove import rot_from_quat_xyzw

    links = [("base_link", "camera_link", T(rot_rpy(0.0, np.deg2rad(45.0)), (0.08, 0.0, 0.0))),
             ("camera_link", "camera_color_frame", T(t=(0.0, 0.015, 0.0))),
             ("camera_color_frame", "camera_color_optical_frame", T(rot_from_quat_xyzw(np.array([-0.5, 0.5, -0.5, 0.5]))))]
    log = dataclasses.replace(make_log(), T_BC=np.eye(4))  # the bag's TF, not the log's, decides
    got = read_demo_mcap(write_ros2_bag(tmp_path / "tf.mcap", log, links=links))
    want = camera_extrinsic(45.0, offset_m=(0.08, 0.0, 0.0))
    assert np.allclose(got.T_BC[:3, :3], want[:3, :3], atol=1e-12)
    # the optical axis (camera z) looks forward and 45° down; image right (camera x) is body -y
    assert np.allclose(got.T_BC[:3, 2], [np.sqrt(0.5), 0, -np.sqrt(0.5)]) and np.allclose(got.T_BC[:3, 0], [0, -1, 0])
    # the imager's 15 mm offset is along camera_link y, which the 45° pitch leaves as body y
    assert np.allclose(got.T_BC[:3, 3], [0.08, 0.015, 0.0], atol=1e-12)


def test_tf_chain_via_a_common_ancestor_is_composed_through_it(tmp_path):
    """base_footprint -> base_link and base_footprint -> camera_link: the chain goes up, then down."""
    log = make_log()
    lift = np.eye(4)
    lift[2, 3] = 0.2
    mount, *rest = tf_chain(log.T_BC)
    links = [("base_footprint", "base_link", lift), ("base_footprint", "camera_link", lift @ mount[2]), *rest]
    bag = write_ros2_bag(tmp_path / "a.mcap", log, links=links, odom_child="base_footprint")
    scan = scan_ros2(read_container(bag), DemoReadConfig(), Ros2Mapping())
    assert scan.problems == []
    assert scan.tf_chain == ["base_link", "base_footprint", "camera_link", "camera_color_frame", "camera_color_optical_frame"]
    assert np.abs(scan.T_BC - log.T_BC).max() < 1e-12


def test_odometry_twist_is_body_frame_and_is_rotated_to_world(tmp_path):
    log = make_log()  # tilted up to 0.2 rad: a twist taken as world-frame would be off by several cm/s
    bag = write_ros2_bag(tmp_path / "o.mcap", log)
    scan = scan_ros2(read_container(bag), DemoReadConfig(), Ros2Mapping())
    assert np.abs(scan.est_x[:, 3:6] - log.x_hat[:, 3:6]).max() < 1e-9
    assert np.abs(scan.est_x[:, :3] - log.x_hat[:, :3]).max() < 1e-12
    assert np.abs(scan.est_x[:, 6:] - log.x_hat[:, 6:]).max() < 1e-9  # roll, pitch from the quaternion


def test_posestamped_velocity_is_differentiated_in_the_world_frame():
    t = np.linspace(0.0, 3.0, 301)
    x = np.zeros((len(t), 8))
    x[:, 0], x[:, 1], x[:, 2] = np.sin(t), np.cos(2 * t), 1 + 0.1 * t
    x[:, 6], x[:, 7] = 0.1 * np.sin(t), -0.2 * np.cos(t)
    got = estimator_states(T_IB_batch(x), t_s=t)
    v = np.stack([np.cos(t), -2 * np.sin(2 * t), 0.1 * np.ones_like(t)], 1)
    assert np.abs(got[1:-1, 3:6] - v[1:-1]).max() < 2e-4  # central differences, dt = 10 ms
    assert np.abs(got[:, 6:] - x[:, 6:]).max() < 1e-12


def test_rational_polynomial_with_zero_k3_to_k6_is_plumb_bob(tmp_path):
    log = make_log()

    def rational(topic, i, msg):
        if topic == "/camera/color/camera_info":
            msg = {**msg, "distortion_model": "rational_polynomial", "d": msg["d"][:4] + [0.0] * 4}
        return msg

    got = read_demo_mcap(write_ros2_bag(tmp_path / "r.mcap", log, edit=rational))
    assert got.camera == log.camera


def _edit(topic_wanted: str, change):
    return lambda topic, i, msg: change(i, msg) if topic == topic_wanted else msg


def _backwards(i, msg):
    if i == 5:  # message 5 stamped before message 4: a second clock, or a bad driver
        msg = {**msg, "header": {**msg["header"], "stamp": {"sec": 0, "nanosec": 5}}}
    return msg


BAD_BAGS = {
    "missing CameraInfo": (dict(drop=("/camera/color/camera_info",)), "/camera/color/camera_info", "is missing"),
    "broken TF chain": (dict(links=tf_chain(np.eye(4))[1:]), "/tf_static", "no TF chain from 'base_link'"),
    "unsupported distortion model": (dict(edit=_edit("/camera/color/camera_info", lambda i, m: {**m, "distortion_model": "equidistant"})),
                                     "/camera/color/camera_info", "distortion_model 'equidistant' is not supported"),
    "image size disagrees with CameraInfo": (dict(edit=_edit("/camera/color/camera_info", lambda i, m: {**m, "width": 640, "height": 480})),
                                             "/camera/color/image_raw/compressed", "images are 64x48 but /camera/color/camera_info says 640x480"),
    "stamps going backwards": (dict(edit=_edit("/camera/color/image_raw/compressed", _backwards)),
                               "/camera/color/image_raw/compressed", "header stamps do not strictly increase"),
}


@pytest.mark.parametrize("case", list(BAD_BAGS))
def test_a_bad_bag_is_refused_naming_its_topic(tmp_path, case):
    kwargs, topic, words = BAD_BAGS[case]
    bag = write_ros2_bag(tmp_path / "bad.mcap", make_log(), **kwargs)
    with pytest.raises(DemoLogError) as e:
        read_demo_mcap(bag)
    assert e.value.topic == topic and words in e.value.problem, str(e.value)
    assert f"topic {topic}: " in str(e.value) and e.value.fix


def test_a_bag_with_several_problems_names_them_all_and_the_import_counts_them(tmp_path):
    def edit(topic, i, msg):
        if topic == "/camera/color/camera_info":
            return {**msg, "distortion_model": "fisheye"}
        if topic == "/camera/color/image_raw/compressed":
            return _backwards(i, msg)
        return msg

    bag = write_ros2_bag(tmp_path / "bad.mcap", make_log(), drop=("/tubenerf/expert_step",), edit=edit,
                         links=tf_chain(np.eye(4))[1:])
    scan = scan_flight(bag, read_container(bag), DemoReadConfig(), Ros2Mapping())  # the reader's and accept's problems
    topics = sorted(p.topic for p in scan.problems)
    assert topics == ["/camera/color/camera_info", "/camera/color/image_raw/compressed", "/tf_static", "/tubenerf/expert_step"]
    with pytest.raises(DemoLogError, match="3 more problems: tubenerf-flow inspect"):
        read_demo_mcap(bag)


def test_unmapped_topic_names_say_which_parameter_maps_them(tmp_path):
    bag = write_ros2_bag(tmp_path / "raw.mcap", make_log(), image="raw")
    with pytest.raises(DemoLogError) as e:
        read_demo_mcap(bag)
    assert "-s demo.ros_image_topic=TOPIC" in e.value.fix
    assert read_demo_mcap(bag, ros2_mapping=RAW).n_images == 20


def test_an_expert_step_of_another_definition_is_a_problem_not_a_crash(tmp_path, monkeypatch):
    from . import rosbag

    old = rosbag.MSGS["tubenerf_msgs/ExpertStep"].replace("float64 solve_ms", "")
    monkeypatch.setitem(rosbag.MSGS, "tubenerf_msgs/ExpertStep", old)
    bag = write_ros2_bag(tmp_path / "old.mcap", make_log())
    with pytest.raises(DemoLogError) as e:
        read_demo_mcap(bag)
    assert e.value.topic == "/tubenerf/expert_step" and "solve_ms" in e.value.problem


def test_the_shipped_ros2_package_declares_the_message_it_builds():
    pkg = Path(__file__).resolve().parents[2] / "tubenerf_flow" / "ros2" / "tubenerf_msgs"
    assert "<name>tubenerf_msgs</name>" in (pkg / "package.xml").read_text()
    assert '"msg/ExpertStep.msg"' in (pkg / "CMakeLists.txt").read_text()
    fields = [line.split()[1] for line in (pkg / "msg" / "ExpertStep.msg").read_text().splitlines()
              if line.strip() and not line.startswith("#")]
    from tubenerf_flow.logs.foxglove import EXPERT_STEP_SCHEMA

    assert set(fields) - {"header"} == set(EXPERT_STEP_SCHEMA["properties"]) - {"timestamp"}


def test_ground_truth_is_optional_unless_required(tmp_path):
    bag = write_ros2_bag(tmp_path / "real.mcap", make_log(ground_truth=False))
    assert read_demo_mcap(bag).gt_t_s is None
    with pytest.raises(DemoLogError) as e:
        read_demo_mcap(bag, DemoReadConfig(require_ground_truth=True))
    assert e.value.topic == "/ground_truth/odom" and e.value.problem == "is missing"


def test_the_demo_stage_parameters_are_the_ros2_mapping():
    """The ``demo.ros_*`` parameters are ``Ros2Mapping``'s fields (one name, one default), and the mapping
    the stage passes its readers carries what was set."""
    from stages.demo import Params, ros2_mapping

    assert isinstance(Params(), Ros2Mapping) and ros2_mapping(Params()) == Ros2Mapping()
    assert ros2_mapping(Params(ros_body_frame="base")).ros_body_frame == "base"


def test_a_ground_truth_topic_named_but_not_in_the_bag_is_refused_naming_the_key_and_the_topics(tmp_path):
    bag = write_ros2_bag(tmp_path / "gt.mcap", make_log())  # ground truth on /ground_truth/odom
    with pytest.raises(DemoLogError) as e:
        read_demo_mcap(bag, ros2_mapping=Ros2Mapping(ros_ground_truth_topic="/vicon/typo"))
    assert e.value.topic == "/vicon/typo" and e.value.problem == "is missing"
    assert "-s demo.ros_ground_truth_topic=TOPIC, or set it empty for none" in e.value.fix
    assert "the bag has nav_msgs/msg/Odometry on /ground_truth/odom, /odom" in e.value.fix
    # the default topic simply absent, or the topic set empty: no ground truth, no problem
    real = write_ros2_bag(tmp_path / "real.mcap", make_log(ground_truth=False))
    assert read_demo_mcap(real).gt_t_s is None
    assert read_demo_mcap(bag, ros2_mapping=Ros2Mapping(ros_ground_truth_topic="")).gt_t_s is None
    assert read_demo_mcap(bag).gt_t_s is not None


def test_a_missing_topic_says_where_the_bag_has_that_type(tmp_path):
    bag = write_ros2_bag(tmp_path / "raw.mcap", make_log(), image="raw", drop=("/tubenerf/expert_step",))
    scan = scan_ros2(read_container(bag), DemoReadConfig(), Ros2Mapping())
    fixes = {p.topic: p.fix for p in scan.problems}
    assert fixes["/camera/color/image_raw/compressed"].endswith("; the bag has sensor_msgs/msg/Image on /camera/color/image_raw")
    assert fixes["/tubenerf/expert_step"].endswith("; the bag has no tubenerf_msgs/msg/ExpertStep topic")


def test_the_refusal_names_the_inspect_command_with_the_same_settings(tmp_path):
    bag = write_ros2_bag(tmp_path / "my flight.mcap", make_log(), image="raw", drop=("/tubenerf/expert_step",),
                         edit=_edit("/camera/color/camera_info", lambda i, m: {**m, "distortion_model": "fisheye"}))
    config = DemoReadConfig(inspect_args=" -s demo.ros_image_topic=/camera/color/image_raw")
    with pytest.raises(DemoLogError) as e:
        read_demo_mcap(bag, config, ros2_mapping=RAW)
    assert e.value.fix.endswith(f"(1 more problem: tubenerf-flow inspect '{bag}' -s demo.ros_image_topic=/camera/color/image_raw "
                                "lists them all)")


def test_a_ros2_bag_without_chunk_crcs_names_rosbag2s_writer_options_and_with_data_crcs_is_covered(tmp_path):
    """rosbag2's MCAP plugin writes chunks with CRC 0 and no data-section CRC unless its storage config
    says ``noChunkCRC: false`` / ``enableDataCRC: true``; the note names those, not a Python Writer argument."""
    bag = write_ros2_bag(tmp_path / "plain.mcap", make_log(), crcs=False)
    cov = read_container(bag).crc
    assert cov.ros2 and cov.chunks_without_crc == cov.chunks > 0 and not cov.data_section_crc
    note = cov.note(bag)
    assert "chunks (written with CRC 0)" in note and "enable_data_crcs" not in note
    assert "ros2 bag record -s mcap --storage-config-file FILE.yaml" in note
    assert "'noChunkCRC: false' and 'enableDataCRC: true'" in note
    covered = write_ros2_bag(tmp_path / "crc.mcap", make_log(), crcs=False, data_crcs=True)
    assert read_container(covered).crc.unprotected() == [] and read_demo_mcap(covered).n_images == 20
    data = covered.read_bytes()
    assert data.count(b"contract_version") == 1
    covered.write_bytes(data.replace(b"contract_version", b"contract_versioN"))  # a metadata key, outside every chunk
    with pytest.raises(DemoLogError, match="crc validation failed in DataEnd"):
        read_demo_mcap(covered)
