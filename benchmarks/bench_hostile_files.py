"""Hostile input files: each refused in bounded time and memory, by the CLI in a process of its own.

    python benchmarks/bench_hostile_files.py

The inputs of issue 31 that ran for minutes, took gigabytes or failed with a traceback: scenes
whose obstacles lie far apart (two 1 mm boxes at +-850 mm, +-1000 mm, +-100 m) and a 100 m mesh
given to ``plan``; ``/dev/zero`` and a FIFO as ``--robot``, ``--scene``, ``--plan`` and
``--key-file``; an integer of more digits than Python converts in a robot TOML and a plan JSON;
10^6 spheres (a 16 MiB scene file can hold about 250 000) and one more sphere than the stated
limit; a binary STL of 2.3 M triangles and one of garbage; ``benchmark --scenes
generated:sparse:1000000000:0``; 4 KiB of garbage inside a results database. Per input: the
exit code (2 expected), the last line of stderr, wall time and the child's peak resident memory
(``wait4``; a child's figure includes what it was forked from, so the files are made by a process
of their own and the measuring one imports nothing heavy). Wall time includes the interpreter's
start and the package's import. Goal (issue 31): each < 15 s and < 2 GB, a one-line error. Prints
one JSON line.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PLAN = ROOT / "tests" / "data" / "case3_plan_seed1.json"
GOAL_S, GOAL_BYTES = 15.0, 2 * 1024**3
TIMEOUT_S = 60.0  # a call still running then is killed (exit -9)
HEAD = ('format = "tdcr-scene"\nversion = 1\nname = "h"\nclearance = 2.0\n'
        'start = [48.5, 65.0, 292.8]\ngoal = [98.5, 81.2, 232.0]\n')  # case3's: reachable


def _boxes(path: Path, x: float) -> Path:
    box = '[[obstacle]]\ntype = "box"\nsize = [1, 1, 1]\nposition = [{0}, {0}, {0}]\n'
    path.write_text(HEAD + box.format(x) + box.format(-x))
    return path


def _spheres(path: Path, n: int) -> Path:
    with path.open("w") as fh:
        fh.write(HEAD)
        fh.writelines('[[obstacle]]\ntype = "sphere"\ncenter = [0, 0, 300]\nradius = 1.0\n' for _ in range(n))
    return path


def _stl(path: Path, triangles: int, garbage: bool = False) -> Path:
    """A binary STL of ``triangles`` small triangles, or of garbage."""
    import numpy as np

    if garbage:
        path.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
        return path
    rec = np.zeros(triangles, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32)
    with path.open("wb") as fh:
        fh.write(b"\0" * 80 + np.uint32(triangles).tobytes() + rec.tobytes())
    return path


def _mesh_scene(path: Path, mesh: Path) -> Path:
    path.write_text(HEAD + f'[[obstacle]]\ntype = "mesh"\nfile = "{mesh}"\nposition = [0, 0, 300]\n')
    return path


def _damaged_db(path: Path) -> Path:
    from tdcr_planner.campaign.database import ResultsDB

    ResultsDB(path).close()
    with path.open("r+b") as fh:
        fh.seek(8192)
        fh.write(bytes(range(256)) * 16)
    return path


def cases(d: Path) -> dict[str, list[str]]:
    """Name -> CLI arguments."""
    from tdcr_planner.io.ranges import OBSTACLES_MAX

    fifo = d / "fifo"
    os.mkfifo(fifo)
    digits = "1" * (sys.get_int_max_str_digits() + 1)
    (d / "digits.toml").write_text(f'format = "tdcr-robot"\nversion = {digits}\n')
    (d / "digits.json").write_text(f'{{"format": "tdcr-plan", "version": {digits}}}')
    log = ["--log", str(d / "r.csv"), "--overwrite"]
    run = ["run", "--plan", str(PLAN), *log]

    def plan(scene: Path) -> list[str]:
        return ["plan", "--scene", str(scene), "--out", str(d / "p.json")]

    out = {f"boxes_at_{x:g}mm": plan(_boxes(d / f"b{x:g}.toml", x)) for x in (850.0, 1000.0, 1e5)}
    import trimesh

    trimesh.creation.box(extents=[1e5, 1e5, 1e5]).export(d / "big.stl")  # a 100 m cube
    out["mesh_100m"] = plan(_mesh_scene(d / "m.toml", d / "big.stl"))
    for name, path in (("dev_zero", "/dev/zero"), ("fifo", str(fifo))):
        out[f"robot_{name}"] = ["fk", "--robot", path, "--q", "0,0,0,0,10"]
        out[f"scene_{name}"] = [*run, "--scene", path]
        out[f"plan_{name}"] = ["run", "--plan", path, *log]
        out[f"key_file_{name}"] = [*run, "--link", "udp://127.0.0.1:9", "--scene", "case3",
                                   "--key-file", path]
    out["long_integer_toml"] = ["fk", "--robot", str(d / "digits.toml"), "--q", "0,0,0,0,10"]
    out["long_integer_json"] = ["run", "--plan", str(d / "digits.json"), *log]
    out["spheres_1e6"] = plan(_spheres(d / "s6.toml", 10**6))
    out["spheres_over_limit"] = plan(_spheres(d / "sl.toml", OBSTACLES_MAX + 1))
    out["stl_2.3M_triangles"] = plan(_mesh_scene(d / "t.toml", _stl(d / "t.stl", 2_300_000)))
    out["stl_garbage"] = plan(_mesh_scene(d / "g.toml", _stl(d / "g.stl", 0, garbage=True)))
    bench = ["benchmark", "--methods", "code", "--runs", "1", "--scenes"]
    out["generated_1e9_scenes"] = [*bench, "generated:sparse:1000000000:0", "--db", str(d / "b.db")]
    out["damaged_database"] = [*bench, "case1", "--db", str(_damaged_db(d / "bad.db")), "--resume"]
    return out


def measure(args: list[str]) -> dict:
    """Exit code, stderr's lines and last line, wall time and peak memory of one CLI call."""
    t = time.perf_counter()
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen([sys.executable, "-m", "tdcr_planner.cli", *args], stdout=subprocess.DEVNULL,
                                stderr=err, stdin=subprocess.DEVNULL)
        while True:  # wait4, not wait: the child's own peak memory
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t > TIMEOUT_S:  # e.g. blocked on a FIFO: killed, reaped next round
                proc.kill()
            time.sleep(0.05)
        proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
        wall = time.perf_counter() - t
        err.seek(0)
        lines = err.read().decode(errors="replace").strip().splitlines()
    return {"exit": proc.returncode, "stderr_lines": len(lines),
            "message": lines[-1][:160] if lines else "", "wall_s": round(wall, 2),
            "peak_mb": round(usage.ru_maxrss / 1024, 1)}


def main() -> None:
    if sys.argv[1:2] == ["--prepare"]:
        print(json.dumps(cases(Path(sys.argv[2]))))
        return
    with tempfile.TemporaryDirectory() as tmp:
        made = subprocess.run([sys.executable, __file__, "--prepare", tmp], check=True, capture_output=True)
        results = {name: measure(args) for name, args in json.loads(made.stdout).items()}
    ok = [name for name, r in results.items() if r["exit"] == 2 and r["stderr_lines"] == 1
          and r["wall_s"] < GOAL_S and r["peak_mb"] * 2**20 < GOAL_BYTES]
    print(json.dumps({"bench": "hostile_files", "cases": results, "met": sorted(ok),
                      "not_met": sorted(set(results) - set(ok)),
                      "max_wall_s": max(r["wall_s"] for r in results.values()),
                      "max_peak_mb": max(r["peak_mb"] for r in results.values()),
                      "load_average_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count(),
                      "goal": {"wall_s": GOAL_S, "peak_bytes": GOAL_BYTES, "exit": 2, "stderr_lines": 1}}))


if __name__ == "__main__":
    main()
