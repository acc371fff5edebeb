"""File helpers shared by every writer: atomic writes and JSON with numpy values."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import stat
import sys
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["check_output_path", "atomic_write_text", "atomic_write_bytes", "atomic_writer", "write_json",
           "read_json", "to_jsonable", "content_sha256", "read_input", "check_input",
           "TEXT_FILE_MAX", "MESH_FILE_MAX"]

#: Largest TOML or JSON input file, bytes (docs/RANGES.md).
TEXT_FILE_MAX = 16 << 20
#: Largest mesh file, bytes (docs/RANGES.md).
MESH_FILE_MAX = 256 << 20

_UMASK = os.umask(0)
os.umask(_UMASK)


def check_output_path(path: str | Path) -> Path:
    """``path`` as a Path if a file can be written there; IsADirectoryError / NotADirectoryError otherwise.

    Cheap enough to call before a long computation whose result goes there,
    so that a bad ``--out`` fails first instead of losing the result.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a folder; give a file name to write")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise NotADirectoryError(f"{path}: cannot be written, {parent} is a file, not a folder")
            break
    return path


@contextmanager
def atomic_writer(path: str | Path, mode: str = "wb", **open_options: Any) -> Iterator[IO]:
    """A file to write ``path`` through, in pieces: a temporary file renamed onto ``path`` at the end.

    A reader never sees a half-written file, and a failure (an exception in the ``with`` block)
    leaves any older file in place. ``mode`` is ``"wb"`` or ``"w"`` (then ``open_options`` such as
    ``encoding`` apply).
    """
    path = check_output_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; a written file gets the usual mode
        with os.fdopen(fd, mode, **open_options) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename (:func:`atomic_writer`)."""
    with atomic_writer(path) as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Atomically write UTF-8 text (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def to_jsonable(obj: object) -> object:
    """Convert numpy arrays and scalars (recursively) to plain Python for JSON."""
    if isinstance(obj, Mapping):  # dicts, and typed results that read as mappings (PlanMetrics)
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        obj = float(obj)  # then as a float: inf and NaN too become null
    if isinstance(obj, float) and not np.isfinite(obj):
        return None  # JSON has no NaN/inf; null is what other tools can read
    return obj


def content_sha256(obj: object) -> str:
    """SHA-256 (64 hex digits) of a JSON structure (numpy values converted), independent of key order."""
    text = json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def write_json(path: str | Path, obj: object, indent: int | None = 1) -> Path:
    """Atomically write ``obj`` as JSON (numpy values converted)."""
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=indent, allow_nan=False) + "\n")


def check_input(path: str | Path, limit: int = TEXT_FILE_MAX) -> Path:
    """``path`` if it is a regular file of at most ``limit`` bytes; ConfigError naming it otherwise.

    Checked before opening: a FIFO would block the reader forever and /dev/zero never ends."""
    from ..errors import ConfigError

    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except OSError as exc:
        why = "a symbolic link loop" if exc.errno == errno.ELOOP else exc.strerror or str(exc)
        raise ConfigError(f"{path}: cannot be read ({why})") from None
    if stat.S_ISDIR(info.st_mode):
        raise ConfigError(f"{path}: is a folder, not a file")
    if not stat.S_ISREG(info.st_mode):
        kind = "a FIFO" if stat.S_ISFIFO(info.st_mode) else "a device or socket"
        raise ConfigError(f"{path}: is {kind}, not a regular file")
    if info.st_size > limit:
        raise ConfigError(f"{path}: is {info.st_size} bytes, more than the {limit >> 20} MiB an input "
                          "file may have (docs/RANGES.md)")
    return path


def read_input(path: str | Path, limit: int = TEXT_FILE_MAX) -> bytes:
    """The bytes of the regular file ``path`` (:func:`check_input`), never more than ``limit``."""
    from ..errors import ConfigError

    path = check_input(path, limit)
    try:
        with path.open("rb") as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if len(data) > limit:  # it grew since the check
        raise ConfigError(f"{path}: more than the {limit >> 20} MiB an input file may have (docs/RANGES.md)")
    return data


def read_json(path: str | Path, what: str = "JSON") -> Any:
    """Parse a JSON file; a missing or unreadable file raises ConfigError naming it.

    ``what`` names the kind of file in the message ("plan file", "run description").
    """
    from ..errors import ConfigError

    path = Path(path)
    data = read_input(path)
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: not a readable {what}: {exc}") from None
    except ValueError:  # an integer longer than Python converts (int_max_str_digits)
        raise ConfigError(f"{path}: not a readable {what}: a number has more than "
                          f"{sys.get_int_max_str_digits()} digits") from None
    except RecursionError:
        raise ConfigError(f"{path}: not a readable {what}: arrays or objects nested too deeply") from None
