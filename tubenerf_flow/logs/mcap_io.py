"""Read a demonstration MCAP as a :class:`DemoLog`, strictly, whichever profile it follows.

Reading is four steps, each in its own module: the CRC-checked container, which also decides the
profile (``container``); the reader of that profile (:data:`READERS`, the one dispatch table, which
``inspect`` uses too); the checks of the scan across its topics (``accept.check_scan``); and the
checks of the DemoLog built from it (``accept.accept_demo_log``). Every way a file can be wrong
ends in one :class:`DemoLogError` that names the file, the topic and the fix. ``writer`` writes
the file.
"""

from __future__ import annotations

import os
import shlex
from pathlib import Path
from typing import Callable

from tubenerf_flow.logs import read_json, read_ros2
from tubenerf_flow.logs.accept import ImportReport, Scan, accept_demo_log, check_scan, log_of
from tubenerf_flow.logs.container import Container, read_container
from tubenerf_flow.logs.contract import (BUILTIN_WRITER, FOXGLOVE, ROS2, DemoLogError, DemoReadConfig, Ros2Mapping,
                                         read_metadata)
from tubenerf_flow.logs.demo_log import DemoLog

READERS: dict[str, Callable[[Container, DemoReadConfig, Ros2Mapping | None], Scan]] = {
    FOXGLOVE: read_json.scan, ROS2: read_ros2.scan}
"""Profile (``Container.profile``) -> the reader that decodes it into a Scan: the one dispatch point."""


def scan_flight(path: str | os.PathLike, c: Container, config: DemoReadConfig = DemoReadConfig(),
                mapping: Ros2Mapping | None = None) -> Scan:
    """A container read by its profile's reader (a ROS 2 one with ``mapping``), then judged across its
    topics and its metadata record read: every problem in ``Scan.problems``."""
    path = Path(path)
    scan = READERS[c.profile](c, config, mapping)
    check_scan(scan, config)
    try:
        scan.meta = read_metadata(path, c.metadata)
    except DemoLogError as e:
        scan.add(None, e.problem, e.fix)
    scan.writer = c.library
    return scan


def read_demo_mcap(path: str | os.PathLike, config: DemoReadConfig = DemoReadConfig(),
                   ros2_mapping: Ros2Mapping | None = None) -> DemoLog:
    """Import a demonstration MCAP following the contract (``CONTRACT.md``) as a :class:`DemoLog`; a ROS 2
    recording (rosbag2) is read with ``ros2_mapping``. Raises DemoLogError, and nothing else, for any file
    that is unreadable, corrupt or off contract."""
    return read_demo_import(path, config, ros2_mapping)[0]


def read_demo_import(path: str | os.PathLike, config: DemoReadConfig = DemoReadConfig(),
                     ros2_mapping: Ros2Mapping | None = None) -> tuple[DemoLog, ImportReport]:
    """:func:`read_demo_mcap`, with the :class:`ImportReport` (CRC coverage, dropped images) for the log.

    The first problem is raised, saying how many more ``tubenerf-flow inspect`` lists.
    """
    path = Path(path)
    c = read_container(path)
    scan = scan_flight(path, c, config, ros2_mapping)
    if scan.problems:
        first, more = scan.problems[0], len(scan.problems) - 1
        inspect = f"tubenerf-flow inspect {shlex.quote(str(path))}{config.inspect_args}"  # the same settings: the same problems
        extra = f" ({more} more problem{'s' * (more > 1)}: {inspect} lists them all)" if more else ""
        raise DemoLogError(path, first.topic, first.problem, first.fix + extra)
    return accept_demo_log(path, log_of(scan), config, c.crc, scan.topics)


def builtin_world(log: DemoLog) -> dict | None:
    """The built-in world's spec (``WorldSpec`` JSON) of a flight flown in it, else None.

    Only a file written by ``writer.write_demo_mcap`` (MCAP header ``library`` starting with
    :data:`BUILTIN_WRITER`) says so, in ``meta["world"]``; in anyone else's file ``meta`` is
    free-form and its "world" key means nothing here.
    """
    world = log.meta.get("world")
    if not log.writer.startswith(BUILTIN_WRITER + " ") or not isinstance(world, dict):
        return None
    return world
