"""``tdcr-planner estimate`` on a large experiment log: wall time and peak memory (streamed).

The log is the example recording (``examples/recorded_run.csv``, 100 rows) tiled with advancing
times to ``--mb`` megabytes (default 200, the issue's case: about 1.8 million rows), written to
a temporary folder; the command runs in a child process whose peak resident memory is read from
``getrusage``. Targets (issue 13): <= 5 min and <= 500 MB peak for 200 MB. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "recorded_run.csv"


def write_log(path: Path, megabytes: float) -> int:
    """Tile the example to ``megabytes`` MB at ``path``; the number of data rows."""
    header, *lines = EXAMPLE.read_text().splitlines()
    rests = [line.split(",", 1)[1] for line in lines]  # all but the time (tip cells may be empty)
    period = float(lines[1].split(",")[0]) - float(lines[0].split(",")[0])
    rows, target = 0, megabytes * 1e6
    with path.open("w") as fh:
        fh.write(header + "\n")
        while fh.tell() < target:
            fh.write("".join(f"{(rows + i) * period:.4f},{rest}\n" for i, rest in enumerate(rests)))
            rows += len(rests)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mb", type=float, default=200.0, help="log size, MB (default 200)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        log, out = Path(tmp) / "big.csv", Path(tmp) / "shapes.csv"
        rows = write_log(log, args.mb)
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "tdcr_planner.cli", "estimate", "--log", str(log),
                               "--out", str(out)], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # Linux: KiB
        size_mb = log.stat().st_size / 1e6
        out_rows = sum(1 for _ in out.open()) - 1 if out.exists() else 0
    print(json.dumps({"benchmark": "estimate", "log_mb": round(size_mb, 1), "rows": rows,
                      "exit_code": proc.returncode, "rows_written": out_rows, "wall_s": round(wall, 1),
                      "ms_per_row": round(wall / rows * 1e3, 4), "peak_rss_mb": round(peak_mb, 1),
                      "load_1min_before": round(load, 2)}))


if __name__ == "__main__":
    main()
