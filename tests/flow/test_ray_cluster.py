"""A sweep's stage builds as Ray tasks on a cluster of three nodes on this machine
(``ray.cluster_utils.Cluster``): a head that builds nothing (the driver joins it) and two workers with
one ``build`` slot each, the resource every stage task asks for, so the two variants' stages that run
at once must run on different nodes. The digests are the local executor's, each stage reads its inputs
from its node's scratch folder (never from the store), and a worker killed mid-stage costs only a
rerun of that stage."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest
import ray  # noqa: F401 - installed by `make test` (requirements-dev.txt); a missing Ray is a failure
from ray.cluster_utils import Cluster
from toykit import TOY, Toy, listing, refused

from tubenerf_flow.flow.ray_cluster import SCRATCH
from tubenerf_flow.flow.ray_executor import _ray_tmp

SWEEP = ("run", "i", "--json", "-s", "e.n=1,2")


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    """The toy project, each stage task asking for a ``build`` slot (the local executor ignores it)."""
    root = tmp_path_factory.mktemp("ray") / "proj"
    shutil.copytree(TOY, root, ignore=shutil.ignore_patterns("__pycache__"))
    toml = root / "pipeline.toml"
    toml.write_text(toml.read_text().replace('kind = "serial"\n', 'kind = "serial"\nresources = { build = 1 }\n'))
    return root


@pytest.fixture(scope="module")
def local(project) -> list:
    toy = Toy(project, project.parent / "local")
    r = toy.cli(*SWEEP)
    assert r.rc == 0, r.stderr
    return stored(toy.store)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """(cluster, its two workers, the folder the nodes' scratch folders go to)."""
    scratch = tmp_path_factory.mktemp("nodes")
    mp = pytest.MonkeyPatch()
    mp.setenv("RAY_TMPDIR", os.path.dirname(_ray_tmp()))  # Ray's sockets want a short path
    mp.setenv("TMPDIR", str(scratch))  # the nodes' processes inherit it
    # a killed node is found dead after 3 refused health checks a second apart (Ray's default: 5, 3 s apart)
    mp.setenv("RAY_health_check_period_ms", "1000")
    mp.setenv("RAY_health_check_failure_threshold", "3")
    c = Cluster()
    try:
        try:
            c.add_node(num_cpus=0, include_dashboard=False)  # the head
            workers = [c.add_node(num_cpus=1, resources={"build": 1}) for _ in range(2)]
        except Exception as e:  # noqa: BLE001 - Ray's start-up, not the code under test
            pytest.fail(f"Ray could not start a node here ({e}); a node's agents must start within Ray's fixed "
                        f"15 s (ray-project/ray#65983): is the machine overloaded? (load {os.getloadavg()[0]:.1f})")
        yield c, workers, scratch
    finally:
        c.shutdown()
        mp.undo()


def stored(store: Path) -> list:
    """Every stored (stage, output digest), sorted: the two variants' and what they share."""
    return sorted((m["stage"], m["output_digest"]) for m in map(json.loads, map(Path.read_text, store.glob("manifests/*/*.json"))))


def builds(store: Path) -> list[tuple[str, str, str]]:
    """(stage, the Ray node it ran on, the folder its first input was read from), from the stage logs."""
    out = []
    for m in map(json.loads, map(Path.read_text, store.glob("manifests/*/*.json"))):
        head, params = Path(m["log_path"]).read_text().splitlines()[:2]
        assert head.startswith("ran on Ray node "), head
        inputs = params.partition("; inputs in ")[2]
        out.append((m["stage"], head.split()[4], inputs))
    return out


def test_a_sweep_builds_its_stages_on_the_cluster_with_the_local_digests(project, local, cluster):
    c, workers, scratch = cluster
    toy = Toy(project, project.parent / "on-ray")
    r = toy.cli(*SWEEP, "--ray-address", c.address, timeout=300)
    assert r.rc == 0, r.stderr[-3000:]
    assert len(r.events) == 14 and {e["status"] for e in r.events} == {"ran"}
    assert stored(toy.store) == local
    ran = builds(toy.store)
    assert {node for _, node, _ in ran} <= {w.node_id for w in workers}  # none on the head, beside the store
    assert len({node for stage, node, _ in ran if stage == "e"}) == 2  # the variants at once, one per node
    for stage, _, inputs in ran:  # a: no inputs; the others read theirs unpacked on the node
        assert stage == "a" or (str(scratch) in inputs and str(toy.store) not in inputs), (stage, inputs)
    assert toy.cli("verify").rc == 0
    assert not any((toy.store / "staging").iterdir()) and not list(scratch.glob(SCRATCH + "*"))

    r = toy.cli("run", "e", "-s", "e.fail=crash", "--ray-address", c.address, timeout=300)  # a stage's own error
    assert r.rc == 1 and "stage e failed: RuntimeError: toy bug" in r.stderr, r.stderr[-3000:]
    log = Path(r.stderr.split("log: ")[1].split()[0]).read_text()
    assert log.startswith("ran on Ray node ") and "RuntimeError: toy bug" in log  # its log came back too
    assert not any((toy.store / "staging").iterdir())


def test_a_worker_killed_mid_stage_costs_a_rerun_of_that_stage(project, local, cluster):
    """Kills a worker while it runs a variant's stage e (its scratch folder names the node): Ray runs
    the task again on the other worker, and the sweep ends as the local one did."""
    c, workers, scratch = cluster
    toy = Toy(project, project.parent / "killed")
    proc = toy.popen(*SWEEP, "-s", "e.sleep_s=4", "--ray-address", c.address)
    try:
        deadline = time.monotonic() + 240
        while not (running := list(scratch.glob(SCRATCH + "e-*"))):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1][-3000:]
            time.sleep(0.2)
        (victim,) = [w for w in workers if running[0].name.split("-")[3][:12] == w.node_id[:12]]
        c.remove_node(victim, allow_graceful=False)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-3000:]
    assert stored(toy.store) == local  # sleep_s changes the keys, not the bytes
    (survivor,) = [w.node_id for w in workers if w is not victim]
    assert {node for stage, node, _ in builds(toy.store) if stage in "efghi"} == {survivor}
    assert toy.cli("verify").rc == 0
    assert not any((toy.store / "staging").iterdir())
    assert not list(scratch.glob(SCRATCH + "*"))  # the dead task's, removed by the next task on this machine


def test_a_ray_address_or_resources_that_cannot_be_used_are_refused(toy):
    refused(toy.cli("run", "i", "--ray-address", ""), "--ray-address", "empty")
    refused(toy.cli("run", "i", "--executor", "local", "--ray-address", "127.0.0.1:6379"), "--executor local")
    refused(toy.cli("run", "i", "--ray-address", "127.0.0.1:1"), "127.0.0.1:1", "no cluster joined", "ray start --head")
    assert listing(toy.store) == ["absent"]  # refused before the store is made
    toml = toy.root / "pipeline.toml"
    toml.write_text(toml.read_text().replace('kind = "serial"\n', 'kind = "serial"\nresources = { build = -1 }\n'))
    refused(toy.cli("run", "i"), "pipeline.toml:", "[executor] resources", "numbers >= 0")
