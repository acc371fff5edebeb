"""Offline estimation in lanes (estimation.offline) against the serial filter, and the output's formatting."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from tdcr_planner import Robot
from tdcr_planner.estimation import csvlog
from tdcr_planner.estimation.offline import estimate_chunks
from tdcr_planner.estimation.ukf import ShapeEstimator

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "recorded_run.csv"
ROBOT = Robot.default()
S = csvlog.observation_arc_lengths(ROBOT, 6)


def _tiled(copies: int, drop: slice | None = None) -> bytes:
    """The example log repeated with advancing times; tip cells emptied on the data rows ``drop``."""
    header, *lines = EXAMPLE.read_text().splitlines()
    rows = []
    for k in range(copies):
        for i, line in enumerate(lines):
            cells = line.split(",")
            cells[0] = f"{(k * len(lines) + i) * 0.04:.4f}"
            rows.append(cells)
    for cells in rows[drop] if drop else []:
        cells[6:] = [""] * 6
    return ("\n".join([header] + [",".join(c) for c in rows]) + "\n").encode()


def _serial(data: bytes) -> tuple[np.ndarray, list[str], np.ndarray]:
    """psi, status and estimated points of the serial filter, one row at a time."""
    est = ShapeEstimator(ROBOT)
    xs, statuses, points = [], [], []
    for item in csvlog.iter_experiment_log(io.BytesIO(data), "log", ROBOT):
        est.step(item.z, item.encoders)
        xs.append(est.x.copy())
        statuses.append(est.last_update_status)
        points.append(est.backbone(S).ravel())
    return np.array(xs), statuses, np.array(points)


def _lanes(data: bytes, lane_rows: int, burn_in: int, chunk_rows: int):
    chunks = csvlog.iter_log_chunks(io.BytesIO(data), "log", ROBOT, rows=chunk_rows)
    blocks = list(estimate_chunks(ROBOT, chunks, S, lane_rows=lane_rows, burn_in=burn_in))
    numbers = np.concatenate([b.numbers for b in blocks])
    return (numbers[:, :4], [s for b in blocks for s in b.status], numbers[:, 4:4 + 3 * len(S)],
            sum(b.refiltered for b in blocks))


def test_lanes_equal_the_serial_filter():
    # 1200 rows in lanes of 60 with a burn-in of 20, over chunks of 500: 19 seams inside chunks
    # and two between them. Each lane's burn-in converged, so no row was filtered again.
    data = _tiled(12)
    x, status, points = _serial(data)
    x_l, status_l, points_l, refiltered = _lanes(data, 60, 20, 500)
    assert refiltered == 0
    assert status_l == status
    assert np.abs(x_l - x).max() < 1e-9
    assert np.abs(points_l - points).max() < 1e-6  # mm, the output's printed precision


def test_a_seam_that_did_not_converge_is_filtered_again():
    # The tracker lost for rows 45-110: the second lane's burn-in (rows 40-59) has almost no
    # measurement, so its state at the seam is not the serial filter's; its rows are filtered
    # again one at a time until the states agree.
    data = _tiled(3, drop=slice(45, 110))
    x, status, points = _serial(data)
    x_l, status_l, points_l, refiltered = _lanes(data, 60, 20, 1000)
    assert refiltered > 0
    assert status_l == status
    assert np.abs(x_l - x).max() < 1e-9
    assert np.abs(points_l - points).max() < 1e-6
    # without a burn-in no lane starts right: every seam is filtered again, and the result holds
    x_0, _, points_0, refiltered_0 = _lanes(data, 60, 0, 1000)
    assert refiltered_0 > refiltered
    assert np.abs(points_0 - points).max() < 1e-6


def test_one_lane_is_the_serial_filter_exactly():
    data = _tiled(1)
    x, status, points = _serial(data)
    x_l, status_l, points_l, refiltered = _lanes(data, 512, 32, 1000)
    assert refiltered == 0 and status_l == status
    np.testing.assert_array_equal(x_l, x)
    np.testing.assert_array_equal(points_l, points)


def test_chunks_read_the_same_rows_and_problems_as_one_chunk():
    data = _tiled(2).replace(b"\n0.2000,", b"\n0.2000,abc,", 1)  # one bad row
    whole = list(csvlog.iter_log_chunks(io.BytesIO(data), "log", ROBOT))
    small = list(csvlog.iter_log_chunks(io.BytesIO(data), "log", ROBOT, rows=7))
    assert len(whole) == 1 and len(small) == 29
    for field in ("line", "t", "encoders", "z"):
        np.testing.assert_array_equal(np.concatenate([getattr(c, field) for c in small]),
                                      getattr(whole[0], field))
    assert [str(p) for c in small for p in c.problems] == [str(p) for p in whole[0].problems]
    assert len(whole[0].problems) == 1


def test_read_experiment_log_gives_rows_and_problems_in_line_order(tmp_path):
    log = tmp_path / "log.csv"
    lines = EXAMPLE.read_text().splitlines()[:6]
    lines[2] = lines[2].replace(lines[2].split(",")[6], "x", 1)  # line 3: bad tip_x, still a row
    lines[4] = lines[4] + ",9"  # line 5: skipped
    log.write_text("\n".join(lines) + "\n")
    rows, problems = csvlog.read_experiment_log(log, ROBOT)
    assert [r.line for r in rows] == [2, 3, 4, 6]
    assert rows[1].z is None
    assert [(p.line, p.skipped) for p in problems] == [(3, False), (5, True)]


@pytest.mark.parametrize("seed", [0, 1])
def test_format_shape_rows_writes_what_python_formatting_writes(seed):
    rng = np.random.default_rng(seed)
    numbers = rng.normal(0.0, 300.0, (400, 40))
    numbers[::3, 5] = rng.normal(0.0, 1e-6, len(numbers[::3]))  # tiny, of both signs: "-0.000000"
    numbers[1, :8] = [-0.0, 0.0078125, 1e7, np.nan, -np.inf, 999999.9999995, 123456.5, 2.5e-6]
    numbers[2] = np.round(numbers[2], 7)  # many near the rounding ties
    numbers[3, :3] = [999999.999999, -999999.4, 1e-300]
    line = np.arange(2, 402)
    t = 1.7e9 + 0.04 * np.arange(400)
    status = ["ok", "missing"] * 200
    expected = "".join(",".join([str(a), repr(float(b)), c] + [f"{v:.6f}" for v in r]) + "\n"
                       for a, b, c, r in zip(line, t, status, numbers.tolist(), strict=True))
    assert csvlog.format_shape_rows(line, t, status, numbers) == expected
    assert csvlog.format_shape_rows(line[4:], t[4:], status[4:], numbers[4:]) == expected.split("\n", 4)[4]
    assert csvlog.format_shape_rows(line[:0], t[:0], [], numbers[:0]) == ""
