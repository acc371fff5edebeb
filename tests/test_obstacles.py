"""Obstacles of any shape: file fields and errors, poses, exact distances, the SDF grid's bound."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from helpers import dense_min_gap
from tdcr_planner import Robot
from tdcr_planner.errors import ConfigError, InputError
from tdcr_planner.planning.certify import certify
from tdcr_planner.world.clearance import capsule_gaps
from tdcr_planner.world.obstacles import Box, Capsule, Cylinder, Mesh, Sphere, obstacle_from_dict
from tdcr_planner.world.scene import Scene, load_scene
from tdcr_planner.world.sdf_grid import SDFGrid

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "scenes"
ROBOT = Robot.default()
TILT = [0.9238795325112867, 0.3826834323650898, 0.0, 0.0]  # 45 degrees about x


def _mesh_obstacle(tmp_path: Path, mesh: trimesh.Trimesh, **pose) -> Mesh:
    mesh.export(tmp_path / "m.stl")
    return obstacle_from_dict({"type": "mesh", "file": "m.stl", **pose}, "test", tmp_path)


def _shapes(tmp_path: Path) -> list:
    torus = trimesh.creation.torus(major_radius=12.0, minor_radius=4.0, major_sections=48, minor_sections=24)
    return [
        obstacle_from_dict({"type": "sphere", "center": [1.0, 2.0, 3.0], "radius": 7.0}, "t"),
        obstacle_from_dict({"type": "box", "position": [1.0, -2.0, 3.0], "size": [20.0, 8.0, 12.0],
                            "rotation": TILT}, "t"),
        obstacle_from_dict({"type": "cylinder", "position": [0.0, 1.0, -2.0], "radius": 6.0, "length": 18.0,
                            "rpy_deg": [30.0, 20.0, 10.0]}, "t"),
        obstacle_from_dict({"type": "capsule", "position": [2.0, 0.0, 0.0], "radius": 5.0, "length": 14.0,
                            "rpy_deg": [0.0, 90.0, 0.0]}, "t"),
        _mesh_obstacle(tmp_path, torus, position=[0.0, 0.0, 1.0], rotation=TILT),
    ]


def _segments(rng, n: int, spread: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    a = rng.uniform(-spread, spread, size=(n, 3))
    return a, a + rng.normal(size=(n, 3)) * 6.0


def _brute_surface_distance(ob, a, b, n: int = 400) -> np.ndarray:
    """min over dense segment points of the distance to the shape's true surface: the closed-form
    point distance of the primitives, and for meshes the nearest of 200,000 surface samples."""
    t = np.linspace(0.0, 1.0, n)
    seg = a[:, None] + t[:, None] * (b - a)[:, None]  # (m, n, 3)
    if not isinstance(ob, Mesh):
        return np.abs(ob.sdf(seg)).min(axis=1)
    samples, _ = trimesh.sample.sample_surface(ob.surface(), 200_000, seed=0)
    d, _ = cKDTree(samples).query(seg.reshape(-1, 3))
    return d.reshape(seg.shape[:2]).min(axis=1)


def test_every_shape_distance_matches_brute_force_sampling_of_its_surface(tmp_path):
    rng = np.random.default_rng(3)
    for ob in _shapes(tmp_path):
        a, b = _segments(rng, 12)
        sd, on_axis, normal = ob.axis_distances(a, b)
        apart = sd > 0.5
        assert apart.sum() >= 6, ob.kind
        brute = _brute_surface_distance(ob, a[apart], b[apart])
        # Brute force samples: never below the exact distance, and above it by the sampling only.
        tol = 0.6 if isinstance(ob, Mesh) else 0.05
        assert np.all(brute >= sd[apart] - 1e-6), ob.kind
        np.testing.assert_allclose(brute, sd[apart], atol=tol, err_msg=ob.kind)
        # The witness lies on the segment and moving it along the normal increases the distance.
        np.testing.assert_allclose(np.linalg.norm(normal[apart], axis=-1), 1.0, atol=1e-6)
        moved = ob.sdf(on_axis[apart] + 0.01 * normal[apart])
        assert np.all(moved > ob.sdf(on_axis[apart])), ob.kind


def test_inside_an_obstacle_the_distance_is_negative(tmp_path):
    for ob in _shapes(tmp_path):
        if isinstance(ob, Mesh):  # the torus's tube centre, on its ring
            centre = ob.position + ob.rotation @ np.array([12.0, 0.0, 0.0])
        else:
            centre = ob.position
        tangent = ob.rotation @ np.array([0.0, 1.0, 0.0])
        sd, _, _ = ob.axis_distances(centre[None] - 0.5 * tangent, centre[None] + 0.5 * tangent)
        assert sd[0] < 0, ob.kind
        assert ob.sdf(centre) < 0, ob.kind
        far = ob.position + 100.0
        assert ob.axis_distances(far[None], far[None] + 1.0)[0][0] > 50.0, ob.kind


def test_sphere_fast_path_agrees_with_coal_to_1e6_mm():
    rng = np.random.default_rng(0)
    centers = rng.uniform(-20, 20, size=(5, 3))
    radii = rng.uniform(2.0, 10.0, size=5)
    chains = np.cumsum(rng.normal(size=(200, 8, 3)) * 5.0, axis=1) + rng.uniform(-30, 30, size=(200, 1, 3))
    fast = capsule_gaps(chains, centers, radii, 3.0)  # (200, 5)
    a, b = chains[:, :-1].reshape(-1, 3), chains[:, 1:].reshape(-1, 3)
    for k in range(5):
        sd = Sphere(centers[k], radius=float(radii[k])).axis_distances(a, b)[0].reshape(200, 7)
        np.testing.assert_allclose(sd.min(axis=1) - 3.0, fast[:, k], rtol=0, atol=1e-6)
    assert (fast < 0).any() and (fast > 0).any()  # both inside and apart were compared


def test_quaternion_and_rpy_give_the_same_pose():
    # 90 degrees about z then 90 about the fixed x: rpy (90, 0, 90); quaternion q = q_z * q_x.
    h = np.sqrt(0.5)
    qz, qx = np.array([h, 0, 0, h]), np.array([h, h, 0, 0])
    w1, v1, w2, v2 = qz[0], qz[1:], qx[0], qx[1:]
    q = np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])
    by_quat = obstacle_from_dict({"type": "box", "size": [10.0, 4.0, 2.0], "rotation": q.tolist()}, "t")
    by_rpy = obstacle_from_dict({"type": "box", "size": [10.0, 4.0, 2.0], "rpy_deg": [90.0, 0.0, 90.0]}, "t")
    np.testing.assert_allclose(by_quat.rotation, by_rpy.rotation, atol=1e-12)
    # The rotation takes the local frame to the scene: the box's long local x axis ends up along y.
    np.testing.assert_allclose(by_rpy.rotation @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    assert by_rpy.sdf(np.array([0.0, 4.9, 0.0])) < 0 < by_rpy.sdf(np.array([4.9, 0.0, 0.0]))
    # And a scene written with the quaternion reads back to the same pose.
    again = obstacle_from_dict(by_rpy.to_dict(), "t")
    np.testing.assert_allclose(again.rotation, by_rpy.rotation, atol=1e-12)


def test_grid_error_stays_within_its_stated_bound(tmp_path):
    rng = np.random.default_rng(1)
    shapes = _shapes(tmp_path)
    grid = SDFGrid(shapes[1:], resolution_mm=2.0)
    lo, hi = grid.origin, grid.origin + grid.h * (np.array(grid.shape) - 1)
    p = rng.uniform(lo, hi, size=(4000, 3))
    exact = np.min([ob.sdf(p) for ob in shapes[1:]], axis=0)
    value, _ = grid.query(p)
    near = exact < grid.band - grid.error_bound_mm  # beyond the band the grid holds min(f, band)
    assert near.sum() > 1000 and (exact < 0).sum() > 50
    err = np.abs(value[near] - exact[near])
    assert err.max() <= grid.error_bound_mm
    assert np.all(grid.lower_bound(p) <= exact + 1e-9)
    assert grid.error_bound_mm == pytest.approx(np.sqrt(3.0) + 0.5 + 4e-6)


@pytest.mark.parametrize("shape", ["box", "mesh"])
def test_certificate_is_a_lower_bound_of_the_dense_minimum_for_other_shapes(tmp_path, shape):
    rng = np.random.default_rng(5)
    q0 = np.array([0.5, 0.3, 0.6, -0.5, 20.0])
    slack = []
    for _ in range(4):
        q = np.array([q0 + rng.normal(size=5) * [0.04, 0.08, 0.04, 0.08, 1.5] for _ in range(3)])
        p = ROBOT.body_points(q[1], [rng.uniform(60.0, 160.0)])[0]
        away = np.cross(ROBOT.body_points(q[1], [165.0])[0] - p, [0.0, 0.0, 1.0])
        away /= np.linalg.norm(away)
        if shape == "box":  # its near face 10 mm from the body's axis
            ob = Box(p + 14.0 * away, size=[8.0, 8.0, 8.0])
        else:
            ob = _mesh_obstacle(tmp_path, trimesh.creation.icosphere(2, radius=6.0),
                                position=(p + 16.0 * away).tolist())
        scene = Scene(obstacles=[ob], clearance=1.0)
        cert = certify(ROBOT, scene, q)
        brute = dense_min_gap(ROBOT, scene, q, steps=30, points=120)
        assert cert.min_clearance_mm <= brute + 1e-9
        if brute > 0:
            slack.append(brute - cert.min_clearance_mm)
    assert slack and max(slack) < 1.0  # close to the truth, not only below it


# ------------------------------------------------------------------------------ files and errors
def _scene_file(tmp_path: Path, obstacle: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f'format = "tdcr-scene"\nversion = 1\nclearance = 2.0\n[[obstacle]]\n{obstacle}\n')
    return path


@pytest.mark.parametrize("obstacle, message", [
    ('type = "box"\nsize = [1.0, 0.0, 2.0]',
     "obstacle[0]: size[1] = 0 is out of range (allowed: (0, 200000] mm)"),
    ('type = "box"', "obstacle[0]: missing key 'size'"),
    ('type = "box"\nsize = [1.0, 1.0, 1.0]\nradius = 2.0', "obstacle[0]: unknown key 'radius'"),
    ('type = "cylinder"\nradius = 2.0\nlength = 0.0',
     "obstacle[0]: length = 0 is out of range (allowed: (0, 200000] mm)"),
    ('type = "capsule"\nradius = -1.0\nlength = 2.0', "obstacle[0]: radius = -1 is out of range"),
    ('type = "box"\nsize = [1.0, 1.0, 1.0]\nrotation = [1.0, 1.0, 0.0, 0.0]',
     "obstacle[0]: rotation must be a unit quaternion [w, x, y, z] (norm within 0.01 of 1), "
     "got norm 1.41421"),
    ('type = "box"\nsize = [1.0, 1.0, 1.0]\nrotation = [1.0, 0.0, 0.0, 0.0]\nrpy_deg = [0.0, 0.0, 0.0]',
     "obstacle[0]: give rotation or rpy_deg, not both"),
    ('type = "box"\nsize = [1.0, 1.0, 1.0]\nposition = [1.0, 2.0]',
     "obstacle[0]: position must be a list of 3"),
    ('type = "mesh"', "obstacle[0]: file must be the path of an STL, OBJ or PLY mesh, got None"),
    ('type = "mesh"\nfile = "nothere.stl"', "nothere.stl': file not found"),
    ('type = "mesh"\nfile = "m.dae"', "m.dae': must be .stl, .obj or .ply, got '.dae'"),
    ('type = "mesh"\nfile = "broken.ply"', "broken.ply': cannot be read as a mesh (KeyError"),
    ('type = "mesh"\nfile = "truncated.stl"', "truncated.stl': the mesh is empty (no triangles)"),
    ('type = "mesh"\nfile = "open.stl"', "open.stl': the mesh is not a closed manifold surface"),
    ('type = "mesh"\nfile = "empty.obj"', "empty.obj': the mesh is empty (no triangles)"),
    ('type = "mesh"\nfile = "m.stl"\nscale = 0.0',
     "obstacle[0]: scale = 0 is out of range (allowed: (0, 10000])"),
])
def test_bad_obstacle_fields_are_refused_naming_file_and_field(tmp_path, obstacle, message):
    (tmp_path / "m.dae").write_text("x")
    (tmp_path / "broken.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                                         "end_header\n1\n")
    (tmp_path / "truncated.stl").write_bytes(b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0\n")
    box = trimesh.creation.box()
    box.export(tmp_path / "m.stl")
    trimesh.Trimesh(box.vertices, box.faces[:-1]).export(tmp_path / "open.stl")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    path = _scene_file(tmp_path, obstacle)
    with pytest.raises(ConfigError, match=re.escape(message)) as info:
        Scene.from_toml(path)
    assert str(path) in str(info.value)


def test_mixed_scene_round_trips_and_version_1_spheres_still_read(tmp_path):
    scene = load_scene(EXAMPLES / "phantom.toml")
    assert [o.kind for o in scene.obstacles] == ["mesh", "cylinder", "capsule"]
    (tmp_path / "again.toml").write_text(scene.to_toml())
    again = load_scene(tmp_path / "again.toml")  # the mesh file is stored as an absolute path
    q = np.array([[0.6, 0.9, 0.3, -0.4, 20.0]])
    np.testing.assert_allclose(again.clearance_of(ROBOT, q).per_obstacle,
                               scene.clearance_of(ROBOT, q).per_obstacle)
    case3 = load_scene("case3")
    assert all(o.kind == "sphere" for o in case3.obstacles) and case3.to_dict()["obstacle"][0] == {
        "type": "sphere", "center": [73.5, 73.0, 262.0], "radius": 10.0}


def test_exact_clearance_of_mixed_scene_matches_each_shape():
    scene = load_scene(EXAMPLES / "phantom.toml")
    q = np.array([[0.6, 0.9, 0.3, 0.9, 10.0], [1.0, 0.7, 0.4, 0.7, 30.0]])
    s = ROBOT.backbone_arc_lengths(12)
    pts = ROBOT.body_points(q, s)
    clr = scene.clearance_of_points(pts, s, 6.0)
    for k, ob in enumerate(scene.obstacles):
        sd = ob.axis_distances(pts[:, :-1].reshape(-1, 3), pts[:, 1:].reshape(-1, 3))[0].reshape(2, -1)
        np.testing.assert_allclose(clr.per_obstacle[:, k], sd.min(axis=1) - 6.0, atol=1e-9)
    # The nearest point's arc length puts the point back on the body.
    again = ROBOT.body_points(q[:, None], clr.closest_arc_length[..., None])[..., 0, :]
    np.testing.assert_allclose(again, clr.closest_point, atol=0.3)  # the chord sits within its sagitta
    fast = scene.geometry.gaps(pts, 6.0, exact=False)
    exact = scene.geometry.gaps(pts, 6.0)
    err = scene.geometry.grid.error_bound_mm
    assert np.all(fast.min(axis=1) <= exact.min(axis=1) + 1e-9)
    assert np.all(fast.min(axis=1) >= exact.min(axis=1) - 2 * err - 2.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["shelf", "elbow_pipe", "phantom"])
def test_a_plan_on_each_example_scene_is_certified_by_exact_distances(name):
    from tdcr_planner.planning.planner import plan

    scene = load_scene(EXAMPLES / f"{name}.toml")
    # A budget the search does not reach on a loaded machine: the same seed then gives the same plan.
    p = plan(ROBOT, scene, "code", rng=1, time_budget_s=120.0)
    assert p.certificate is not None and p.certificate.collision_free, p.certificate
    # Exact coal distances at dense instants agree: nothing below the certified bound.
    q = p.configurations
    w_dense = np.linspace(0, len(q) - 1, 4 * len(q))
    qd = np.array([q[int(i)] for i in w_dense])
    s = ROBOT.backbone_arc_lengths(20)
    gaps = scene.geometry.gaps(ROBOT.body_points(qd, s), 0.5 * ROBOT.outer_diameter)
    assert gaps.min() >= p.certificate.min_clearance_mm - 1e-9
    assert gaps.min() >= scene.clearance


def test_generated_shape_scenes_stay_feasible_by_their_motion(tmp_path):
    from tdcr_planner.campaign.generator import generate_scenes

    spheres = generate_scenes(ROBOT, "sparse", 1, rng=4)
    shapes = generate_scenes(ROBOT, "sparse", 1, rng=4, shapes=True)
    for plain, mixed in zip(spheres, shapes, strict=True):
        assert {o.kind for o in mixed.obstacles} <= {"box", "cylinder", "capsule"}
        # Each shape inside its sphere: the same motion is certified at least as far from them.
        cert_plain = certify(ROBOT, plain, plain.certificate_motion)
        cert_mixed = certify(ROBOT, mixed, mixed.certificate_motion)
        assert cert_mixed.collision_free and cert_mixed.min_clearance_mm >= cert_plain.min_clearance_mm - 0.05
        path = tmp_path / f"{mixed.name}.toml"
        path.write_text(mixed.to_toml())
        again = load_scene(path)
        np.testing.assert_allclose(again.obstacles[0].rotation, mixed.obstacles[0].rotation, atol=1e-12)


def test_collision_free_agrees_with_the_exact_clearance():
    scene = load_scene(EXAMPLES / "shelf.toml")
    rng = np.random.default_rng(2)
    q = np.column_stack([rng.uniform(0, 1.5, 300), rng.uniform(-np.pi, np.pi, 300), rng.uniform(0, 1.5, 300),
                         rng.uniform(-np.pi, np.pi, 300), rng.uniform(0, 60, 300)])
    free = scene.collision_free(ROBOT, q)
    exact = scene.clearance_of(ROBOT, q).minimum >= scene.clearance
    np.testing.assert_array_equal(free, exact)
    assert free.any() and not free.all()


@pytest.mark.parametrize(("make", "message"), [
    (lambda: Sphere([0, 0, 0], 5.0),
     r"sphere rotation must be 3x3 finite numbers, got 5.0 \(give the shape's dimensions by keyword"),
    (lambda: Sphere([0, 0], radius=1.0), r"sphere position must be 3 finite numbers, got \[0, 0\]"),
    (lambda: Sphere([0, 0, float("nan")], radius=1.0), r"sphere position must be 3 finite numbers"),
    (lambda: Sphere([0, 0, 0], radius=-1.0), r"sphere radius must be finite and > 0 mm, got -1.0"),
    (lambda: Box([0, 0, 0], size=[1, 2]), r"box size must be 3 finite numbers"),
    (lambda: Box([0, 0, 0], size=[1, 0, 1]), r"box size must be finite and > 0 mm"),
    (lambda: Cylinder([0, 0, 0], radius=1.0, length=float("inf")), r"cylinder length must be finite and > 0"),
    (lambda: Capsule([0, 0, 0], radius=1.0, length=-2.0), r"capsule length must be finite and >= 0 mm"),
    (lambda: Box([0, 0, 0], np.diag([1.0, 1.0, 2.0])), r"box rotation must be a rotation matrix"),
    (lambda: Box([0, 0, 0], np.diag([1.0, 1.0, -1.0])), r"box rotation must be a rotation matrix"),
])
def test_shapes_made_in_code_name_a_bad_argument(make, message):
    with pytest.raises(InputError, match=message):
        make()


def test_a_quaternion_written_to_three_decimals_is_normalised():
    # The file formats page's example: norm 1.00023, the rotation it rounds (45 degrees about x).
    box = obstacle_from_dict({"type": "box", "size": [1.0, 1.0, 1.0], "rotation": [0.924, 0.383, 0.0, 0.0]},
                             "obstacle[0]")
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    np.testing.assert_allclose(box.rotation, [[1, 0, 0], [0, c, -s], [0, s, c]], atol=2e-3)
    np.testing.assert_allclose(box.rotation @ box.rotation.T, np.eye(3), atol=1e-12)
