"""The per-cycle run log: a CSV file written one flushed row per control cycle.

Format: a header row, then one row per cycle (the header is the format: the
columns ``t, q11, q12, q21, q22, z_T, tip_x .. dir_z`` are the run-log
contract that ``tdcr-planner estimate`` reads, see README). Empty fields are
missing values (e.g. the measured tip in a cycle without a tracker sample).
Every row is flushed to the operating system as soon as it is written, so a
run that is killed keeps every completed cycle; :func:`read_run_log` ignores a
last line cut off mid-write.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ..errors import ConfigError

__all__ = ["RunLog", "read_run_log", "ACTUATION_COLUMNS"]

#: Names of the actuation (encoder) columns, in q_A order: the contract ``estimate`` reads.
ACTUATION_COLUMNS = ("q11", "q12", "q21", "q22", "z_T")

#: Columns holding text; every other column is numeric.
TEXT_COLUMNS = ("status", "message", "ukf_status")


def _field(value) -> str:
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    if isinstance(value, bool | np.bool_):
        return "1" if value else "0"
    if isinstance(value, int | np.integer):
        return str(int(value))
    value = float(value)
    return "" if math.isnan(value) else repr(round(value, 6)) if math.isfinite(value) else str(value)


class RunLog:
    """Writes the log; use as a context manager.

    Parameters
    ----------
    path : str or Path
    columns : sequence of str
        Header; every :meth:`write` gives a value (or None) for each.
    """

    def __init__(self, path: str | Path, columns):
        self.path = Path(path)
        self.columns = list(columns)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "w", newline="")  # noqa: SIM115 - closed by close()
        self._writer = csv.writer(self._fh)
        self._writer.writerow(self.columns)
        self._fh.flush()
        self.rows = 0

    def write(self, row: dict) -> None:
        """Append one row (missing keys are empty) and flush it."""
        self._writer.writerow([_field(row.get(c)) for c in self.columns])
        self._fh.flush()
        self.rows += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def read_run_log(path: str | Path) -> dict[str, np.ndarray]:
    """Read a run log into column arrays (float, NaN for empty; text columns as str arrays).

    A last row with the wrong number of fields (a run killed mid-write) is dropped;
    any other malformed content raises ConfigError naming the line.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    rows = list(csv.reader(lines))
    if not rows:
        raise ConfigError(f"{path}: missing header row")
    header, body = rows[0], rows[1:]
    if "t" not in header:
        raise ConfigError(f"{path}: not a run log (the header row has no 't' column)")
    if body and len(body[-1]) != len(header):
        body = body[:-1]
    out: dict[str, list] = {c: [] for c in header}
    for i, r in enumerate(body):
        if len(r) != len(header):
            raise ConfigError(f"{path}: line {i + 2} has {len(r)} fields, the header has {len(header)}")
        for c, v in zip(header, r, strict=True):
            if c in TEXT_COLUMNS:
                out[c].append(v)
            else:
                try:
                    out[c].append(float(v) if v else math.nan)
                except ValueError:
                    raise ConfigError(f"{path}: line {i + 2} column {c!r}: {v!r} is not a number") from None
    return {c: np.array(v, dtype=str if c in TEXT_COLUMNS else float) for c, v in out.items()}
