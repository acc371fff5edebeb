"""Inputs that are not regular files, are too large or hold absurd integers: one-line errors, exit 2."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from tdcr_planner.cli import main
from tdcr_planner.errors import ConfigError, InputError
from tdcr_planner.io.files import TEXT_FILE_MAX
from tdcr_planner.world.scene import Scene

PLAN = Path(__file__).parent / "data" / "case3_plan_seed1.json"


@pytest.fixture
def odd(tmp_path):
    """Paths that are no regular file: a FIFO, a folder, a symlink loop, a device, a too large file."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    big = tmp_path / "big.json"
    with big.open("wb") as fh:  # sparse: nothing is written
        fh.truncate(TEXT_FILE_MAX + 1)
    return {"fifo": (fifo, "is a FIFO, not a regular file"),
            "folder": (tmp_path, "is a folder, not a file"),
            "loop": (loop, "cannot be read (a symbolic link loop)"),
            "device": (Path("/dev/zero"), "is a device or socket, not a regular file"),
            "big": (big, f"is {TEXT_FILE_MAX + 1} bytes, more than the 16 MiB an input file may have")}


@pytest.mark.parametrize("kind", ["fifo", "folder", "loop", "device", "big"])
@pytest.mark.parametrize("option", ["--robot", "--scene", "--plan", "--key-file"])
def test_every_input_option_refuses_what_is_not_a_regular_file(odd, kind, option, tmp_path, capsys):
    path, message = odd[kind]
    argv = {"--robot": ["fk", "--robot", str(path), "--q", "0,0,0,0,10"],
            "--scene": ["run", "--plan", str(PLAN), "--scene", str(path), "--log", str(tmp_path / "r.csv")],
            "--plan": ["run", "--plan", str(path), "--log", str(tmp_path / "r.csv")],
            "--key-file": ["run", "--plan", str(PLAN), "--link", "udp://127.0.0.1:9", "--scene", "case3",
                           "--key-file", str(path), "--log", str(tmp_path / "r.csv")]}[option]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"tdcr-planner: error: {path}: {message}") and len(err.splitlines()) == 1 or \
        (option == "--key-file" and kind == "big" and "not a key file" in err), err


def test_integers_longer_than_python_converts_are_a_one_line_error(tmp_path, capsys):
    digits = "1" * (sys.get_int_max_str_digits() + 1)
    toml = tmp_path / "robot.toml"
    toml.write_text(f'format = "tdcr-robot"\nversion = {digits}\n')
    js = tmp_path / "plan.json"
    js.write_text(f'{{"format": "tdcr-plan", "version": {digits}}}')
    limit = f"a number has more than {sys.get_int_max_str_digits()} digits"
    assert main(["fk", "--robot", str(toml), "--q", "0,0,0,0,10"]) == 2
    assert main(["run", "--plan", str(js), "--log", str(tmp_path / "r.csv")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(line.endswith(limit) for line in err), err


@pytest.mark.parametrize("kind", ["fifo", "folder", "loop"])
def test_a_mesh_file_that_is_not_a_regular_file_is_named(odd, kind, tmp_path):
    path, message = odd[kind]
    mesh = tmp_path / f"{kind}.stl"
    mesh.symlink_to(path if kind != "loop" else mesh)
    scene = {"format": "tdcr-scene", "version": 1, "name": "m", "clearance": 2.0,
             "start": [0, 0, 100], "goal": [0, 0, 200],
             "obstacle": [{"type": "mesh", "file": str(mesh), "position": [0, 0, 100]}]}
    with pytest.raises(ConfigError) as info:
        Scene.from_dict(scene, "scene.toml")
    text = str(info.value)
    assert text.startswith("scene.toml") and "file not found" not in text
    assert message.split(" (")[0] in text or "symbolic link loop" in text, text


def test_a_damaged_results_database_is_a_one_line_error(tmp_path, capsys):
    from tdcr_planner.campaign.database import ResultsDB

    db = tmp_path / "results.db"
    ResultsDB(db).close()
    with db.open("r+b") as fh:  # 4 KiB of garbage over a page of its tables
        fh.seek(8192)
        fh.write(bytes(range(256)) * 16)
    with pytest.raises(ConfigError, match=rf"^--db {db}: not a results database \(damaged: "):
        ResultsDB(db)
    assert main(["benchmark", "--db", str(db), "--resume", "--scenes", "case1", "--methods", "code",
                 "--runs", "1"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "not a results database (damaged: " in err, err


def test_obstacles_far_apart_are_refused_before_their_grid_is_allocated(capsys, tmp_path):
    from tdcr_planner.world.clearance import ObstacleSet
    from tdcr_planner.world.sdf_grid import GRID_NODES_MAX

    boxes = [{"type": "box", "size": [1, 1, 1], "position": [x, x, x]} for x in (850, -850)]
    scene = Scene.from_dict({"format": "tdcr-scene", "version": 1, "name": "far", "clearance": 2.0,
                             "start": [0, 0, 100], "goal": [0, 0, 200], "obstacle": boxes}, "far.toml")
    with pytest.raises(InputError, match=rf"span \[1701.0, 1701.0, 1701.0\] mm: .* than {GRID_NODES_MAX}"):
        _ = ObstacleSet(scene.obstacles).grid


def test_mesh_vertices_are_range_checked(tmp_path):
    import trimesh

    path = tmp_path / "huge.stl"
    trimesh.creation.box(extents=[1e6, 1e6, 1e6]).export(path)  # a kilometre cube
    scene = {"format": "tdcr-scene", "version": 1, "name": "m", "clearance": 2.0,
             "start": [0, 0, 100], "goal": [0, 0, 200],
             "obstacle": [{"type": "mesh", "file": str(path), "position": [0, 0, 100]}]}
    with pytest.raises(ConfigError, match=r"a vertex lies 5e\+05 mm from the mesh's origin \(scaled; "):
        Scene.from_dict(scene, "scene.toml")


def test_obstacle_and_triangle_counts_are_bounded(tmp_path):
    import trimesh

    from tdcr_planner.io.ranges import MESH_TRIANGLES_MAX, OBSTACLES_MAX

    base = {"format": "tdcr-scene", "version": 1, "name": "m", "clearance": 2.0,
            "start": [0, 0, 100], "goal": [0, 0, 200]}
    spheres = [{"type": "sphere", "position": [0, 0, 300], "radius": 1.0}] * (OBSTACLES_MAX + 1)
    with pytest.raises(ConfigError, match=rf"{OBSTACLES_MAX + 1} obstacles, more than the {OBSTACLES_MAX}"):
        Scene.from_dict({**base, "obstacle": spheres}, "many.toml")
    path = tmp_path / "fine.stl"
    trimesh.creation.icosphere(subdivisions=7, radius=10.0).export(path)  # 327680 triangles
    with pytest.raises(ConfigError, match=rf"327680 triangles, more than the {MESH_TRIANGLES_MAX} a mesh"):
        Scene.from_dict({**base, "obstacle": [{"type": "mesh", "file": str(path), "position": [0, 0, 300]}]},
                        "fine.toml")


@pytest.mark.parametrize("kind", ["binary stl", "ascii stl", "ply"])
def test_a_mesh_file_that_declares_too_many_triangles_is_refused_unread(tmp_path, kind, monkeypatch):
    import trimesh

    from tdcr_planner.io.ranges import MESH_TRIANGLES_MAX

    def unread(*args, **kwargs):
        raise AssertionError("the mesh was loaded")

    monkeypatch.setattr(trimesh, "load_mesh", unread)

    n = MESH_TRIANGLES_MAX + 1
    if kind == "binary stl":  # sparse: only the header (whose text says "solid") and the size
        path = tmp_path / "big.stl"
        with path.open("wb") as fh:
            fh.write(b"solid looks like text" + b"\0" * 59 + n.to_bytes(4, "little"))
            fh.truncate(84 + 50 * n)
    elif kind == "ascii stl":
        path = tmp_path / "big.stl"
        facet = ("facet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\n"
                 "endfacet\n")
        path.write_text("solid big\n" + facet * n + "endsolid big\n")
    else:
        path = tmp_path / "big.ply"
        path.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
                         + f"element face {n}\n".encode() + b"end_header\n")
    scene = {"format": "tdcr-scene", "version": 1, "name": "m", "clearance": 2.0,
             "start": [0, 0, 100], "goal": [0, 0, 200],
             "obstacle": [{"type": "mesh", "file": str(path), "position": [0, 0, 300]}]}
    with pytest.raises(ConfigError, match=rf"{n} triangles, more than the {MESH_TRIANGLES_MAX} a mesh"):
        Scene.from_dict(scene, "big.toml")


def test_a_rate_limit_over_an_absurdly_long_period_warns_nothing():
    import warnings

    import numpy as np

    from tdcr_planner.model.rate_limit import limit_step
    from tdcr_planner.model.robot import Robot

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # `sim-server --rate 1e-300` printed a numpy overflow warning
        q, limited = limit_step(Robot.default(), np.zeros(5), np.array([1.0, 0, 0, 0, 50.0]), 1e300,
                                straight=True)
    assert not limited and q.tolist() == [1.0, 0, 0, 0, 50.0]
