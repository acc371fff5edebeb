"""The JSON layer (tdcr_planner.io.files): numpy values, non-finite numbers, atomic writes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import run_cli


def test_numpy_inf_and_nan_become_json_null(tmp_path, capsys):
    """JSON has no inf/NaN: numpy scalars too must become null (the ik command printed
    ``Infinity`` for the residual of a target 1e300 mm away: not JSON other tools can read)."""
    from tdcr_planner.io.files import to_jsonable, write_json

    assert to_jsonable({"a": np.float64("inf"), "b": np.float32("nan"), "c": np.float64(2.5)}) == \
        {"a": None, "b": None, "c": 2.5}
    path = write_json(tmp_path / "x.json", {"m": np.float64("-inf")})
    assert json.loads(path.read_text()) == {"m": None}
    code, out, err = run_cli(capsys, "ik", "--tip", "0,0,1e5")  # unreachable, yet within range
    assert code == 3 and err == ""
    assert json.loads(out, parse_constant=lambda c: pytest.fail(f"not JSON: {c}"))["success"] is False
