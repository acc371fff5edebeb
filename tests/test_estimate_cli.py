"""``tdcr-planner estimate`` and the experiment-log CSV reader and writer."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from tdcr_planner import Robot
from tdcr_planner.cli import main
from tdcr_planner.errors import ConfigError
from tdcr_planner.estimation.csvlog import (
    LOG_COLUMNS,
    POSE_COLUMNS,
    iter_log_chunks,
    read_experiment_log,
    shapes_header,
    write_experiment_log,
)
from tdcr_planner.sim.plant import FrictionPlant
from tdcr_planner.sim.sensors import SensorParams, Sensors

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "recorded_run.csv"
ROBOT = Robot.default()


def _read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_example_log_estimates_better_than_constant_curvature_at_the_tip(tmp_path, capsys):
    out = tmp_path / "shapes.csv"
    assert main(["estimate", "--log", str(EXAMPLE), "--out", str(out), "--points", "4"]) == 0
    rows = _read(out)
    assert list(rows[0]) == shapes_header(4)
    assert len(rows) == 100
    assert {r["status"] for r in rows} == {"ok", "missing"}
    # The last point is the tip: the estimate follows the measured tip, constant curvature does not.
    log = _read(EXAMPLE)
    errs_ukf, errs_cc = [], []
    for r, m in zip(rows[-20:], log[-20:], strict=True):
        if not m["tip_x"]:
            continue
        tip = np.array([float(m[k]) for k in ("tip_x", "tip_y", "tip_z")])
        errs_ukf.append(np.linalg.norm([float(r[f"p4_{a}"]) for a in "xyz"] - tip))
        errs_cc.append(np.linalg.norm([float(r[f"cc4_{a}"]) for a in "xyz"] - tip))
    assert np.mean(errs_ukf) < 1.5 < np.mean(errs_cc)
    assert "100 rows estimated, 0 skipped" in capsys.readouterr().err


def test_bad_rows_are_reported_with_line_numbers_and_the_run_continues(tmp_path, capsys):
    lines = EXAMPLE.read_text().splitlines()[:11]
    lines[3] = lines[3].replace(lines[3].split(",")[1], "abc", 1)  # line 4: bad q11 -> skipped
    cells = lines[5].split(",")
    cells[7] = ""  # line 6: tip_y empty, others present -> missing measurement
    lines[5] = ",".join(cells)
    cells = lines[7].split(",")
    cells[9:12] = ["0.5", "0", "0"]  # line 8: direction of length 0.5 -> missing measurement
    lines[7] = ",".join(cells)
    lines[9] = lines[9] + ",7"  # line 10: too many cells -> skipped
    log = tmp_path / "bad.csv"
    log.write_text("\n".join(lines) + "\n")
    out = tmp_path / "shapes.csv"
    assert main(["estimate", "--log", str(log), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"{log}: line 4: q11 = 'abc' is not a finite number (row skipped)" in err
    assert f"{log}: line 6: tip_y = '' is not a finite number (used as a missing measurement)" in err
    assert f"{log}: line 8: tip direction has length 0.5, not 1 (used as a missing measurement)" in err
    assert f"{log}: line 10: 13 cells, the header has 12 (row skipped)" in err
    rows = _read(out)
    assert [int(r["line"]) for r in rows] == [2, 3, 5, 6, 7, 8, 9, 11]
    assert [r["status"] for r in rows if r["line"] in ("6", "8")] == ["missing", "missing"]


def test_missing_columns_and_files(tmp_path, capsys):
    log = tmp_path / "cols.csv"
    log.write_text("t,q11,q12\n0,0,0\n")
    assert main(["estimate", "--log", str(log), "--out", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert f"{log}: missing column(s) q21, q22, z_T, tip_x" in err
    assert not (tmp_path / "o.csv").exists()
    assert main(["estimate", "--log", str(tmp_path / "none.csv"), "--out", str(tmp_path / "o.csv")]) == 2
    assert "none.csv: file not found" in capsys.readouterr().err
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ConfigError, match="empty file"):
        read_experiment_log(empty)
    assert main(["estimate", "--log", str(EXAMPLE), "--out", str(tmp_path / "o.csv"), "--points", "0"]) == 2
    assert "argument --points: 0 is out of range (allowed: an integer in [1, 1000])" \
        in capsys.readouterr().err
    assert main(["estimate", "--log", str(log), "--out", str(log)]) == 2
    assert "is the input log: give another file" in capsys.readouterr().err


def test_absurd_cells_are_bad_cells_and_the_estimate_stays_finite(tmp_path, capsys):
    rows = _read(EXAMPLE)[:30]
    rows[5]["q11"] = "1e308"  # absurd: skipped
    rows[8]["z_T"] = "500"  # finite, but far outside the robot's translation limits: skipped
    rows[11]["tip_x"] = "1e308"  # absurd tip: a missing measurement
    rows[14]["tip_z"] = "5000"  # beyond the robot's reach: a missing measurement
    log = tmp_path / "absurd.csv"
    with open(log, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    out = tmp_path / "shapes.csv"
    assert main(["estimate", "--log", str(log), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "line 7: q11 = '1e308' is absurd (beyond 1e+06 mm) (row skipped)" in err
    assert "line 10: z_T = 500 is 440 mm outside the robot's actuation limits (row skipped)" in err
    assert "line 13: tip_x = '1e308' is absurd (beyond 1e+06 mm) (used as a missing measurement)" in err
    assert "line 16: tip position" in err
    assert "beyond the robot's reach (used as a missing measurement)" in err
    # without a tip pose: the two bad ones and the example's own empty row 29 (its row 5 is skipped)
    assert "28 rows estimated, 2 skipped, 2 used as missing measurements; 3 rows without a tip pose" in err
    shapes = _read(out)
    assert len(shapes) == 28
    assert all(np.isfinite(float(v)) for r in shapes for k, v in r.items() if k != "status")


def test_columns_in_any_order_and_extra_columns(tmp_path):
    rows = _read(EXAMPLE)[:5]
    header = ["extra"] + list(reversed(LOG_COLUMNS))
    log = tmp_path / "reordered.csv"
    with open(log, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow(["x"] + [r[c] for c in reversed(LOG_COLUMNS)])
    parsed, problems = read_experiment_log(log)
    reference, _ = read_experiment_log(EXAMPLE)
    assert problems == [] and len(parsed) == 5
    for a, b in zip(parsed, reference[:5], strict=True):
        np.testing.assert_array_equal(a.encoders, b.encoders)
        assert a.t == b.t and a.line == b.line


def test_pose_encoders_are_read_where_given_else_the_rows_own(tmp_path):
    # A late tracker's pose goes with the encoders of its own time (the run log's pose_ columns);
    # empty pose cells are the row's encoders, a bad one skips the row like a bad encoder.
    rows = _read(EXAMPLE)[:5]
    log = tmp_path / "posed.csv"
    with open(log, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(LOG_COLUMNS) + list(POSE_COLUMNS))
        for k, r in enumerate(rows):
            enc = [float(r[c]) for c in LOG_COLUMNS[1:6]]
            pose = [[str(v + 0.5) for v in enc], [""] * 5, ["1.0", "nan", "", "", ""],
                    [str(v) for v in enc], [str(v + 0.5) for v in enc[:4]] + [""]][k]
            w.writerow([r[c] for c in LOG_COLUMNS] + pose)
    with log.open("rb") as fh:
        (chunk,) = list(iter_log_chunks(fh, str(log)))
    assert [p.line for p in chunk.problems] == [4, 6] and chunk.problems[0].skipped
    assert "pose_q12" in chunk.problems[0].message
    np.testing.assert_allclose(chunk.pose_encoders[0], chunk.encoders[0] + 0.5)
    np.testing.assert_array_equal(chunk.pose_encoders[1:], chunk.encoders[1:])
    # some of a row's pose cells empty: no encoders to compare its pose with, so no pose
    assert not chunk.problems[1].skipped and "pose_z_T empty but not the rest" in chunk.problems[1].message
    assert np.isnan(chunk.z[-1]).all() and not np.isnan(chunk.z[:-1]).any()
    with EXAMPLE.open("rb") as fh:  # a log without them
        assert next(iter_log_chunks(fh, str(EXAMPLE))).pose_encoders is None
    lines = log.read_text().splitlines()
    far = tmp_path / "far.csv"  # checked against the robot's limits as the encoders are
    cells = lines[4].split(",")
    cells[len(LOG_COLUMNS)] = "999"  # pose_q11
    far.write_text("\n".join([lines[0], ",".join(cells)]) + "\n")
    with far.open("rb") as fh:
        (chunk,) = list(iter_log_chunks(fh, str(far), ROBOT))
    assert len(chunk.line) == 0 and chunk.problems[0].skipped
    message = chunk.problems[0].message
    assert "pose_q11 = 999 is" in message and "outside the robot's actuation limits" in message
    partial = tmp_path / "partial.csv"
    partial.write_text("\n".join([",".join(lines[0].split(",")[:-1])] + [",".join(r.split(",")[:-1])
                                                                         for r in lines[1:]]) + "\n")
    with partial.open("rb") as fh, pytest.raises(ConfigError, match="has pose_q11, pose_q12, pose_q21, "
                                                 "pose_q22 but not pose_z_T: .* all five or none"):
        next(iter_log_chunks(fh, str(partial)))


def test_simulated_experiment_log_round_trip_and_estimate(tmp_path, capsys):
    plant = FrictionPlant(ROBOT, rng=0)
    sensors = Sensors(SensorParams(dropout_prob=0.2), rng=1)
    target = ROBOT.to_actuation([1.0, 0.6, 0.8, -1.5, 20.0])
    t, encoders, tips = [], [], []
    for k in range(40):
        plant.step(target, 0.04)
        fb = sensors.measure(plant, 0.04 * (k + 1))
        t.append(fb.t)
        encoders.append(fb.encoders)
        tips.append(np.full(6, np.nan) if fb.tip_position is None
                    else np.concatenate([fb.tip_position, fb.tip_direction]))
    tips = np.array(tips)
    dropped = np.isnan(tips[:, 0])
    assert 0 < dropped.sum() < len(t)  # the log exercises both kinds of row
    log = write_experiment_log(tmp_path / "sim.csv", t, encoders, tips)
    lines = log.read_text().splitlines()
    assert lines[0] == ",".join(LOG_COLUMNS)
    assert [line.endswith("," * 6) for line in lines[1:]] == dropped.tolist()

    rows, problems = read_experiment_log(log)
    assert problems == [] and len(rows) == len(t)
    for k, row in enumerate(rows):
        assert row.line == k + 2
        assert abs(row.t - t[k]) <= 0.5e-4  # printed to 4 decimals
        np.testing.assert_allclose(row.encoders, encoders[k], atol=0.5e-6, rtol=0)  # 6 decimals
        if dropped[k]:
            assert row.z is None  # six empty cells: a missing measurement, not a problem
        else:
            np.testing.assert_allclose(row.z[:3], tips[k, :3], atol=0.5e-6, rtol=0)
            # the direction is renormalised on reading: rounding its cells moves it by up to ~1.4e-6
            np.testing.assert_allclose(row.z[3:], tips[k, 3:], atol=2e-6, rtol=0)

    out = tmp_path / "shapes.csv"
    assert main(["estimate", "--log", str(log), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    # the rows without a tracker sample are counted apart from the bad tip poses (none here)
    assert f"{len(t)} rows estimated, 0 skipped, 0 used as missing measurements; " \
        f"{int(dropped.sum())} rows without a tip pose" in err
    assert dropped.sum() > 1
    shapes = _read(out)
    assert [int(r["line"]) for r in shapes] == [row.line for row in rows]
    assert [r["status"] == "missing" for r in shapes] == dropped.tolist()


_HEADER = "t,q11,q12,q21,q22,z_T,tip_x,tip_y,tip_z,dir_x,dir_y,dir_z"


def _example_rows(n):
    from pathlib import Path

    lines = (Path(__file__).parents[1] / "examples" / "recorded_run.csv").read_text().splitlines()
    return [r for r in lines[1:] if "" not in r.split(",")][:n]


def _estimate(tmp_path, data: bytes, capsys):
    import csv

    from tdcr_planner.cli import main

    log, out = tmp_path / "log.csv", tmp_path / "shapes.csv"
    log.write_bytes(data)
    code = main(["estimate", "--log", str(log), "--out", str(out), "--points", "2"])
    err = capsys.readouterr().err
    rows = list(csv.DictReader(out.open(newline=""))) if out.exists() else None
    return code, err, rows


def test_estimate_reads_a_log_with_a_utf8_bom_or_in_utf16(tmp_path, capsys):
    # Spreadsheet exports start with a BOM: the first column was read as "\ufefft" and the file
    # refused for a missing column t.
    text = "\r\n".join([_HEADER] + _example_rows(3)) + "\r\n"
    for data in (b"\xef\xbb\xbf" + text.encode(), text.encode("utf-16")):
        code, err, rows = _estimate(tmp_path, data, capsys)
        assert code == 0, err
        assert [r["line"] for r in rows] == ["2", "3", "4"]


def test_estimate_ignores_undecodable_bytes_in_columns_it_does_not_read(tmp_path, capsys):
    # A latin-1 name of an extra column refused the whole file ("not a CSV file: 'utf-8' codec").
    lines = [_HEADER + ",temp\xe9rature"] + [r + ",\xe9" for r in _example_rows(2)]
    code, err, rows = _estimate(tmp_path, "\n".join(lines).encode("latin-1"), capsys)
    assert code == 0, err
    assert len(rows) == 2


def test_estimate_accepts_a_trailing_delimiter_and_rows_without_unread_trailing_cells(tmp_path, capsys):
    # Every row ending in "," (13 cells for 12 header names) was skipped; so was a row that left
    # out the empty cell of an extra column after the read ones.
    rows = _example_rows(3)
    lines = [_HEADER + ",note", rows[0] + ",", rows[1] + ",,", rows[2]]
    code, err, out = _estimate(tmp_path, "\n".join(lines).encode(), capsys)
    assert code == 0, err
    assert [r["line"] for r in out] == ["2", "3", "4"]
    # a cell with a value beyond the header, or a read cell missing, is still a bad row
    lines = [_HEADER, rows[0] + ",7", rows[1].rsplit(",", 1)[0], rows[2]]
    code, err, out = _estimate(tmp_path, "\n".join(lines).encode(), capsys)
    assert code == 1
    assert "line 2: 13 cells, the header has 12 (row skipped)" in err
    assert "line 3: 11 cells, the header has 12 (row skipped)" in err
    assert [r["line"] for r in out] == ["4"]


def test_estimate_reports_the_line_a_row_starts_on_and_goes_on_after_a_csv_error(tmp_path, capsys):
    # A quoted cell spanning lines was reported at its last line; a row the csv module cannot
    # parse (a cell over its field limit) ended the whole run with nothing written.
    rows = _example_rows(4)
    first, *rest = rows[1].split(",")
    split_t = '"' + first + '\n7"'  # a quoted t over lines 3-4: not a number
    huge = "9" * 200_000 + ",1,2,3,4,5,,,,,,"  # line 5: a cell over the csv module's field limit
    lines = [_HEADER, rows[0], split_t + "," + ",".join(rest), huge, rows[2], rows[3]]
    code, err, out = _estimate(tmp_path, "\n".join(lines).encode(), capsys)
    assert code == 1
    assert "line 3: t = " in err and "line 5: not valid CSV" in err
    assert [r["line"] for r in out] == ["2", "6", "7"]


def test_estimate_writes_times_to_full_precision(tmp_path, capsys):
    # t was written with 6 significant digits: clock times like 1.7e9 s all came out as 1.7e+09.
    rows = [",".join([repr(1.7e9 + 0.04 * i)] + r.split(",")[1:]) for i, r in enumerate(_example_rows(2))]
    code, err, out = _estimate(tmp_path, "\n".join([_HEADER] + rows).encode(), capsys)
    assert code == 0, err
    assert [float(r["t"]) for r in out] == [1.7e9, 1.7e9 + 0.04]
