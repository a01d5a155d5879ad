"""The ostium proposal on a rough wall (issue 12, session 8): searched and measured on a denoised copy."""
import numpy as np

from laa_core.io.mesh import TriMesh
from laa_core.surface import clip_laa, measure_laa, propose_plane
from laa_core.surface.ostium import analysis_surface, assess_cut
from laa_core.surface.topology import taubin_smooth, vertex_normals


def _normal_noise(mesh, sigma, seed=0):
    """``mesh`` with each vertex moved along its normal by N(0, sigma) mm."""
    rng = np.random.default_rng(seed)
    return TriMesh(mesh.verts + vertex_normals(mesh) * rng.normal(0.0, sigma, mesh.n_verts)[:, None], mesh.faces)


def _sphere(r=20.0):
    from tests.core.surface.surface_shapes import capsule

    return capsule(r, 0.0)


def test_taubin_smoothing_removes_vertex_noise_and_keeps_the_size():
    ball = _sphere()
    noisy = _normal_noise(ball, 0.5)
    smooth = taubin_smooth(noisy, 20)
    r_noisy = np.linalg.norm(noisy.verts - noisy.verts.mean(axis=0), axis=1)
    r_smooth = np.linalg.norm(smooth.verts - smooth.verts.mean(axis=0), axis=1)
    assert np.std(r_noisy) > 0.3
    assert np.std(r_smooth) < 0.4 * np.std(r_noisy)  # the noise is gone ...
    assert abs(np.mean(r_smooth) - 20.0) < 0.3  # ... and the ball has not shrunk
    assert np.array_equal(smooth.faces, noisy.faces) and taubin_smooth(noisy, 0).verts is not noisy.verts


def test_only_a_rough_surface_that_is_not_coarse_is_smoothed():
    """A smooth wall is analysed as it is (smoothing it moved marginal decisions of clean
    atria both ways); a rough one is smoothed, unless its edges are longer than half the
    smoothing length (one pass would change its shape, not its noise: set 5's
    1,500-2,200-triangle atria)."""
    from tests.core.surface.surface_shapes import capsule

    fine = capsule(20.0, 30.0, n_theta=96, n_cap=24, n_len=40)
    coarse = capsule(20.0, 30.0, n_theta=16, n_cap=4, n_len=6)
    for clean in (fine, coarse):
        out = analysis_surface(clean)
        assert out.meta["analysis_passes"] == 0 and np.array_equal(out.verts, clean.verts)
    noisy = analysis_surface(_normal_noise(fine, 0.4))
    assert noisy.meta["roughness"] > 0.125 > analysis_surface(fine).meta["roughness"]
    assert noisy.meta["analysis_passes"] > 0
    assert analysis_surface(_normal_noise(coarse, 0.4)).meta["analysis_passes"] == 0


def test_a_right_cut_on_a_noisy_wall_is_kept():
    """0.4 mm of noise along the normals (a rough segmentation) notches every section's
    outline (solidity ~0.94 < 0.97 on the user's surface); the neck and the outline are judged
    on the denoised copy, so the right cut at the finger's junction is kept (it was refused)."""
    from tests.core.surface.surface_shapes import ball_with_finger

    from laa_core.surface import mask_to_mesh

    img, tip, axis = ball_with_finger(spacing=1.0)
    atrium = _normal_noise(mask_to_mesh(img), 0.4, seed=3)
    plane = propose_plane(atrium)
    assert abs(plane.normal @ axis) > np.cos(np.radians(15))
    assert 25.0 <= plane.origin @ axis <= 25.0 + 12.0
    m = measure_laa(clip_laa(atrium, plane), plane)
    assert m["ostium_solidity"] < 0.97  # the user's noisy outline ...
    assert plane.meta["outline_solidity"] >= 0.97  # ... is an oval on the denoised copy
    v = assess_cut(plane, m)
    assert not v["refused"], v["reason"]
    assert "smoothed" in plane.meta["reason"]  # the user is told the neck came from a smoothed copy
    assert "smoothed" not in propose_plane(mask_to_mesh(img)).meta["reason"]
