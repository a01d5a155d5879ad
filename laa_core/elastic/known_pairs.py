"""Pairs of shapes with a known correspondence, to measure how well matching converges.

Each pair is a source surface S and a smooth map φ: R³ → R³ (bend, twist, stretch, a lobe
that grows, a random smooth warp). The *target* is φ applied to S on S's own mesh; the
source handed to the matcher is S **re-meshed** (isotropic), so the matcher is given no
correspondence. Because φ is a map of space, φ(re-meshed S) is the target with a
correspondence on the matcher's own mesh: the parametrised geodesic between the re-meshed
source and its image (both ends fixed, :func:`~laa_core.elastic.matching.parametrised_geodesic`)
is a feasible path with zero residual, the reference for the matched path's energy.

Used by tests/core/elastic/test_elastic_convergence.py and benchmarks/bench_elastic_converge.py.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import shapes

#: the LAA-sized capsule: 60 mm long, an oval cross-section 18 x 12.6 mm (like an ostium)
CAPSULE_LENGTH = 60.0


@dataclass
class KnownPair:
    """name; source (verts, faces) re-meshed, as given to the matcher; target (verts, faces);
    source_image: φ(source verts) on the source's faces (the known correspondence)."""

    name: str
    source: tuple
    target: tuple
    source_image: np.ndarray


def _oval_capsule(edge):
    v, f = shapes.capsule(radius=9.0, length=CAPSULE_LENGTH, edge=edge)
    v[:, 1] *= 0.7
    return v, f


def _maps():
    L = CAPSULE_LENGTH
    deg = np.pi / 180
    return {
        "bend30": lambda v: shapes.bend_map(v, 30 * deg, 50.0, 5.0),
        "bend90": lambda v: shapes.bend_map(v, 90 * deg, 50.0, 5.0),
        "bend120": lambda v: shapes.bend_map(v, 120 * deg, 50.0, 5.0),
        "twist60": lambda v: shapes.twist_map(v, 60 * deg, L),
        "stretch": lambda v: shapes.stretch_map(v, 1.3, L),
        "lobe": lambda v: shapes.lobe_map(v, (9.0, 0.0, 35.0), 8.0, 8.0),
    }


def _remesh(verts, faces, n_verts):
    from laa_core.io.mesh import TriMesh
    from laa_core.io.mesh_check import resample_mesh

    m = resample_mesh(TriMesh(verts, faces), n_verts)
    return m.verts, m.faces


def capsule_pairs(n_verts: int = 1000, names=None) -> list[KnownPair]:
    """The capsule pairs (bend 30/90/120°, twist 60°, stretch 1.3×, a growing lobe), ~``n_verts``."""
    edge = np.sqrt(2 * np.pi * 9 * 0.85 * CAPSULE_LENGTH / n_verts) * 1.1
    v, f = _oval_capsule(edge)
    sv, sf = _remesh(v, f, n_verts)
    out = []
    for name, phi in _maps().items():
        if names is None or name in names:
            out.append(KnownPair(name, (sv, sf), (phi(v), f), phi(sv)))
    return out


def laa_pairs(n_verts: int = 1000, seeds=(7, 8), names=None) -> list[KnownPair]:
    """Synthetic LAAs (laa_core.synthetic, no rigid motion) deformed by a smooth known map.

    ``windsock``: a 45° bend of the distal part plus a smooth warp; ``cactus``: a smooth
    random warp (4 mm, 40 mm wavelength) and a lobe that grows; ``chicken_wing``: a 30° twist
    and a 1.2× stretch.
    """
    from laa_core.synthetic import make_laa

    deg = np.pi / 180
    specs = {
        "laa_windsock": ("windsock", lambda v, h: shapes.smooth_warp(shapes.bend_map(v, 45 * deg, 0.6 * h, 0.3 * h),
                                                                     2.0, 50.0, seed=1)),
        "laa_cactus": ("cactus", lambda v, h: shapes.lobe_map(shapes.smooth_warp(v, 4.0, 40.0, seed=2),
                                                              v[np.argmax(v[:, 0])] * [0.8, 0.8, 1.0], 5.0, 6.0)),
        "laa_chicken_wing": ("chicken_wing", lambda v, h: shapes.stretch_map(shapes.twist_map(v, 30 * deg, h), 1.2, h)),
    }
    out = []
    for k, (name, (fam, phi)) in enumerate(specs.items()):
        if names is not None and name not in names:
            continue
        m = make_laa(fam, seeds[k % len(seeds)], n_verts=int(n_verts * 1.2), rigid=False)
        v, f = m.verts, m.faces
        h = float(np.ptp(v[:, 2]))
        sv, sf = _remesh(v, f, n_verts)
        out.append(KnownPair(name, (sv, sf), (phi(v, h), f), phi(sv, h)))
    return out


def known_pairs(n_verts: int = 1000, names=None) -> list[KnownPair]:
    """All capsule pairs and synthetic-LAA pairs (see :func:`capsule_pairs`, :func:`laa_pairs`)."""
    return capsule_pairs(n_verts, names) + laa_pairs(n_verts, names=names)
