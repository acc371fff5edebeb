"""MCAP recordings of runs: ROS 2 messages in CDR with their schemas (profile ``ros2``).

:class:`McapLog` writes the messages of :class:`~tdcr_planner.recording.run_messages.RunMessages` with
the ``mcap`` library (zstd-compressed chunks, indexed), so that ``ros2 bag``, ``rosbags``, the
``mcap`` ROS 2 reader and Foxglove open the file. :func:`export_run_log` converts a CSV run log
(its ``.meta.json`` gives robot, scene and period); :func:`read_mcap` reads a recording back,
refusing a truncated or damaged one with one line.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory

from ..errors import ConfigError, InputError
from ..io.runlog import meta_path, read_meta, read_run_log
from ..io.toml import as_table
from ..model.robot import Robot
from ..world.scene import Scene
from .ros_messages import definition, encoder
from .run_messages import CHANNELS, Message, RunMessages

__all__ = ["McapLog", "export_run_log", "read_mcap", "write_rows"]


class McapLog:
    """An MCAP file of the channels :data:`~.run_messages.CHANNELS`; use as a context manager.

    Parameters
    ----------
    path : str or Path
    overwrite : bool
        Replace an existing file (else InputError, before anything is written).
    """

    def __init__(self, path: str | Path, overwrite: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise InputError(f"{self.path} already exists: give another MCAP file, or --overwrite to "
                             "replace it")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self._writer = Writer(self._fh, compression=CompressionType.ZSTD)
        self._writer.start(profile=Profile.ROS2, library="tdcr-planner")
        schemas = {name: self._writer.register_schema(name, SchemaEncoding.ROS2, definition(name).encode())
                   for name in set(CHANNELS.values())}
        self._channels = {topic: self._writer.register_channel(topic, MessageEncoding.CDR, schemas[name])
                          for topic, name in CHANNELS.items()}
        self.messages = 0

    def write(self, messages: Iterable[Message]) -> None:
        """Encode and append ``messages`` (topics of CHANNELS)."""
        for m in messages:
            self.write_encoded(m.topic, m.log_time_ns, encoder(CHANNELS[m.topic])(m.fields))

    def write_encoded(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Append one message of ``topic`` already encoded (CDR)."""
        self._writer.add_message(self._channels[topic], log_time=log_time_ns, data=data,
                                 publish_time=log_time_ns, sequence=self.messages)
        self.messages += 1

    def close(self) -> None:
        """Write the summary and close (idempotent)."""
        if not self._fh.closed:
            self._writer.finish()
            self._fh.close()

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def export_run_log(log_path: str | Path, out: str | Path, overwrite: bool = False) -> int:
    """Convert the CSV run log ``log_path`` (with its ``.meta.json``) to the MCAP file ``out``.

    Returns the number of cycles written. ConfigError naming the file when the log or its meta is
    invalid.
    """
    log_path = Path(log_path)
    columns = read_run_log(log_path)
    meta = read_meta(meta_path(log_path))
    where = meta_path(log_path)
    robot = Robot.from_dict(as_table(meta["robot"], f"{where} robot"), f"{where} robot")
    scene = Scene.from_dict(as_table(meta["scene"], f"{where} scene"), f"{where} scene")
    period = meta.get("period_s")
    if not isinstance(period, int | float) or not period > 0:
        raise ConfigError(f"{meta_path(log_path)}: period_s must be a positive number, got {period!r}")
    n = len(columns["t"])
    write_rows(out, robot, scene, float(period), ({c: v[i] for c, v in columns.items()} for i in range(n)),
               overwrite)
    return n


def write_rows(out: str | Path, robot: Robot, scene: Scene, period: float,
               rows: Iterable[Mapping[str, object]], overwrite: bool = False) -> None:
    """Write the messages of run-log ``rows`` (column -> value; absent columns are missing values)
    of a run of ``robot`` in ``scene`` at ``period`` s to the MCAP file ``out``."""
    builder = RunMessages(robot, scene, period)
    with McapLog(out, overwrite=overwrite) as mcap:
        for row in rows:
            mcap.write(builder.messages(row))


def read_mcap(path: str | Path) -> list[tuple[str, int, Any]]:
    """The messages of an MCAP recording, decoded: ``(topic, log_time_ns, message)``.

    ConfigError in one line naming the file when it is not a complete MCAP file (cut off, damaged,
    or a schema the ROS 2 decoder cannot read).
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            if reader.get_summary() is None:
                raise McapError("it has no summary (the writer did not finish)")
            decoded = [(ch.topic, msg.log_time, m) for _, ch, msg, m in reader.iter_decoded_messages()]
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    # A cut-off file fails in the reader as any of these (OSError: a seek before the file's start).
    except (McapError, struct.error, EOFError, ValueError, KeyError, OSError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"{path}: not a complete MCAP file, cut off or damaged ({reason})") from None
    return decoded

