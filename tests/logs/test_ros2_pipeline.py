"""A ROS 2 bag of the tiny built-in flight through `colmap` and `align` (tiny profile, real COLMAP)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tubenerf_flow.logs.mcap_io import read_demo_mcap

from .rosbag import write_ros2_bag
from .test_ros2_cli import cli


def _show(store: Path, stage: str, *sel: str) -> dict:
    r = cli(store, "show", stage, "--json", "--profile", "tiny", *sel)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.slow
def test_a_ros2_bag_of_the_tiny_flight_runs_through_colmap_and_align(tiny_build, tmp_path):
    store = tiny_build.copy(tmp_path / "store")  # its demo: the flight a robot would have recorded
    log = read_demo_mcap(Path(_show(store, "demo")["output_path"]) / "demo.mcap")
    # raw rgb8 images, as a camera driver's image_raw, on a topic named by -s; the camera 3 links below base_link
    bag = write_ros2_bag(tmp_path / "flight.mcap", log, image="raw")
    sel = ("-s", f"demo.source={bag}", "-s", "demo.ros_image_topic=/camera/color/image_raw")
    r = cli(store, "run", "align", "--profile", "tiny", "--json", *sel)
    assert r.returncode == 0, r.stderr[-3000:]
    ran = {json.loads(line)["stage"] for line in r.stdout.splitlines() if '"ran"' in line}
    assert {"demo", "colmap", "align"} <= ran, ran
    d, c, a = (_show(store, s, *sel)["metrics"] for s in ("demo", "colmap", "align"))
    assert d["source"] == "mcap" and d["steps"] == 80 and d["images"] == log.n_images
    assert c["registered"] == c["frames"] == 24 and c["reproj_px"] < 1.0
    # a user's flight has no true camera: COLMAP's focal is compared with the bag's own calibration, under that name
    assert "focal_rel_error" not in c and c["focal_rel_calibration"] == 0.0  # tiny keeps the calibration (refine off)
    assert a["ate_gt_rmse_m"] < 0.15 and 0.05 < a["scale"] < 20
