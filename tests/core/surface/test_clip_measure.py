"""clip_laa and measure_laa on an analytic capsule; bad planes give ClipError."""
import numpy as np
import pytest

from laa_core.io.mesh_check import boundary_loops
from laa_core.surface import ClipError, Plane, clip_laa, measure_laa
from laa_core.surface.measure import feret_diameters
from laa_core.surface.topology import edge_counts

from tests.core.surface.surface_shapes import capsule, revolve, torus

R, L = 8.0, 60.0


@pytest.fixture(scope="module")
def tube():
    return capsule(R, L, n_theta=128)


@pytest.fixture(scope="module")
def clipped(tube):
    plane = Plane([0, 0, 40.0], [0, 0, 1])
    return clip_laa(tube, plane), plane


def test_clip_is_open_with_one_planar_ostium_loop(clipped):
    laa, plane = clipped
    loops = boundary_loops(laa)
    assert len(loops) == 1
    _, counts = edge_counts(laa.faces)
    assert counts.max() == 2  # manifold
    assert np.abs(plane.signed_distance(laa.verts[loops[0]])).max() < 1e-6
    assert plane.signed_distance(laa.verts).min() > -1e-6
    # Re-meshed to about the default edge (~0.7 mm for this size).
    e, _ = edge_counts(laa.faces)
    mean_edge = np.linalg.norm(laa.verts[e[:, 0]] - laa.verts[e[:, 1]], axis=1).mean()
    assert 0.4 < mean_edge < 1.3
    assert laa.meta["plane"]["normal"] == [0.0, 0.0, 1.0]
    mesh_check = pytest.importorskip("laa_core.io.mesh_check")
    _, report = mesh_check.check_mesh(laa, repair=False)
    assert report.ok, report.problems
    assert report.n_boundary_loops == 1 and report.n_components == 1


def test_measurements_match_the_analytic_capsule(clipped):
    laa, plane = clipped
    m = measure_laa(laa, plane)
    assert m["ostium_area_mm2"] == pytest.approx(np.pi * R ** 2, rel=0.01)
    assert m["ostium_perimeter_mm"] == pytest.approx(2 * np.pi * R, rel=0.01)
    assert m["ostium_dmin_mm"] == pytest.approx(2 * R, rel=0.01)
    assert m["ostium_dmax_mm"] == pytest.approx(2 * R, rel=0.01)
    assert m["depth_mm"] == pytest.approx(L - 40 + R, rel=0.01)
    vol = np.pi * R ** 2 * (L - 40) + 2 / 3 * np.pi * R ** 3
    assert m["volume_ml"] == pytest.approx(vol / 1000, rel=0.01)
    np.testing.assert_allclose(m["ostium_center"], [0, 0, 40], atol=1e-6)


def test_tilted_plane_gives_an_ellipse(tube):
    a = np.radians(30)
    plane = Plane([0, 0, 30.0], [0, np.sin(a), np.cos(a)])
    m = measure_laa(clip_laa(tube, plane), plane)
    assert m["ostium_dmin_mm"] == pytest.approx(2 * R, rel=0.01)
    assert m["ostium_dmax_mm"] == pytest.approx(2 * R / np.cos(a), rel=0.01)
    assert m["ostium_area_mm2"] == pytest.approx(np.pi * R * R / np.cos(a), rel=0.01)


def test_feret_of_a_rectangle():
    sq = np.array([[0, 0], [4, 0], [4, 2], [0, 2.0]])
    dmin, dmax = feret_diameters(sq)
    assert dmin == pytest.approx(2.0) and dmax == pytest.approx(np.hypot(4, 2))


def test_only_the_part_at_the_origin_is_kept():
    # Two lobes (a dumbbell along z) both crossing z = 10 would be on the plane's side;
    # a U shape: the plane z=0 cuts both arms, only the arm holding the origin is kept.
    t = np.linspace(0, 1, 80)
    z = -30 + 60 * t
    rho = 6 * np.sqrt(np.clip(1 - ((z) / 30) ** 2, 0, None))
    rho[0] = rho[-1] = 0
    arm = revolve(z, rho, 64)
    other = arm.copy()
    other.verts[:, 0] += 40
    from laa_core.io.mesh import TriMesh

    both = TriMesh(np.vstack([arm.verts, other.verts]),
                   np.vstack([arm.faces, other.faces + arm.n_verts]))
    plane = Plane([40, 0, 5.0], [0, 0, 1])
    laa = clip_laa(both, plane, remesh=False)
    assert laa.verts[:, 0].min() > 30  # only the second arm


def test_bad_planes_raise_clear_errors(tube):
    with pytest.raises(ClipError, match="misses the atrium"):
        clip_laa(tube, Plane([0, 0, 200.0], [0, 0, 1]))
    with pytest.raises(ClipError, match="flip it"):
        clip_laa(tube, Plane([0, 0, 50.0], [0, 0, -1]))
    with pytest.raises(ClipError, match="grazes"):
        clip_laa(tube, Plane([0, 0, L + R - 0.05], [0, 0, 1]))
    with pytest.raises(ClipError, match="from the nearest cut contour"):
        clip_laa(tube, Plane([60, 0, 40.0], [0, 0, 1]))
    with pytest.raises(ClipError, match="zero vector"):
        Plane([0, 0, 0], [0, 0, 0])
    with pytest.raises(ClipError, match="NaN"):
        Plane([0, np.nan, 0], [0, 0, 1])
    with pytest.raises(ClipError, match="no opening"):
        measure_laa(tube, Plane([0, 0, 40.0], [0, 0, 1]))


def test_plane_roundtrip_dict():
    p = Plane([1, 2, 3], [0, 0, 2], "user")
    q = Plane.from_dict(p.to_dict())
    np.testing.assert_allclose(q.normal, [0, 0, 1])
    assert q.source == "user"
    with pytest.raises(ClipError, match="lacks"):
        Plane.from_dict({"origin": [0, 0, 0]})


def test_surface_with_a_handle_falls_back_and_caps_the_extra_opening():
    """On a torus the contour at the origin does not separate anything (an LAA fused to the
    atrium at its tip looks like this): the half-space piece is kept, its other opening capped."""
    from laa_core.io.mesh_check import signed_volume

    ring, tube, c = 30.0, 8.0, 10.0
    mesh = torus(ring, tube)
    assert signed_volume(mesh) > 0
    plane = Plane([np.sqrt(ring ** 2 - c ** 2), c, 0], [0, 1, 0])
    laa = clip_laa(mesh, plane, remesh=False)
    assert len(boundary_loops(laa)) == 1
    assert laa.meta["warnings"] and "extra opening" in laa.meta["warnings"][0]
    assert laa.verts[:, 1].min() > c - 1e-6
    m = measure_laa(laa, plane)
    assert m["ostium_area_mm2"] == pytest.approx(np.pi * tube ** 2 / np.cos(np.arcsin(c / ring)), rel=0.03)
