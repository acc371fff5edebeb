"""Make the example meshes with trimesh: `python examples/scenes/make_meshes.py` writes the STL files.

- ``elbow_pipe.stl``: a hollow pipe (inner radius 15 mm, wall 4 mm) with a straight leg along +x
  (its open end faces the robot), a 90-degree elbow of bend radius 30 mm, and a leg going up (+z).
  Vertices in the pipe's frame: the horizontal leg's axis is the x axis, its opening at x = 0.
- ``phantom.stl``: a bumpy ball (a 5,120-triangle icosphere of radius 12 mm with a deterministic
  +-1 mm ripple), an anatomy-like blob for the mesh benchmark and the mesh scene.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).parent


def tube(path: np.ndarray, r_in: float, r_out: float, sections: int = 48) -> trimesh.Trimesh:
    """A closed hollow tube (annular cross-section, annular end caps) along a polyline path (n, 3)."""
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    normal = np.cross(tangents[0], [0.0, 1.0, 0.0] if abs(tangents[0][1]) < 0.9 else [1.0, 0.0, 0.0])
    normal /= np.linalg.norm(normal)
    ang = np.linspace(0.0, 2 * np.pi, sections, endpoint=False)
    outer, inner = [], []
    for p, t in zip(path, tangents, strict=True):
        normal = normal - t * (normal @ t)  # parallel transport: no twist along the path
        normal /= np.linalg.norm(normal)
        binormal = np.cross(t, normal)
        ring = np.cos(ang)[:, None] * normal + np.sin(ang)[:, None] * binormal
        outer.append(p + r_out * ring)
        inner.append(p + r_in * ring)
    n = len(path)
    verts = np.concatenate([np.concatenate(outer), np.concatenate(inner)])
    off = n * sections
    faces = []
    for i in range(n - 1):
        for j in range(sections):
            a, b = i * sections + j, i * sections + (j + 1) % sections
            c, d = a + sections, b + sections
            faces += [[a, b, d], [a, d, c]]  # outer wall, facing out
            faces += [[off + a, off + d, off + b], [off + a, off + c, off + d]]  # inner wall, facing in
    for i, flip in ((0, False), (n - 1, True)):  # annular end caps
        for j in range(sections):
            a, b = i * sections + j, i * sections + (j + 1) % sections
            tri = [[a, off + a, off + b], [a, off + b, b]]
            faces += [t[::-1] for t in tri] if flip else tri
    mesh = trimesh.Trimesh(verts, np.array(faces), process=True)
    return mesh


def elbow_pipe() -> trimesh.Trimesh:
    bend = 30.0
    leg = np.linspace(0.0, 40.0, 9)
    straight = np.column_stack([leg, np.zeros_like(leg), np.zeros_like(leg)])
    a = np.linspace(0.0, np.pi / 2, 13)[1:]
    elbow = np.column_stack([40.0 + bend * np.sin(a), np.zeros_like(a), bend * (1 - np.cos(a))])
    up = np.linspace(0.0, 40.0, 9)[1:]
    rise = np.column_stack([np.full_like(up, 40.0 + bend), np.zeros_like(up), bend + up])
    return tube(np.concatenate([straight, elbow, rise]), 15.0, 19.0)


def phantom() -> trimesh.Trimesh:
    ball = trimesh.creation.icosphere(subdivisions=4, radius=12.0)
    v = ball.vertices
    ripple = 1.0 * np.sin(3 * np.arctan2(v[:, 1], v[:, 0])) * np.cos(2 * np.arccos(v[:, 2] / 12.0))
    ball.vertices = v * (1.0 + ripple / 12.0)[:, None]
    return ball


if __name__ == "__main__":
    for name, mesh in (("elbow_pipe", elbow_pipe()), ("phantom", phantom())):
        assert mesh.is_watertight and mesh.is_winding_consistent, name
        mesh.export(HERE / f"{name}.stl")
        print(f"{name}.stl: {len(mesh.faces)} triangles, volume {mesh.volume:.0f} mm^3")
