"""The pre-shared key of an authenticated robot link (protocol version 2): key files.

A key file holds the key as hexadecimal text (surrounding whitespace ignored), at
least :data:`~tdcr_planner.link.protocol.KEY_MIN_BYTES` bytes (32 hex digits);
make one with ``python -c "import secrets; print(secrets.token_hex(32))" > robot.key``
and give the same file to the controller (``run --link ... --key-file``) and the
robot (``sim-server --key-file``).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError
from ..io.files import read_input
from .protocol import KEY_MIN_BYTES

__all__ = ["read_key_file", "KEY_MAX_BYTES"]

#: Longest key accepted, bytes (HMAC-SHA256 hashes longer keys down to 32 bytes anyway).
KEY_MAX_BYTES = 64


def read_key_file(path: str | Path) -> bytes:
    """The key (16 to 64 bytes) in the hex key file ``path``; ConfigError naming the file otherwise."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        raise ConfigError(f"{path}: key file not found")
    raw = read_input(path)  # a regular file: /dev/zero or a FIFO is refused
    if len(raw) > 4 * KEY_MAX_BYTES:  # before decoding: a wrong file may be huge or binary
        raise ConfigError(f"{path}: not a key file (more than {4 * KEY_MAX_BYTES} bytes)")
    text = raw.decode("ascii", errors="replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ConfigError(f"{path}: the key must be hexadecimal text (e.g. from "
                          "`python -c \"import secrets; print(secrets.token_hex(32))\"`)") from None
    if not KEY_MIN_BYTES <= len(key) <= KEY_MAX_BYTES:
        raise ConfigError(f"{path}: the key must be {KEY_MIN_BYTES} to {KEY_MAX_BYTES} bytes "
                          f"({2 * KEY_MIN_BYTES} to {2 * KEY_MAX_BYTES} hex digits), got {len(key)} bytes")
    return key
