"""The live view of a run: its channels served over the Foxglove WebSocket protocol (foxglove-sdk).

:class:`LiveServer` advertises the channels of :data:`~tdcr_planner.recording.run_messages.CHANNELS`
with their ROS 2 schemas (``ros2msg``, messages in CDR: the bytes an MCAP recording holds), so
the Foxglove app decodes them as it decodes a recording. The server runs on the SDK's own
threads; a viewer that connects, lags or disconnects is the SDK's business, never the caller's.
"""

from __future__ import annotations

import foxglove

from ..errors import InputError
from .ros_messages import definition
from .run_messages import CHANNELS

__all__ = ["LiveServer"]

class LiveServer:
    """A Foxglove WebSocket server of the run's channels, listening once constructed.

    Parameters
    ----------
    host : str
    port : int
        0: a free port (see :attr:`port`).

    Raises
    ------
    InputError
        The address cannot be bound (in use, not an address of this machine).
    """

    def __init__(self, host: str, port: int) -> None:
        # A context of its own: channels of this server reach no other sink of the process.
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="tdcr-planner", host=host, port=port,
                                                 context=self._context)
        except Exception as exc:  # the SDK raises its own RuntimeError subclasses for bind failures
            raise InputError(f"--live {host}:{port}: cannot serve there ({exc})") from None
        self._channels = {
            topic: foxglove.Channel(topic, message_encoding="cdr", context=self._context,
                                    schema=foxglove.Schema(name=name, encoding="ros2msg",
                                                           data=definition(name).encode()))
            for topic, name in CHANNELS.items()}

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Send one CDR-encoded message of ``topic`` to the viewers subscribed to it."""
        self._channels[topic].log(data, log_time=log_time_ns)

    def close(self) -> None:
        """Stop serving (idempotent): viewers are disconnected."""
        self._server.stop()
