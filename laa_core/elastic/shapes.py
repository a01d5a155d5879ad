"""Small analytic meshes for tests and benchmarks of the elastic engine (numpy, mm)."""
from __future__ import annotations

import numpy as np


def icosphere(subdivisions: int = 3, radius: float = 1.0):
    """A sphere of the given radius (mm): verts (n, 3), faces (f, 3), outward normals."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    verts = list(v / np.linalg.norm(v, axis=1, keepdims=True))
    for _ in range(subdivisions):
        cache, nf = {}, []

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                p = verts[a] + verts[b]
                verts.append(p / np.linalg.norm(p))
                cache[key] = len(verts) - 1
            return cache[key]

        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        f = np.array(nf)
    return np.array(verts) * radius, f.astype(np.int64)


def grid_plane(nx: int = 10, ny: int = 10, size: float = 1.0, jitter: float = 0.0, seed: int = 0):
    """A flat square [0, size]^2 in the z = 0 plane, triangulated: verts (n, 3), faces (f, 3)."""
    x, y = np.meshgrid(np.linspace(0, size, nx), np.linspace(0, size, ny), indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    if jitter:
        rng = np.random.default_rng(seed)
        inner = (x.ravel() > 0) & (x.ravel() < size) & (y.ravel() > 0) & (y.ravel() < size)
        verts[inner, :2] += rng.uniform(-jitter, jitter, (inner.sum(), 2)) * size / (nx - 1)
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return verts, faces.astype(np.int64)


def tube(n_around: int = 16, n_along: int = 12, radius: float = 5.0, length: float = 30.0,
         bend: float = 0.0, closed_tip: bool = True):
    """An open-ended tube along z (mm), optionally bent in the x-z plane and capped at the tip.

    ``bend``: total bending angle in radians (the axis follows a circular arc). The base
    ring (z = 0) stays open, like an LAA's ostium. Returns verts (n, 3), faces (f, 3).
    """
    th = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    s = np.linspace(0, 1, n_along)
    rings = []
    for k, sk in enumerate(s):
        r = radius * (1 - 0.35 * sk ** 2)
        if bend == 0:
            centre, tang, nrm = np.array([0, 0, length * sk]), np.array([0, 0, 1.0]), np.array([1.0, 0, 0])
        else:
            R = length / bend
            a = bend * sk
            centre = np.array([R * (1 - np.cos(a)), 0, R * np.sin(a)])
            tang = np.array([np.sin(a), 0, np.cos(a)])
            nrm = np.array([np.cos(a), 0, -np.sin(a)])
        bin_ = np.cross(tang, nrm)
        rings.append(centre + r * (np.cos(th)[:, None] * nrm + np.sin(th)[:, None] * bin_))
    verts = np.concatenate(rings)
    faces = []
    for k in range(n_along - 1):
        for j in range(n_around):
            a, b = k * n_around + j, k * n_around + (j + 1) % n_around
            c, d = a + n_around, b + n_around
            faces += [[a, b, d], [a, d, c]]
    if closed_tip:
        tip_centre = rings[-1].mean(0)
        ax = tang * radius * 0.5
        verts = np.vstack([verts, tip_centre + ax])
        t = len(verts) - 1
        base = (n_along - 1) * n_around
        for j in range(n_around):
            faces.append([base + j, base + (j + 1) % n_around, t])
    return verts, np.array(faces, dtype=np.int64)


# ----------------------------------------------------------------------------- known correspondence
def capsule(radius: float = 9.0, length: float = 60.0, edge: float = 2.5):
    """An LAA-sized open capsule along +z (mm): a cylinder of ``radius`` closed by a hemisphere.

    The base ring (z = 0) is open, like an ostium; the tip of the hemisphere is at
    z = ``length``. About ``edge`` mm between neighbouring vertices. Returns verts (n, 3),
    faces (f, 3), normals outward.
    """
    n_around = max(int(round(2 * np.pi * radius / edge)), 8)
    cyl = length - radius
    n_cyl = max(int(round(cyl / edge)), 1)
    n_cap = max(int(round(0.5 * np.pi * radius / edge)), 2)
    th = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    rings = [np.stack([radius * np.cos(th), radius * np.sin(th), np.full(n_around, cyl * k / n_cyl)], 1)
             for k in range(n_cyl + 1)]
    for k in range(1, n_cap):
        a = 0.5 * np.pi * k / n_cap
        off = (k % 2) * np.pi / n_around  # stagger the cap rings a little: better triangles
        rings.append(np.stack([radius * np.cos(a) * np.cos(th + off), radius * np.cos(a) * np.sin(th + off),
                               np.full(n_around, cyl + radius * np.sin(a))], 1))
    verts = np.concatenate(rings + [np.array([[0.0, 0.0, length]])])
    faces = []
    for k in range(len(rings) - 1):
        for j in range(n_around):
            a, b = k * n_around + j, k * n_around + (j + 1) % n_around
            faces += [[a, b, b + n_around], [a, b + n_around, a + n_around]]
    tip, base = len(verts) - 1, (len(rings) - 1) * n_around
    faces += [[base + j, base + (j + 1) % n_around, tip] for j in range(n_around)]
    return verts, np.array(faces, dtype=np.int64)


def bend_map(verts: np.ndarray, angle: float, length: float, start: float = 0.0) -> np.ndarray:
    """Bend the z axis (from z = ``start`` over ``length`` mm) into a circular arc of ``angle`` rad.

    A point (x, y, z) with the axis at arc length z goes to the arc point plus x along the
    arc's normal and y unchanged (in the x-z plane; x > 0 is the inside of the bend).
    Beyond the bent section the shape continues straight along the arc's end tangent.
    Smooth and length-preserving along the axis for x = 0.
    """
    v = np.asarray(verts, float)
    if angle == 0:
        return v.copy()
    R = length / angle
    s = np.clip(v[:, 2] - start, 0, length)
    rest = v[:, 2] - start - s  # > 0 beyond the bend, < 0 before it
    a = s / R
    centre = np.stack([R * (1 - np.cos(a)), np.zeros_like(a), start + R * np.sin(a)], 1)
    tang = np.stack([np.sin(a), np.zeros_like(a), np.cos(a)], 1)
    nrm = np.stack([-np.cos(a), np.zeros_like(a), np.sin(a)], 1)
    out = centre + rest[:, None] * tang - v[:, :1] * nrm
    out[:, 1] = v[:, 1]
    return out


def twist_map(verts: np.ndarray, angle: float, length: float) -> np.ndarray:
    """Rotate each cross-section z = c about the z axis by ``angle`` x clip(c / length, 0, 1) rad."""
    v = np.asarray(verts, float)
    a = angle * np.clip(v[:, 2] / length, 0, 1)
    c, s = np.cos(a), np.sin(a)
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]], 1)


def stretch_map(verts: np.ndarray, factor: float, length: float) -> np.ndarray:
    """Stretch along z, smoothly more at the tip: z -> z (1 + (factor - 1) (z / length)), x, y kept."""
    v = np.asarray(verts, float).copy()
    zn = np.clip(v[:, 2] / length, 0, None)
    v[:, 2] = v[:, 2] * (1 + (factor - 1) * zn)
    return v


def lobe_map(verts: np.ndarray, centre, height: float, width: float) -> np.ndarray:
    """Grow a smooth lobe: push points radially away from the z axis by a Gaussian bump.

    centre (3,) mm: where the bump is highest; height mm; width mm (Gaussian radius).
    """
    v = np.asarray(verts, float)
    c = np.asarray(centre, float)
    bump = height * np.exp(-((v - c) ** 2).sum(1) / width**2)
    radial = v.copy()
    radial[:, 2] = 0
    radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
    return v + bump[:, None] * radial


def smooth_warp(verts: np.ndarray, amplitude: float, scale: float, seed: int = 0) -> np.ndarray:
    """A smooth, seeded non-rigid map R^3 -> R^3: v + amplitude * (a sum of 3 random sine waves).

    Wavelength about ``scale`` mm; the displacement is at most ``amplitude`` mm per axis. A
    diffeomorphism when amplitude * 2π / scale < 1.
    """
    rng = np.random.default_rng(seed)
    v = np.asarray(verts, float)
    out = v.copy()
    for _ in range(3):
        k = rng.normal(size=3)
        k *= 2 * np.pi / scale / np.linalg.norm(k)
        phase = rng.uniform(0, 2 * np.pi)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        out += (amplitude / 3) * np.sin(v @ k + phase)[:, None] * d
    return out
