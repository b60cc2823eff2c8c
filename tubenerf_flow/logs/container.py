"""The CRC-checked container: every record of one MCAP file after one linear pass, and the profile
(Foxglove JSON or ROS 2) that decides which reader reads it, decided here only.

Every byte the file protects with a CRC is checked; what no CRC protects is reported
(:class:`CrcCoverage`). Why not ``mcap.reader.make_reader(f, validate_crcs=True)``: on a seekable
file that gives a ``SeekingReader``, which (mcap 1.6) checks chunk CRCs only, never the data-section
or summary CRC, and whose fallback for files without a chunk index reads with CRCs off. Here one
linear pass of ``mcap.stream_reader.StreamReader(validate_crcs=True)`` checks the chunk CRCs and the
data-section CRC, and :func:`_check_summary_crc` checks the summary CRC. A file that cannot be read
ends in one :class:`DemoLogError` naming the file and the fix.
"""

from __future__ import annotations

import os
import stat
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import zstandard
from mcap.exceptions import EndOfFile, McapError, UnsupportedCompressionError
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema, Statistics
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from tubenerf_flow.logs.contract import CDR_ENCODING, FIX_CORRUPT, FOXGLOVE, ROS2, ROS2_SCHEMA_ENCODING, DemoLogError

MCAP_MAGIC = b"\x89MCAP0\r\n"
_MAGIC_LEN = 8
_FOOTER_RECORD_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc


@dataclass(frozen=True)
class CrcCoverage:
    """Which CRCs one MCAP file carries (all were checked where present)."""

    chunks: int = 0
    """Chunk records in the data section."""
    chunks_without_crc: int = 0
    """Of those, chunks written with CRC 0 (not protected)."""
    messages_outside_chunks: int = 0
    """Messages written outside any chunk: only the data-section CRC protects them."""
    data_section_crc: bool = False
    """The DataEnd record carries a data-section CRC (covers the header, schemas, channels,
    metadata and every record of the data section)."""
    summary_crc: bool | None = None
    """The footer carries a summary CRC; None: the file has no summary section."""
    ros2: bool = False
    """The file is a ROS 2 recording (rosbag2): the note names rosbag2's writer options."""

    def unprotected(self) -> list[str]:
        """What the importer reads that no CRC protects, in words ([] if everything is)."""
        if self.data_section_crc:
            return []
        out = ["the header, schemas, channels and metadata records (no data-section CRC)"]
        if self.messages_outside_chunks:
            out.append(f"{self.messages_outside_chunks} messages written outside chunks")
        if self.chunks_without_crc:
            out.append(f"{self.chunks_without_crc} of {self.chunks} chunks (written with CRC 0)")
        return out

    def note(self, path: str | os.PathLike) -> str | None:
        """One line for a log where something is unprotected, else None."""
        parts = self.unprotected()
        if not parts:
            return None
        return f"{path}: accepted without CRC protection of {'; '.join(parts)}: a changed byte there goes unnoticed; {self.fix()}"

    def fix(self) -> str:
        """How to record with every CRC on, for the writer that made this kind of file."""
        if self.ros2:  # rosbag2's MCAP plugin sets noChunkCRC and leaves enableDataCRC off by default
            return ("record with CRCs on: ros2 bag record -s mcap --storage-config-file FILE.yaml, the YAML holding "
                    "'noChunkCRC: false' and 'enableDataCRC: true' (mcap_ros2's Python Writer has no data-section CRC)")
        return "record with CRCs on (Python: mcap.writer.Writer(..., enable_data_crcs=True); chunk and summary CRCs are on by default)"


@dataclass
class Container:
    """Records of one MCAP file after a CRC-checked linear pass."""

    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: dict[int, list[Message]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics: Statistics | None = None
    footer: Footer | None = None
    end_offset: int = 0
    crc: CrcCoverage = field(default_factory=CrcCoverage)
    profile: str = FOXGLOVE
    """Which reader reads it: ``ROS2`` where any channel has cdr messages with a ros2msg schema, else ``FOXGLOVE``."""


_CORRUPT_ERRORS: tuple[type[BaseException], ...] = (
    McapError,  # EndOfFile, InvalidMagic, RecordLengthLimitExceeded, ...
    struct.error,  # a record cut short inside a fixed-size field
    UnicodeDecodeError,  # a string field that is not UTF-8
    zstandard.ZstdError,
    RuntimeError,  # lz4.frame: "LZ4F_decompress failed ..."
    MemoryError,  # a corrupt size field asking for an absurd buffer
    OverflowError,
)


def crc_coverage(path: str | os.PathLike) -> CrcCoverage:
    """Which CRCs ``path`` carries, after checking all of them (DemoLogError if one fails or the
    file is unreadable). For tools that describe a file (``inspect``) without importing it."""
    return read_container(path).crc


def _describe(e: BaseException) -> str:
    """``Type: message``; mcap's EndOfFile has no message, so say what it means."""
    text = str(e).strip()
    if not text:
        text = "the file ends inside a record" if isinstance(e, EndOfFile) else "no detail"
    return f"{type(e).__name__}: {text}"


def read_container(path: str | os.PathLike) -> Container:
    """Every record of ``path``, all its CRCs checked; DemoLogError if it is not a readable MCAP file."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
        if not stat.S_ISREG(mode):  # a folder, a FIFO (opening one would block), a device
            what = "a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "not a regular file"
            raise DemoLogError(path, None, f"cannot be opened ({what}, not a file)", "pass the path of an .mcap file")
        f = open(path, "rb")
    except FileNotFoundError:
        raise DemoLogError(path, None, "no such file", "pass the path of an existing .mcap (-s demo.source=PATH.mcap)") from None
    except OSError as e:
        raise DemoLogError(path, None, f"cannot be opened ({e.strerror or e})", "check the path and its permissions") from e
    with f:
        head = f.read(len(MCAP_MAGIC))
        if not MCAP_MAGIC.startswith(head) or not head:  # empty, a README, a ROS 1 bag: not an MCAP at all
            what = "is empty (0 bytes)" if not head else f"is not an MCAP file (it starts with {head!r}, not {MCAP_MAGIC!r})"
            raise DemoLogError(path, None, what, "pass an MCAP recording of the flight (ros2 bag record -s mcap, or "
                                                 "the contract's Foxglove JSON writer)")
        f.seek(0)
        try:
            c = _scan_records(f)
            _check_summary_crc(f, c)
        except CRCValidationError as e:
            raise DemoLogError(path, None, f"corrupt MCAP ({e})", FIX_CORRUPT) from e
        except UnsupportedCompressionError as e:
            raise DemoLogError(path, None, f"cannot decompress ({e})",
                               "install the mcap package's own dependencies: pip install lz4 zstandard") from e
        except _CORRUPT_ERRORS as e:
            raise DemoLogError(path, None, f"truncated or corrupt MCAP ({_describe(e)})", FIX_CORRUPT) from e
    if c.statistics is not None:
        n_read = sum(len(v) for v in c.messages.values())
        if c.statistics.message_count != n_read:
            raise DemoLogError(path, None, f"corrupt MCAP (its statistics count {c.statistics.message_count} messages, "
                                           f"the data section holds {n_read})", FIX_CORRUPT)
    return c


def _scan_records(f: IO[bytes]) -> Container:
    """One pass over every record; chunk and data-section CRCs are checked, and counted, here."""
    size = os.fstat(f.fileno()).st_size
    c = Container()
    cov = {"chunks": 0, "chunks_without_crc": 0, "messages_outside_chunks": 0}
    data_crc, in_data = False, True
    for record in StreamReader(f, validate_crcs=True, emit_chunks=True, record_size_limit=size).records:
        if isinstance(record, Chunk):
            cov["chunks"] += 1
            cov["chunks_without_crc"] += record.uncompressed_crc == 0
            for inner in breakup_chunk(record, validate_crc=True):
                _take(c, inner, in_data)
            continue
        if isinstance(record, DataEnd):
            in_data, data_crc = False, record.data_section_crc != 0
        elif isinstance(record, Message):
            cov["messages_outside_chunks"] += 1
        _take(c, record, in_data)
    if in_data:  # the spec requires DataEnd; without it the data-section CRC was never checked
        raise McapError("no DataEnd record before the footer")
    c.end_offset = f.tell()
    has_summary = c.footer is not None and c.footer.summary_start != 0
    c.profile = profile_of(c.channels, c.schemas)
    c.crc = CrcCoverage(**cov, data_section_crc=data_crc,
                        summary_crc=(c.footer.summary_crc != 0) if has_summary else None, ros2=c.profile == ROS2)
    return c


def _take(c: Container, record: Any, in_data: bool) -> None:
    if isinstance(record, Header):
        c.library = record.library
    elif isinstance(record, Schema) and in_data:
        c.schemas[record.id] = record
    elif isinstance(record, Channel) and in_data:
        c.channels[record.id] = record
    elif isinstance(record, Message):
        if record.channel_id not in c.channels:
            raise McapError(f"message on channel id {record.channel_id}, which no channel record declares")
        c.messages.setdefault(record.channel_id, []).append(record)
    elif isinstance(record, Metadata):
        c.metadata[record.name] = record.metadata
    elif isinstance(record, Statistics):
        c.statistics = record
    elif isinstance(record, Footer):
        c.footer = record


def _check_summary_crc(f: IO[bytes], c: Container) -> None:
    """The footer's CRC covers the summary section and the footer up to the CRC field."""
    footer = c.footer
    if footer is None or footer.summary_crc == 0:
        return
    footer_start = c.end_offset - _MAGIC_LEN - _FOOTER_RECORD_LEN
    start = footer.summary_start or footer_start
    end = c.end_offset - _MAGIC_LEN - 4
    if not 0 < start <= footer_start:
        raise McapError(f"footer points the summary at offset {start}, outside the file")
    f.seek(start)
    crc, left = 0, end - start
    while left > 0:
        block = f.read(min(left, 1 << 20))
        if not block:
            raise McapError("file ends inside the summary section")
        crc, left = zlib.crc32(block, crc), left - len(block)
    if crc != footer.summary_crc:
        raise CRCValidationError(expected=footer.summary_crc, actual=crc, record=footer)


def profile_of(channels: dict[int, Channel], schemas: dict[int, Schema]) -> str:
    """``ROS2`` when the file is a ROS 2 recording (any channel in cdr with a ros2msg schema), else ``FOXGLOVE``
    (whose reader then names, topic by topic, what is not Foxglove JSON)."""
    for ch in channels.values():
        schema = schemas.get(ch.schema_id)
        if ch.message_encoding == CDR_ENCODING and schema is not None and schema.encoding == ROS2_SCHEMA_ENCODING:
            return ROS2
    return FOXGLOVE
