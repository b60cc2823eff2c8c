"""ROS 2 bags through the command line: `run demo -s demo.source=BAG` (exit 2 naming the topic on a bad
bag; the same `demo` artifact as the Foxglove file of the same flight) and `inspect` (every problem
in one run, exit 0 or 2, `--json`)."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tubenerf_flow.logs.mcap_io import read_demo_mcap
from tubenerf_flow.logs.writer import write_demo_mcap

from .foreign import write_foreign
from .rosbag import tf_chain, write_ros2_bag
from .synthetic import make_log
from .test_ros2 import BAD_BAGS, _backwards

REPO = Path(__file__).resolve().parents[2]


def cli(store: Path, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO), TUBENERF_STORE=str(store))
    return subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", *args], capture_output=True, text=True,
                          timeout=600, cwd=REPO, env=env)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    store = tmp_path_factory.mktemp("store")
    r = cli(store, "run", "tube", "--profile", "tiny")
    assert r.returncode == 0, r.stderr[-2000:]
    return store


def _demo_digest(store: Path, source: Path) -> str:
    r = cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={source}")
    assert r.returncode == 0, r.stderr[-2000:]
    r = cli(store, "show", "demo", "--json", "--profile", "tiny", "-s", f"demo.source={source}")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)["output_digest"]


def test_a_foxglove_file_and_a_ros2_bag_of_one_flight_give_the_same_demo_artifact(store, tmp_path):
    log = make_log()
    foxglove = write_demo_mcap(tmp_path / "flight.mcap", log)
    one_link = write_ros2_bag(tmp_path / "flight_ros2.mcap", log, links=[("base_link", "camera_color_optical_frame", log.T_BC)])
    assert _demo_digest(store, foxglove) == _demo_digest(store, one_link)
    # With the camera three links below base_link, T_BC is the product of three matrices: equal to the
    # logged one only up to rounding (≤ 1e-15), so the artifact's bytes, and its digest, differ there alone.
    three = write_ros2_bag(tmp_path / "flight_tf3.mcap", log)
    a, b = read_demo_mcap(foxglove), read_demo_mcap(three)
    assert 0 < np.abs(a.T_BC - b.T_BC).max() < 1e-15 and np.array_equal(a.est_T_IB, b.est_T_IB)
    assert _demo_digest(store, three) != _demo_digest(store, foxglove)


@pytest.mark.parametrize("case", list(BAD_BAGS))
def test_run_demo_on_a_bad_bag_exits_2_naming_the_topic(store, tmp_path, case):
    kwargs, topic, words = BAD_BAGS[case]
    bag = write_ros2_bag(tmp_path / "bad.mcap", make_log(), **kwargs)
    r = cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={bag}")
    assert r.returncode == 2, r.stderr[-2000:]
    assert f"topic {topic}: " in r.stderr and words in r.stderr and "Traceback" not in r.stderr


def _broken_bag(path: Path) -> Path:
    def edit(topic, i, msg):
        if topic == "/camera/color/camera_info":
            return {**msg, "distortion_model": "fisheye"}
        if topic == "/camera/color/image_raw/compressed":
            return _backwards(i, msg)
        if topic == "/odom":
            return {**msg, "header": {**msg["header"], "frame_id": "map"}}
        return msg

    return write_ros2_bag(path, make_log(), drop=("/tubenerf/expert_step",), edit=edit, links=tf_chain(np.eye(4))[1:])


def test_inspect_lists_every_problem_of_a_broken_bag_in_one_run(store, tmp_path):
    bag = _broken_bag(tmp_path / "broken.mcap")
    r = cli(store, "inspect", str(bag))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "NOT usable (5 problems)" in r.stdout
    for topic, words in (("/camera/color/camera_info", "message 0: distortion_model 'fisheye' is not supported"),
                         ("/camera/color/image_raw/compressed", "header stamps do not strictly increase"),
                         ("/tf_static", "no TF chain from 'base_link'"), ("/tubenerf/expert_step", "is missing"),
                         ("/odom", "poses are in frame map, expected 'odom'")):
        assert f"topic {topic}: {words}" in r.stdout, r.stdout
    j = cli(store, "inspect", str(bag), "--json")
    report = json.loads(j.stdout)
    assert j.returncode == 2 and report["usable"] is False and len(report["problems"]) == 5
    assert all(p["fix"] for p in report["problems"])
    # the mapping comes from the demo stage's parameters: with the world frame named 'map', /odom is right
    # and the ground truth, still in 'odom', is the one in the wrong frame
    r = cli(store, "inspect", str(bag), "--json", "-s", "demo.ros_world_frame=map")
    topics = {p["topic"] for p in json.loads(r.stdout)["problems"]}
    assert "/odom" not in topics and "/ground_truth/odom" in topics and len(topics) == 5


def test_inspect_reports_a_good_bag_and_exits_0(store, tmp_path):
    bag = write_ros2_bag(tmp_path / "good.mcap", make_log(), image="raw")
    r = cli(store, "inspect", str(bag), "--json", "-s", "demo.ros_image_topic=/camera/color/image_raw")
    assert r.returncode == 0, r.stdout + r.stderr
    report = json.loads(r.stdout)
    assert report["format"] == "ros2" and report["usable"] and report["problems"] == []
    assert report["images"] == {"topic": "/camera/color/image_raw", "count": 20, "kind": "Image", "size": [64, 48],
                                "frame_id": "camera_color_optical_frame"}
    assert report["tf_chain"]["frames"] == ["base_link", "camera_link", "camera_color_frame", "camera_color_optical_frame"]
    assert report["calibration"]["model"] == "plumb_bob" and report["expert"]["count"] == 10
    topics = {t["topic"]: t for t in report["topics"]}
    assert topics["/camera/color/image_raw"]["rate_hz"] == pytest.approx(30.0, rel=0.01) and "/imu" in topics
    assert report["time_span_s"] == pytest.approx([1.0, 1.9], abs=1e-3)


def test_inspect_lists_every_problem_of_a_foxglove_file(store, tmp_path):
    log = make_log()
    bad = write_foreign(tmp_path / "bad.mcap", log, drop=("/expert/step",),
                        schemas={"/estimator/pose": ("foxglove.PoseStamped", "jsonschema")},
                        mutate=lambda topic, i, msg: {**msg, "width": 320} if topic == "/camera/calibration" else msg)
    r = cli(store, "inspect", str(bad))
    assert r.returncode == 2 and "foxglove-json, NOT usable (3 problems)" in r.stdout, r.stdout + r.stderr
    assert "topic /expert/step: is missing" in r.stdout and "topic /estimator/pose: has schema 'foxglove.PoseStamped'" in r.stdout
    assert "topic /camera/image: images are 64x48 but /camera/calibration says 320x48" in r.stdout
    good = write_demo_mcap(tmp_path / "good.mcap", log)
    r = cli(store, "inspect", str(good))
    assert r.returncode == 0 and "without CRC protection" not in r.stdout  # the built-in writer's CRCs cover it all
    plain = write_foreign(tmp_path / "plain.mcap", log)  # the mcap library's defaults: no data-section CRC
    r = cli(store, "inspect", str(plain))
    assert r.returncode == 0 and r.stdout.count("accepted without CRC protection") == 1, r.stdout


def test_inspect_of_a_missing_or_corrupt_file_exits_2(store, tmp_path):
    r = cli(store, "inspect", str(tmp_path / "nope.mcap"))
    assert r.returncode == 2 and "no such file" in r.stdout
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(write_ros2_bag(tmp_path / "whole.mcap", make_log()).read_bytes()[:5000])
    r = cli(store, "inspect", str(cut), "--json")
    assert r.returncode == 2 and "truncated or corrupt" in json.loads(r.stdout)["problems"][0]["problem"]


def test_the_inspect_command_a_refusal_prints_lists_the_same_problems(store, tmp_path):
    """Topics named by -s: the hint carries them, so inspect, run as printed, finds the run's problem (and
    not the default topics missing); inspect also judges with the run's limits (demo.min_images)."""
    bag = write_ros2_bag(tmp_path / "flight.mcap", make_log(), image="raw", drop=("/tubenerf/expert_step",),
                         edit=lambda topic, i, msg: {**msg, "distortion_model": "fisheye"} if "camera_info" in topic else msg)
    sel = ["-s", "demo.ros_image_topic=/camera/color/image_raw", "-s", "demo.min_images=21"]
    r = cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={bag}", *sel)
    assert r.returncode == 2 and "distortion_model 'fisheye'" in r.stderr, r.stderr[-2000:]
    printed = re.search(r"\(2 more[a-z ]*: (tubenerf-flow inspect .*) lists them all\)", r.stderr).group(1)
    assert printed == f"tubenerf-flow inspect {bag} -s demo.min_images=21 -s demo.ros_image_topic=/camera/color/image_raw"
    r = cli(store, *shlex.split(printed)[1:], "--json")
    assert r.returncode == 2, r.stderr
    problems = {p["topic"]: p["problem"] for p in json.loads(r.stdout)["problems"]}
    assert problems == {"/camera/color/camera_info": problems["/camera/color/camera_info"],
                        "/camera/color/image_raw": "has 20 images, fewer than the minimum 21",
                        "/tubenerf/expert_step": "is missing"}
    assert "fisheye" in problems["/camera/color/camera_info"]


def test_run_demo_refuses_a_ground_truth_topic_not_in_the_bag(store, tmp_path):
    bag = write_ros2_bag(tmp_path / "real.mcap", make_log(ground_truth=False))
    r = cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={bag}", "-s", "demo.ros_ground_truth_topic=/vicon/typo")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert "topic /vicon/typo: is missing" in r.stderr and "-s demo.ros_ground_truth_topic=TOPIC" in r.stderr
    assert "the bag has nav_msgs/msg/Odometry on /odom" in r.stderr


def _walkthrough() -> str:
    text = (REPO / "README.md").read_text()
    start = text.index("## Your own robot, step by step")
    return text[start:text.index("\n## ", start + 1)]


def test_the_readme_walkthrough_records_the_contracts_topics_and_its_commands_parse(tmp_path):
    """The README's "Your own robot, step by step": `ros2 bag record` names exactly the topics the
    demo stage reads by default, and each tubenerf-flow command is one this CLI and config accept."""
    from tubenerf_flow.cli import build_parser
    from tubenerf_flow.flow.config import Resolver, load_config
    from tubenerf_flow.flow.graph import discover
    from tubenerf_flow.logs.contract import TF_TOPICS, Ros2Mapping

    blocks = re.findall(r"```sh\n(.*?)```", _walkthrough(), re.S)
    lines = [line.split("#")[0].split("|")[0].strip() for b in blocks for line in b.replace("\\\n", " ").splitlines()]
    (record,) = [line for line in lines if line.startswith("ros2 bag record")]
    m = Ros2Mapping()
    wanted = {m.ros_image_topic, m.ros_camera_info_topic, m.ros_estimator_topic, m.ros_expert_topic, *TF_TOPICS}
    assert {w for w in record.split() if w.startswith("/")} == wanted
    assert "--storage-config-file mcap_crc.yaml" in record and "-s mcap" in record
    bag = write_ros2_bag(tmp_path / "flight_0.mcap", make_log())
    commands = [shlex.split(line.replace("FLIGHT", str(bag)))[1:] for line in lines if line.startswith("tubenerf-flow")]
    assert [c[:2] for c in commands] == [["inspect", str(bag)], ["run", "train"], ["run", "evaluate"], ["show", "train"]]
    resolver = Resolver(discover(REPO), load_config(REPO / "pipeline.toml"))
    for argv in commands:
        args = build_parser().parse_args(argv)
        demo = resolver.variants("quick", args.overrides)[0].params["demo"]
        assert demo.source == ("" if argv[0] == "inspect" else str(bag))  # the -s keys exist and take these values
