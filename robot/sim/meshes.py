"""Triangle meshes with metric texture coordinates for PyBullet visual shapes.

PyBullet's built-in box and cylinder shapes stretch one texture repeat over each face, so a
3 m wall and a 20 cm box would show bricks of different sizes. These meshes carry UVs in
metres divided by the texture's physical size instead; the Tiny renderer wraps them.
"""

from __future__ import annotations

import math

import numpy as np

Mesh = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(vertices (N, 3), indices (M,), uvs (N, 2), normals (N, 3))``."""


def box_mesh(size: tuple[float, float, float], tex_m: float) -> Mesh:
    """Axis-aligned box of ``size`` (x, y, z) centred on the origin, UVs in ``tex_m`` units."""
    hx, hy, hz = (s / 2 for s in size)
    verts, uvs, norms, idx = [], [], [], []
    # (normal, u axis, v axis) per face; corners at centre + normal*h +- u*hu +- v*hv.
    faces = [
        ((1, 0, 0), (0, 1, 0), (0, 0, 1)), ((-1, 0, 0), (0, -1, 0), (0, 0, 1)),
        ((0, 1, 0), (-1, 0, 0), (0, 0, 1)), ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
        ((0, 0, 1), (1, 0, 0), (0, 1, 0)), ((0, 0, -1), (-1, 0, 0), (0, 1, 0)),
    ]
    half = np.array([hx, hy, hz])
    for n, u, v in faces:
        n, u, v = (np.array(a, float) for a in (n, u, v))
        hu, hv = float(np.abs(u) @ half), float(np.abs(v) @ half)
        c = n * half
        base = len(verts)
        for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            verts.append(c + su * hu * u + sv * hv * v)
            uvs.append(((su * hu) / tex_m, (sv * hv) / tex_m))
            norms.append(n)
        idx += [base, base + 1, base + 2, base, base + 2, base + 3]
    return (np.array(verts), np.array(idx, np.int32), np.array(uvs), np.array(norms))


def cylinder_mesh(diameter: float, height: float, tex_m: float, segments: int = 24) -> Mesh:
    """Upright cylinder centred on the origin, side UVs by arc length, flat caps."""
    r, hz = diameter / 2, height / 2
    verts, uvs, norms, idx = [], [], [], []
    for k in range(segments + 1):
        a = 2 * math.pi * k / segments
        c, s = math.cos(a), math.sin(a)
        for z in (-hz, hz):
            verts.append((r * c, r * s, z))
            uvs.append((r * a / tex_m, z / tex_m))
            norms.append((c, s, 0.0))
    for k in range(segments):
        a, b = 2 * k, 2 * k + 2
        idx += [a, b, b + 1, a, b + 1, a + 1]
    for z, nz in ((hz, 1.0), (-hz, -1.0)):
        centre = len(verts)
        verts.append((0.0, 0.0, z))
        uvs.append((0.0, 0.0))
        norms.append((0.0, 0.0, nz))
        for k in range(segments):
            a = 2 * math.pi * k / segments
            verts.append((r * math.cos(a), r * math.sin(a), z))
            uvs.append((r * math.cos(a) / tex_m, r * math.sin(a) / tex_m))
            norms.append((0.0, 0.0, nz))
        for k in range(segments):
            i, j = centre + 1 + k, centre + 1 + (k + 1) % segments
            idx += [centre, i, j] if nz > 0 else [centre, j, i]
    return (np.array(verts, float), np.array(idx, np.int32), np.array(uvs), np.array(norms))


def grid_mesh(xs: np.ndarray, ys: np.ndarray, z: np.ndarray, tex_m: float) -> Mesh:
    """Height field over the grid ``xs`` (nx,) x ``ys`` (ny,) with heights ``z`` (nx, ny)."""
    nx, ny = len(xs), len(ys)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    verts = np.stack([X, Y, z], axis=-1).reshape(-1, 3)
    uvs = np.stack([X, Y], axis=-1).reshape(-1, 2) / tex_m
    # Normals from central differences of the height field.
    dzdx = np.gradient(z, xs, axis=0)
    dzdy = np.gradient(z, ys, axis=1)
    n = np.stack([-dzdx, -dzdy, np.ones_like(z)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    a = (i * ny + j).ravel()
    b, c, d = a + 1, a + ny, a + ny + 1
    idx = np.stack([a, c, b, b, c, d], axis=-1).ravel().astype(np.int32)
    return verts, idx, uvs, n.reshape(-1, 3)
