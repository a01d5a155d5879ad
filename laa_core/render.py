"""Off-screen rendering of LAA meshes (reports, self-check): thumbnails and three-view images.

No Qt and no X server: VTK renders through EGL (Mesa llvmpipe on a headless
machine). When there is no ``DISPLAY`` this module sets
``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` before VTK is first imported
(call :func:`ensure_offscreen` early if something else imports VTK first).

LAAs come in arbitrary orientations, so each mesh is shown in its own
*canonical frame*: z from the ostium centre (the centroid of the largest
boundary loop; the mesh centroid if closed) towards the mesh centroid (the
appendage's axis), x the main principal direction orthogonal to z (sign
fixed by the third moment), y = z × x. Views (camera direction in that frame):

* ``front``: looks along +y, slightly from below (the x–z plane, appendage
  pointing up, the ostium contour visible as a thin ellipse),
* ``side``: looks along −x, slightly from below (the y–z plane),
* ``ostium``: looks along +z from the atrium side, into the opening,
* ``iso``: oblique from slightly below (the ostium rim visible), for thumbnails.

Images are (h, w, 3) uint8 arrays of a fixed size, white background.
"""
from __future__ import annotations

import os

import numpy as np

from laa_core.io.mesh import TriMesh

VIEWS = {
    #          camera direction (from focal point towards camera), view-up
    "front": (np.array([0.0, -1.0, -0.3]), np.array([0.0, 0.0, 1.0])),
    "side": (np.array([1.0, 0.0, -0.3]), np.array([0.0, 0.0, 1.0])),
    "ostium": (np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0])),
    "iso": (np.array([0.55, -0.75, -0.3]), np.array([0.0, 0.0, 1.0])),
}
OSTIUM_COLOR = (0.85, 0.1, 0.1)


class RenderError(RuntimeError):
    """Off-screen rendering is not available (no EGL/OSMesa): says how to fix it."""


def ensure_offscreen() -> None:
    """Select VTK's EGL window when there is no display (must run before VTK is imported)."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def _ostium_loop(mesh: TriMesh) -> np.ndarray | None:
    """Vertex indices of the largest boundary loop (the ostium), or None for a closed mesh."""
    from laa_core.io.mesh_check import boundary_loops

    loops = boundary_loops(mesh)
    if not loops:
        return None
    return max(loops, key=len)


def canonical_frame(mesh: TriMesh) -> tuple[np.ndarray, np.ndarray]:
    """``(origin (3,), R (3, 3))`` with rows of R the canonical x, y, z axes (see module doc)."""
    v = mesh.verts
    c = v.mean(axis=0)
    loop = _ostium_loop(mesh)
    o = v[loop].mean(axis=0) if loop is not None else c
    z = c - o
    if np.linalg.norm(z) < 1e-9 * (np.ptp(v, axis=0).max() + 1e-300):
        w, U = np.linalg.eigh(np.cov((v - c).T))
        z = U[:, 0]
    z = z / np.linalg.norm(z)
    q = (v - c) - np.outer((v - c) @ z, z)
    w, U = np.linalg.eigh(q.T @ q)
    x = U[:, -1] - (U[:, -1] @ z) * z
    x /= np.linalg.norm(x)
    if np.sum(((v - c) @ x) ** 3) < 0:
        x = -x
    y = np.cross(z, x)
    return c, np.vstack([x, y, z])


def _to_frame(mesh: TriMesh) -> TriMesh:
    c, R = canonical_frame(mesh)
    return TriMesh((mesh.verts - c) @ R.T, mesh.faces)


class OffscreenRenderer:
    """One off-screen VTK window reused for many images of the same size (creating a window
    costs far more than drawing a small mesh). Use as a context manager; always closed.

    ``size``: (w, h) pixels. :meth:`render` takes the arguments of :func:`render_mesh`.
    """

    def __init__(self, size=(240, 240)):
        ensure_offscreen()
        import pyvista as pv

        self.size = (int(size[0]), int(size[1]))
        try:
            self._pl = pv.Plotter(off_screen=True, window_size=self.size)
        except Exception as exc:  # noqa: BLE001 - VTK raises various types here
            raise RenderError(f"off-screen rendering is not available ({exc}); install EGL "
                              "(libegl1, libgl1-mesa-dri) or set VTK_DEFAULT_OPENGL_WINDOW") from None
        self._pl.set_background("white")
        self._actors = []
        # pyvista treats a window's first screenshot specially (camera set-up): take it now, so
        # every image comes from the same state and a reused window gives what a new one gives
        self._pl.screenshot(return_img=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        if self._pl is not None:
            self._pl.close()
            self._pl = None

    def render(self, mesh: TriMesh, view: str = "iso", color=(0.75, 0.55, 0.45), show_ostium: bool = True,
               canonical: bool = True, zoom: float = 1.0) -> np.ndarray:
        import pyvista as pv

        if view not in VIEWS:
            raise ValueError(f"unknown view {view!r}; use one of {', '.join(VIEWS)}")
        if mesh.n_faces < 1:
            raise ValueError("cannot render a mesh without faces")
        pl = self._pl
        for actor in self._actors:           # remove only what we added (keeps the light kit)
            pl.remove_actor(actor, render=False)
        self._actors = []
        m = _to_frame(mesh) if canonical else mesh
        direction, up = VIEWS[view]
        w = self.size[0]
        self._actors.append(pl.add_mesh(m.to_pyvista(), color=color, smooth_shading=True, specular=0.25,
                                        ambient=0.15, show_scalar_bar=False, reset_camera=False))
        if show_ostium:
            loop = _ostium_loop(m)
            if loop is not None:
                pts = m.verts[np.append(loop, loop[0])]
                self._actors.append(pl.add_mesh(pv.lines_from_points(pts), color=OSTIUM_COLOR,
                                                line_width=max(2, w // 90), render_lines_as_tubes=False,
                                                reset_camera=False))
        centre = m.verts.mean(axis=0)
        radius = float(np.linalg.norm(m.verts - centre, axis=1).max())
        d = direction / np.linalg.norm(direction)
        pl.camera.focal_point = tuple(centre)
        pl.camera.position = tuple(centre + d * radius * 4.0)
        pl.camera.up = tuple(up)
        pl.camera.view_angle = 30.0          # Zoom() below changes it: reset for a reused window
        pl.reset_camera()
        pl.camera.zoom(1.15 * zoom)
        img = pl.screenshot(return_img=True)
        return np.ascontiguousarray(np.asarray(img)[..., :3], dtype=np.uint8)


def render_mesh(mesh: TriMesh, view: str = "iso", size=(240, 240), color=(0.75, 0.55, 0.45),
                show_ostium: bool = True, canonical: bool = True, zoom: float = 1.0) -> np.ndarray:
    """Render ``mesh`` off screen. Returns an (h, w, 3) uint8 image (``size`` = (w, h) pixels).

    ``view``: one of :data:`VIEWS`. ``show_ostium`` draws the largest boundary
    loop as a red line. ``canonical`` renders in the mesh's canonical frame.
    """
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}; use one of {', '.join(VIEWS)}")
    with OffscreenRenderer(size) as r:
        return r.render(mesh, view=view, color=color, show_ostium=show_ostium, canonical=canonical, zoom=zoom)


def render_views(mesh: TriMesh, views=("front", "side", "ostium"), size=(300, 300), **kw) -> list[np.ndarray]:
    """The same mesh from several views: a list of (h, w, 3) uint8 images."""
    with OffscreenRenderer(size) as r:
        return [r.render(mesh, view=v, **kw) for v in views]


def thumbnails(meshes, size: int = 160, colors=None, **kw) -> list[np.ndarray]:
    """Thumbnails of many meshes through one window: a list of (size, size, 3) uint8 images.
    ``colors``: one RGB tuple per mesh (default the LAA colour)."""
    meshes = list(meshes)
    colors = list(colors) if colors is not None else [(0.75, 0.55, 0.45)] * len(meshes)
    if not meshes:
        return []
    with OffscreenRenderer((size, size)) as r:
        return [r.render(m, view="iso", color=c, **kw) for m, c in zip(meshes, colors)]


def thumbnail(mesh: TriMesh, size: int = 160, color=(0.75, 0.55, 0.45), **kw) -> np.ndarray:
    """A square ``size``×``size`` oblique rendering with the ostium drawn: (size, size, 3) uint8."""
    return render_mesh(mesh, view="iso", size=(size, size), color=color, **kw)


def image_variance(img: np.ndarray) -> float:
    """Pixel variance of an image (a blank render has ~0): for not-blank checks."""
    return float(np.asarray(img, dtype=np.float64).var())


def render_atrium_plane(atrium: TriMesh, laa: TriMesh, origin, normal, size=(420, 340),
                        laa_color=(0.85, 0.45, 0.3)) -> np.ndarray:
    """The atrium (translucent grey) with the LAA in colour and the ostium plane as a
    translucent disc, seen from the side of the plane (its normal at right angles to the view)
    so the plane reads as where the LAA was cut. ``origin``/``normal``: the plane (mm).
    Returns an (h, w, 3) uint8 image; ``size`` = (w, h)."""
    import pyvista as pv

    ensure_offscreen()
    o = np.asarray(origin, dtype=float)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    with OffscreenRenderer(size) as r:
        pl = r._pl
        pl.add_mesh(atrium.to_pyvista(), color=(0.78, 0.78, 0.8), opacity=0.35, smooth_shading=True)
        pl.add_mesh(laa.to_pyvista(), color=laa_color, smooth_shading=True, specular=0.2)
        radius = 0.75 * float(np.ptp(laa.verts, axis=0).max())
        disc = pv.Disc(center=tuple(o), inner=0.0, outer=radius, normal=tuple(n), c_res=48)
        pl.add_mesh(disc, color=(0.05, 0.35, 0.95), opacity=0.6)
        c = 0.5 * (atrium.verts.mean(axis=0) + laa.verts.mean(axis=0))
        side = np.cross(n, [0.0, 0.0, 1.0])
        if np.linalg.norm(side) < 1e-6:
            side = np.cross(n, [0.0, 1.0, 0.0])
        side /= np.linalg.norm(side)
        view = 0.7 * side + 0.5 * n              # oblique: the disc reads as an ellipse
        extent = float(np.linalg.norm(np.ptp(atrium.verts, axis=0)))
        pl.camera.focal_point = tuple(c)
        pl.camera.position = tuple(c + view / np.linalg.norm(view) * extent * 2.2)
        pl.camera.up = tuple(n if abs(n[2]) < 0.9 else np.array([0.0, 1.0, 0.0]))
        pl.reset_camera()
        pl.camera.zoom(1.2)
        img = pl.screenshot(return_img=True)
    return np.ascontiguousarray(np.asarray(img)[..., :3], dtype=np.uint8)
