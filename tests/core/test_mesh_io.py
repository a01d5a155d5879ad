import numpy as np
import pytest

from laa_core.io.mesh import MeshError, TriMesh, load_mesh, save_mesh


def _tetra():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return TriMesh(v, f)


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".obj", ".vtk", ".vtp", ".off"])
def test_round_trip_keeps_area(tmp_path, suffix):
    m = _tetra()
    out = save_mesh(m, tmp_path / f"t{suffix}")
    back = load_mesh(out)
    assert back.n_faces == 4
    assert back.area == pytest.approx(m.area, rel=1e-5)


def test_corrupt_file_is_a_clear_error(tmp_path):
    p = tmp_path / "broken.ply"
    p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    with pytest.raises(MeshError, match="broken.ply"):
        load_mesh(p)


def test_unknown_suffix(tmp_path):
    p = tmp_path / "a.xyz"
    p.write_text("1 2 3")
    with pytest.raises(MeshError, match="unsupported"):
        load_mesh(p)


@pytest.mark.parametrize("name, text", [("empty.stl", "solid x\nendsolid x\n"),
                                        ("empty.off", "OFF\n0 0 0\n")])
def test_a_mesh_file_without_vertices_says_so(tmp_path, name, text):
    # An empty ASCII STL was 'the points have shape (0,); 3-D points are needed'.
    (tmp_path / name).write_text(text)
    with pytest.raises(MeshError, match=f"{name}: (the file holds no vertices|the mesh has no faces)"):
        load_mesh(tmp_path / name)
