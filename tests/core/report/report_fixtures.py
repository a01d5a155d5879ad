"""Helpers of the report and CLI tests: a small stored project (8 LAAs, 2 per family) with
distances and a clustering run, and a stand-in for the elastic engine."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from laa_core.elastic.presets import preset_key

KEY = preset_key("test")
PARAMS = {"metric": {"a0": 1.0, "a1": 0.1, "b1": 0.1, "c1": 0.0, "d1": 0.0, "a2": 1.0},
          "matching": {"time_steps": 5, "sigma_mm": [12.0, 3.0], "lambda": 1000.0}, "preset": "test"}


def cheap_laa(family_index: int, k: int):
    """A small open cup (an ellipsoid cut below its equator), stretched and bent per family;
    milliseconds instead of seconds for :func:`laa_core.synthetic.make_laa`."""
    import pyvista as pv

    from laa_core.io.mesh import TriMesh

    cup = pv.Sphere(radius=10.0, theta_resolution=18, phi_resolution=14).clip(normal=(0, 0, -1),
                                                                           origin=(0, 0, -3))
    m = TriMesh.from_pyvista(cup.triangulate())
    v = m.verts * [1.0, 0.8, 1.0 + 0.6 * family_index] + [0, 0, 3.0]
    v[:, 0] += 0.02 * (3 - family_index) * v[:, 2] ** 2 * (1 + 0.1 * k)   # bend
    return TriMesh(v, m.faces)


def descriptor(mesh) -> np.ndarray:
    """Sorted principal extents (mm) and area (cm²) of a mesh: a rigid-invariant shape summary."""
    v = mesh.verts - mesh.verts.mean(axis=0)
    ext = np.sort(np.sqrt(np.linalg.eigvalsh(np.cov(v.T))))
    return np.append(ext, mesh.area / 100.0)


def fake_match(source, target, preset="test", **kw):
    """Stand-in for ``laa_core.elastic.match``: the descriptor distance (symmetric)."""
    d = float(np.linalg.norm(descriptor(source) - descriptor(target)))
    return SimpleNamespace(distance=d, params=PARAMS)


def build_project(root, n_per_family=2, measured=True, cluster=True, distances=True, real_shapes=True):
    from laa_core.analysis import analyse
    from laa_core.cohort.store import Project
    from laa_core.synthetic import FAMILIES, make_laa

    prj = Project.create(root)
    ids, fams = [], []
    for f, fam in enumerate(FAMILIES):
        for k in range(n_per_family):
            pid = prj.add_patient(f"{fam[:3].upper()}-{k + 1:02d}", name=f"Doe^{fam}{k}")
            prj.set_mesh(pid, "laa", make_laa(fam, seed=k, n_verts=300) if real_shapes else cheap_laa(f, k))
            if measured and not (f == 3 and k == 0):     # one patient left unmeasured
                prj.set_measurements(pid, {"ostium_dmin_mm": 14.0 + f + 0.25 * k, "ostium_dmax_mm": 21.0 + f,
                                           "ostium_area_mm2": 240.0 + 10 * f, "ostium_perimeter_mm": 57.0,
                                           "depth_mm": 30.0 - 2 * f, "volume_ml": 5.5 + f + 0.125 * k})
            ids.append(pid)
            fams.append(f)
    if not distances:
        return prj
    meshes = {pid: prj.get_mesh(pid, "laa") for pid in ids}
    for a in ids:
        for b in ids:
            if a != b:
                d = fake_match(meshes[a], meshes[b]).distance
                prj.save_pair(a, b, KEY, {"distance": d, "params": PARAMS, "seconds": 1.0})
    if cluster:
        _, Ds, _ = prj.distance_matrix(KEY)
        r = analyse(Ds, ids, k=4, n_runs=20)
        r["key"] = KEY
        r["preset"] = "test"
        prj.save_clustering(r)
    return prj

