"""Analytic test shapes (closed surfaces of revolution about the z axis), mm."""
from __future__ import annotations

import numpy as np

from laa_core.io.mesh import TriMesh


def revolve(z: np.ndarray, rho: np.ndarray, n_theta: int = 96) -> TriMesh:
    """Closed surface of revolution of the profile (z[i], rho[i]) about the z axis.

    The profile runs from a pole (rho[0] == 0) to a pole (rho[-1] == 0); faces point outward
    when z increases along the profile.
    """
    th = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    rings = [(i, zz, rr) for i, (zz, rr) in enumerate(zip(z, rho)) if 0 < i < len(z) - 1]
    verts = [np.array([0.0, 0.0, z[0]])]
    for _, zz, rr in rings:
        verts.append(np.stack([rr * np.cos(th), rr * np.sin(th), np.full(n_theta, zz)], axis=1))
    verts.append(np.array([0.0, 0.0, z[-1]]))
    verts = np.vstack(verts)
    nr = len(rings)
    ring = lambda k: 1 + k * n_theta + np.arange(n_theta)  # noqa: E731
    faces = []
    a = ring(0)
    faces.append(np.stack([np.zeros(n_theta, int), np.roll(a, -1), a], axis=1))
    for k in range(nr - 1):
        a, b = ring(k), ring(k + 1)
        faces.append(np.stack([a, np.roll(a, -1), b], axis=1))
        faces.append(np.stack([np.roll(a, -1), np.roll(b, -1), b], axis=1))
    top = len(verts) - 1
    a = ring(nr - 1)
    faces.append(np.stack([a, np.roll(a, -1), np.full(n_theta, top)], axis=1))
    return TriMesh(verts, np.vstack(faces))


def capsule(r: float, length: float, n_theta: int = 96, n_cap: int = 24, n_len: int = 40) -> TriMesh:
    """A cylinder of radius ``r`` from z=0 to z=length, closed by hemispheres at both ends."""
    a = np.linspace(-np.pi / 2, 0, n_cap)
    z = list(r * np.sin(a)); rho = list(r * np.cos(a))
    zl = np.linspace(0, length, n_len)[1:]
    z += list(zl); rho += [r] * len(zl)
    a = np.linspace(0, np.pi / 2, n_cap)[1:]
    z += list(length + r * np.sin(a)); rho += list(r * np.cos(a))
    rho[0] = rho[-1] = 0.0
    return revolve(np.array(z), np.array(rho), n_theta)


def ball_with_finger(r_ball=25.0, r_finger=8.0, length=35.0, spacing=1.0, axis=(0.6, -0.8, 0.0), r_base=None):
    """A label image (SimpleITK, label 1) of a ball (centre 0, radius ``r_ball`` mm) with a
    capped cylinder ("finger", radius ``r_finger``) sticking out ``length`` mm beyond the
    ball's surface along unit ``axis``; with ``r_base`` (mm) a capped cone instead, its radius
    ``r_base`` at the ball's surface and ``r_finger`` at the tip. ``spacing``: the voxel size
    (mm), one number or ``(sx, sy, sz)`` (a thick-slice grid). Returns ``(image, tip (3,), axis (3,))``."""
    import SimpleITK as sitk

    a = np.asarray(axis, float)
    a /= np.linalg.norm(a)
    half = r_ball + length + r_finger + 4
    sp = np.broadcast_to(np.asarray(spacing, float), (3,))
    gx, gy, gz = (-half + s * np.arange(int(np.ceil(2 * half / s))) for s in sp)
    z, y, x = np.meshgrid(gz, gy, gx, indexing="ij")
    p = np.stack([x, y, z], -1)
    ball = np.linalg.norm(p, axis=-1) <= r_ball
    t = np.clip(p @ a, 0, r_ball + length)
    r = r_finger if r_base is None else r_base + (r_finger - r_base) * np.clip((t - r_ball) / length, 0.0, 1.0)
    finger = np.linalg.norm(p - t[..., None] * a, axis=-1) <= r
    img = sitk.GetImageFromArray((ball | finger).astype(np.uint8))
    img.SetSpacing(tuple(float(s) for s in sp))
    img.SetOrigin((float(gx[0]), float(gy[0]), float(gz[0])))
    return img, (r_ball + length + r_finger) * a, a


def torus(ring=30.0, tube=8.0, n_ring=120, n_tube=40):
    """A closed torus around the z axis (genus 1): ring radius ``ring``, tube radius ``tube`` mm."""
    u = np.linspace(0, 2 * np.pi, n_ring, endpoint=False)
    v = np.linspace(0, 2 * np.pi, n_tube, endpoint=False)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    verts = np.stack([(ring + tube * np.cos(vv)) * np.cos(uu), (ring + tube * np.cos(vv)) * np.sin(uu),
                      tube * np.sin(vv)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n_ring), np.arange(n_tube), indexing="ij")
    a = i * n_tube + j
    b = ((i + 1) % n_ring) * n_tube + j
    c = ((i + 1) % n_ring) * n_tube + (j + 1) % n_tube
    d = i * n_tube + (j + 1) % n_tube
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return TriMesh(verts, faces)
