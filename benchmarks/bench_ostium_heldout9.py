"""A ninth frozen held-out set for the ostium (issue 12, session 12): new anatomy.

    .venv/bin/python benchmarks/bench_ostium_heldout9.py [--write-reference] [--render all|bad|none]
        [--label TEXT] [--results-name NAME] [--out DIR]
    .venv/bin/python benchmarks/bench_ostium_heldout9.py --check            (generate only: sizes, hashes)
    .venv/bin/python benchmarks/bench_ostium_heldout9.py --look DIR [--only PREFIX ...]  (reference renders)

Made, and its reference planes written to ``benchmarks/ostium_reference.json`` (``"heldout9"``),
before the method ran on any of its cases; then run once with main's code (6163380, "before").
Not used for tuning; its builder did not work on the method and did not study the failures.
Nothing of the method (``prepare_atrium``, ``propose_plane``, ``assess_cut``, ``classify_openings``)
ran while it was built, on these cases or any other; the project code used is its mesh utilities
(``check_mesh`` repair, ``topology``, ``clip._clip_scalar`` for the openings' cuts, ``decimate``, and
``clip_laa`` of the reader's plane for a base's tip, :func:`bench_ostium_heldout8.appendage_tip`).

Sets 1-8 all derive from the same nine shared atria (with the CT fixture and the project's
segmentation phantoms) under moves, warps, remeshing, voxelising and holes. Set 9 tests anatomy the
method has not met:

1. **32 atria from this file's own implicit-surface generator** (not ``laa_core.synthetic``, not the
   segmentation phantoms; :class:`Atrium`): a body of two blended ellipsoids (29-35 x 21-26 x 21-26 mm,
   a 20-25 x 17-21 x 17-21 mm one on the right-posterior side, blended over 10 mm); pulmonary veins as
   tubes leaving the body (radius 4.5-9 mm, 10-16 mm beyond the wall, the last part turned 0-40 deg),
   cut open 1 mm before their ends, in four layouts in turn (four veins; a **common left trunk**,
   radius 8.5-11 mm, splitting after 6-10 mm into two branches; four and a **right middle vein** of
   3.5-4.8 mm; four of **wider calibre and steeper bends**); a mitral stub (radius 12-15 mm) cut open;
   and an appendage of each clinical morphology in turn:

   - ``windsock``: a tapering tube (neck radius 7-12 mm, 0.4-0.55 of it at the tip) bent 15-50 deg,
     then 0-35 deg;
   - ``chicken_wing``: out along its axis 12-18 mm, a sharp turn sideways (80-100 deg, 1.9-2.4 neck
     radii + 2 mm long) and **back** (105-135 deg from the axis) for 10-20 mm; neck radius 6-10 mm;
   - ``cactus``: a main lobe (neck radius 7-11 mm, 20-36 mm long, bent 0-30 deg) with 1-3
     **secondary lobes** (radius 3.5-5.5 mm, 7-13 mm long, 55-95 deg off the main axis, at 35-85 % of
     its length);
   - ``cauliflower``: a **short wide** stem (neck radius 10-14.5 mm, 3-7 mm long) carrying a distal
     lobe and 3-5 lobes of 5-7.5 mm radius 25-70 deg off the axis, creased where they meet.

   The appendage's site lies 35-70 deg from the left superior vein's direction toward the anterior
   side; its proximal axis is the body's normal there tilted by 0-20 deg; its take-off (the side it
   bends or branches to) is at a random angle about that axis from the direction of that vein; it is
   blended with the body over 2-5 mm (a fillet). A draw is made again when the appendage comes
   within 2.5 mm of the body or a vein (past its first 1.5 neck radii + 4 mm), reaches back behind its
   neck's plane, a chicken wing's limbs come within 1.5 mm, or the appendage (the voxels beyond the
   reference plane 26-connected to the tip) is outside 1.5-16 mL or 14-52 mm deep, or the section of
   the atrium at the plane around the neck is wider than 2 neck radii + 4 mm (:func:`laa_volume`).
   Meshed in three ways in turn (:func:`mesh_atrium`): ``smooth`` (flying edges on the distance
   field at 0.9-1.2 mm, quadric decimation to 7,000-14,000 triangles, or VTK's topology-preserving
   ``vtkDecimatePro`` -- label ``pro`` -- where the quadric one leaves a non-manifold edge),
   ``stair`` (the binary mask on 0.75-1.0 mm pixels and 0.8-2.2 mm slices, discrete marching cubes,
   not smoothed: a segmentation's staircase), ``blur`` (the mask at 0.7-1.0 mm blurred by a Gaussian
   of 0.6-1.0 mm, flying edges at 0.5, decimated to 8,000-15,000); the decimation's rare pinholes
   capped, the openings cut exactly along their planes (:func:`cut_open`), then the atrium turned by
   10-35 deg and moved by up to 60 mm. **The reference plane is known by construction**: its origin
   the point J on the appendage's proximal axis where a ring of the neck's radius about the axis
   first lies wholly outside the body and veins (the junction with the body; the fillet lies within
   the 2-5 mm blend beyond it), its normal that axis (:meth:`Atrium.neck`).

2. **20 shared atria whose appendage is reshaped beyond the reader's plane** (the nine shared atria
   read in place and the real-CT fixture; :func:`reshaped`): a deformation of the appendage's
   vertices only (those beyond the reader's plane joined to its tip), the identity on the body's side
   and within 4-5 mm of the plane, so the reader's plane (``ostium_reference.json`` "cases") stays
   the reference; then a rigid move (10-35 deg, up to 60 mm), which moves the plane with it. The
   reshapes, two per base in turn: ``wing`` (lengthened 1.6-2.0x, then bent back: a chicken wing),
   ``long`` (lengthened 1.4-1.8x, gently bent), ``lobe`` (one or two 5-8 mm lobes on its wall,
   lengthened 1.1-1.3x), ``fold`` (lengthened 1.3-1.5x, the distal part folded toward the body); the
   label gives the angle the tip reached and the factor. kit_ssm_la_02 has none (its part beyond the
   reader's plane reaches a cut vein, so no reshape can leave the body alone); kit_la_mri and asc2018
   get three each instead.

3. **12 generated atria without an appendage** (-no_laa; must be refused): nothing at the
   appendage's site, a **nub** of 2.5-3.5 mm radius (well below the import's 0.5 mL / 8 mm limits),
   or a **broad low bulge** (11-15 mm across-radii, 4-6 mm high, blended over 6 mm: a smooth junction
   with no neck), over the four vein layouts and three meshings.

Checks, before the reference was written: every surface edge-manifold, one piece, one planar
boundary loop per opening (the veins' and the mitral's), genus 0 (Euler characteristic 2 - loops;
a reshape keeps its base's loops, pieces and Euler characteristic: kit_ssm_la_03 comes as two pieces
with six loops), no face intersection added by a reshape (pymeshlab); a reshape whose moved vertices
come within 1.5 mm of the rest of the atrium is drawn again. Renders of every kind and of every atrium
without an appendage with the reference plane alone (``--look``) were looked at; generated twice,
identical (``--check`` hashes). Results: ``results/ostium_bench_heldout9_before.md``; renders of the
cuts that are not right (``--render bad``) in ``results/ostium/heldout9/``.
"""
from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_ostium as B  # noqa: E402
import bench_ostium_heldout2 as H2  # noqa: E402
import bench_ostium_heldout3 as H3  # noqa: E402
import bench_ostium_heldout8 as H8  # noqa: E402

#: The set's key in ``ostium_reference.json``, what its stored planes are, and its table's title.
KEY = "heldout9"
ABOUT = ("Frozen held-out set 9 (benchmarks/bench_ostium_heldout9.py, issue 12 session 12): new anatomy. Atria made "
         "by the set's own implicit-surface generator (their reference plane known by construction: the section "
         "orthogonal to the appendage's proximal axis where its wall clears the body), and shared atria whose "
         "appendage is reshaped beyond the reader's plane only (the reader's plane kept, moved with a rigid move); "
         "written before the method was run on these cases.")
TITLE = "Ostium benchmark, frozen held-out set 9 (bench_ostium_heldout9.py)"
BIG = 1.0e3


def _rng(name: str) -> np.random.Generator:
    return H2.seeded_rng(KEY, name)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _rot(axis, deg):
    """The rotation matrix (3, 3) by ``deg`` about the unit ``axis``."""
    return H2._rodrigues(_unit(axis), np.array([np.radians(deg)]))[0]


def _perp(v, rng=None, toward=None):
    """A unit vector orthogonal to ``v``: ``toward`` projected, else a random one."""
    w = np.asarray(toward, float) if toward is not None else rng.normal(size=3)
    w = w - (w @ v) * v
    return _unit(w)


def _turn(v, deg, e):
    """``v`` turned by ``deg`` toward the unit ``e`` (orthogonal to ``v``)."""
    return _unit(np.cos(np.radians(deg)) * v + np.sin(np.radians(deg)) * e)


def _random_turn(v, deg, rng):
    return _turn(v, deg, _perp(v, rng))


# ------------------------------------------------------------------ implicit primitives (mm)
def sd_ellipsoid(P, c, axes, R=np.eye(3)):
    """An approximate signed distance (negative inside) to the ellipsoid of semi-axes ``axes``
    along the columns of ``R`` about ``c`` (the k0 (k0 - 1) / k1 bound)."""
    q = (P - c) @ R
    k0 = np.linalg.norm(q / axes, axis=1)
    k1 = np.linalg.norm(q / np.asarray(axes) ** 2, axis=1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)


def sd_tube(P, nodes, radii):
    """The distance to a tube of radius varying linearly along the polyline ``nodes`` (k, 3)
    (``radii`` (k,)), round at its ends and joints: the min over segments of |p - a - t(b - a)| - r(t)."""
    nodes, radii = np.asarray(nodes, float), np.asarray(radii, float)
    d = np.full(len(P), BIG)
    for a, b, ra, rb in zip(nodes[:-1], nodes[1:], radii[:-1], radii[1:]):
        lo, hi = np.minimum(a, b) - max(ra, rb) - 8.0, np.maximum(a, b) + max(ra, rb) + 8.0
        m = np.all((P >= lo) & (P <= hi), axis=1)
        if not m.any():
            continue
        q = P[m] - a
        ab = b - a
        t = np.clip((q @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
        d[m] = np.minimum(d[m], np.linalg.norm(q - t[:, None] * ab, axis=1) - (ra + t * (rb - ra)))
    return d


def smin(a, b, k):
    """The polynomial smooth minimum of two distance fields, blended over ``k`` mm (a fillet)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1.0 - h) + a * h - k * h * (1.0 - h)


# ------------------------------------------------------------------ the atrium's parts
class Atrium:
    """An implicit left atrium (canonical frame: x to the left, y anterior, z superior; mm):
    a body of two blended ellipsoids, pulmonary veins and a mitral stub (tubes, each with the
    plane where it is cut open), and an appendage (tubes and lobes) or none."""

    def __init__(self, rng):
        self.c1 = np.zeros(3)
        self.a1 = np.array([rng.uniform(29, 35), rng.uniform(21, 26), rng.uniform(21, 26)])
        self.c2 = np.array([-rng.uniform(8, 14), -rng.uniform(2, 6), rng.uniform(-4, 2)])
        self.a2 = np.array([rng.uniform(20, 25), rng.uniform(17, 21), rng.uniform(17, 21)])
        self.R1 = _rot(rng.normal(size=3), rng.uniform(0, 12))
        self.openings = []   # (centre, outward axis, radius) of each cut
        self.tubes = []      # (nodes, radii) of veins and the mitral stub
        self.laa = []        # (nodes, radii) of the appendage's tubes and lobes
        self.laa_k = 0.0     # the appendage's blend with the body (mm)
        self.lobe_k = 0.0    # the blend among its lobes
        self.extra = []      # (field function, blend) without an appendage: a nub or a bulge
        self.ref = None      # (origin, normal) of the appendage's neck
        self.tip = None

    def body(self, P):
        return smin(sd_ellipsoid(P, self.c1, self.a1, self.R1), sd_ellipsoid(P, self.c2, self.a2), 10.0)

    def rest(self, P):
        """The body with its veins and the mitral stub (everything but the appendage)."""
        f = self.body(P)
        for nodes, radii in self.tubes:
            f = smin(f, sd_tube(P, nodes, radii), 4.0)
        return f

    def laa_field(self, P):
        f = np.full(len(P), BIG)
        for nodes, radii in self.laa:
            f = smin(f, sd_tube(P, nodes, radii), self.lobe_k)
        return f

    def field(self, P):
        f = self.rest(P)
        if self.laa:
            f = smin(f, self.laa_field(P), self.laa_k)
        for g, k in self.extra:
            f = smin(f, g(P), k)
        return f

    def surface_point(self, u):
        """The body's surface along the ray from its centre in direction ``u``, and its outward normal."""
        t = np.linspace(0, 60, 1201)
        f = self.body(self.c1 + t[:, None] * u)
        k = int(np.argmax(f > 0))
        p = self.c1 + t[k] * u
        h = 0.05
        g = np.array([(self.body((p + h * e)[None]) - self.body((p - h * e)[None]))[0] for e in np.eye(3)])
        return p, _unit(g)

    def add_vein(self, u, r, length, bend_deg, rng, branch=None):
        """A vein leaving the body along ``u`` (radius ``r`` mm, ``length`` beyond the wall, its
        last part turned by ``bend_deg``), cut open 1 mm before its end; ``branch`` (k, its
        directions, radii, lengths): a common trunk that splits into branches, each cut open."""
        p, nrm = self.surface_point(_unit(u))
        v = _unit(0.5 * nrm + 0.5 * _unit(u))
        a = p - 8.0 * v
        if branch is None:
            m = p + 0.55 * length * v
            v2 = _random_turn(v, bend_deg, rng)
            b = m + 0.45 * length * v2
            self.tubes.append((np.array([a, p, m, b]), np.array([1.15 * r, r, r, r])))
            self.openings.append((b - 1.0 * v2, v2, r))
            return
        end = p + length * v
        self.tubes.append((np.array([a, p, end]), np.array([1.1 * r, r, 0.8 * r])))
        for d, rb, lb in branch:
            d = _unit(d)
            b = end + lb * d
            self.tubes.append((np.array([end - 1.5 * d, b]), np.array([rb, rb])))
            self.openings.append((b - 1.0 * d, d, rb))

    def add_mitral(self, rng):
        u = _random_turn(_unit([0.1, 0.55, -0.83]), rng.uniform(0, 12), rng)
        p, nrm = self.surface_point(u)
        r = rng.uniform(12, 15)
        self.tubes.append((np.array([p - 10.0 * nrm, p + 6.0 * nrm]), np.array([r, r])))
        self.openings.append((p + 4.5 * nrm, nrm, r))

    def neck(self, site, tilt_deg, r0, rng):
        """The appendage's proximal axis: from the body's surface along ``site`` its normal turned
        by ``tilt_deg``; the junction J where a ring of radius ``r0`` about that axis first lies
        wholly outside the body and veins (:meth:`rest`). ``(P0 inside the body, J, axis)``."""
        p, nrm = self.surface_point(_unit(site))
        v0 = _random_turn(nrm, tilt_deg, rng)
        p0 = p - 6.0 * v0
        e1 = _perp(v0, rng)
        e2 = np.cross(v0, e1)
        phi = np.linspace(0, 2 * np.pi, 36, endpoint=False)
        ring = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
        for s in np.arange(0.0, 40.0, 0.2):
            if (self.rest(p0 + s * v0 + r0 * ring) >= 0).all():
                return p0, p0 + s * v0, v0
        raise RuntimeError("no neck")


#: The appendage morphologies and their (neck radius mm).
KINDS = ("windsock", "chicken_wing", "cactus", "cauliflower")
R0 = {"windsock": (7.0, 12.0), "chicken_wing": (6.0, 10.0), "cactus": (7.0, 11.0), "cauliflower": (10.0, 14.5)}
#: The vein layouts.
VEINS = ("four", "left_trunk", "right_middle", "four_wide")


def _veins(at, layout, rng):
    """The pulmonary veins of ``layout`` (each direction turned by up to 12 deg, its calibre and
    length drawn): four separate veins, a common left trunk that splits in two, four plus a right
    middle vein, or four of wider calibre and steeper angles."""
    wide = layout == "four_wide"

    def j(u, deg=12.0):
        return _random_turn(_unit(u), rng.uniform(0, deg), rng)

    ls, li = j([0.62, -0.55, 0.55]), j([0.70, -0.60, -0.28])
    rs, ri = j([-0.55, -0.60, 0.58]), j([-0.60, -0.66, -0.28])
    rsup = (6.0, 9.0) if wide else (5.0, 7.5)
    rinf = (5.5, 8.0) if wide else (4.5, 6.5)
    bend = (15.0, 40.0) if wide else (0.0, 25.0)
    if layout == "left_trunk":
        tr = _unit(ls + li)
        at.add_vein(tr, rng.uniform(8.5, 11.0), rng.uniform(6.0, 10.0), 0.0, rng,
                    branch=[(_turn(tr, rng.uniform(30, 45), _perp(tr, toward=ls)), rng.uniform(5.0, 7.0), rng.uniform(13, 17)),
                            (_turn(tr, rng.uniform(30, 45), _perp(tr, toward=li)), rng.uniform(4.5, 6.5), rng.uniform(13, 17))])
    else:
        at.add_vein(ls, rng.uniform(*rsup), rng.uniform(10, 16), rng.uniform(*bend), rng)
        at.add_vein(li, rng.uniform(*rinf), rng.uniform(10, 16), rng.uniform(*bend), rng)
    at.add_vein(rs, rng.uniform(*rsup), rng.uniform(10, 16), rng.uniform(*bend), rng)
    at.add_vein(ri, rng.uniform(*rinf), rng.uniform(10, 16), rng.uniform(*bend), rng)
    if layout == "right_middle":
        at.add_vein(j([-0.78, -0.60, 0.12], 6.0), rng.uniform(3.5, 4.8), rng.uniform(8, 12), rng.uniform(0, 20), rng)
    return ls


def _clear(at, pts, radii, gap=2.5):
    """True when the balls (pts, radii + gap) lie outside the body and veins."""
    return bool((at.rest(pts) > np.asarray(radii) + gap).all())


def _samples(nodes, radii, step=1.0):
    """Points and radii along a polyline, every ``step`` mm, with their arc length."""
    pts, rr, ss, s0 = [], [], [], 0.0
    for a, b, ra, rb in zip(nodes[:-1], nodes[1:], radii[:-1], radii[1:]):
        L = float(np.linalg.norm(b - a))
        for t in np.arange(0.0, L, step) / max(L, 1e-9):
            pts.append(a + t * (b - a))
            rr.append(ra + t * (rb - ra))
            ss.append(s0 + t * L)
        s0 += L
    pts.append(nodes[-1])
    rr.append(radii[-1])
    ss.append(s0)
    return np.array(pts), np.array(rr), np.array(ss)


def _appendage(at, kind, ls, rng):
    """Give ``at`` an appendage of ``kind``: its site 35-70 deg from the left superior vein's
    direction ``ls`` on the anterior-lateral side, its proximal axis tilted 0-20 deg from the
    body's normal, its take-off (the side it bends or branches to) at a random angle about the
    axis from the direction of that vein. Sets ``at.ref`` (the neck J, the axis) and ``at.tip``;
    returns a label, or None when the draw collides (a lobe within 2.5 mm of the body or a vein,
    the limbs of a chicken wing within 2 mm of each other)."""
    ant = _unit([0.55, 0.75, 0.25])
    site = _turn(ls, rng.uniform(35, 70), _perp(ls, toward=ant))
    r0 = rng.uniform(*R0[kind])
    p0, J, v0 = at.neck(site, rng.uniform(0, 20), r0, rng)
    at.site = (J, v0)
    roll = rng.uniform(-180, 180)
    e1 = _rot(v0, roll) @ _perp(v0, toward=ls - J)
    e2 = np.cross(v0, e1)
    tubes = []
    if kind == "windsock":
        L1, L2, L3 = rng.uniform(5, 12), rng.uniform(8, 16), rng.uniform(6, 12)
        d2 = _turn(v0, rng.uniform(15, 50), e1)
        d3 = _turn(d2, rng.uniform(0, 35), _perp(d2, toward=_rot(v0, rng.uniform(-60, 60)) @ e1))
        n1 = J + L1 * v0
        n2 = n1 + L2 * d2
        n3 = n2 + L3 * d3
        tubes.append((np.array([p0, J, n1, n2, n3]), r0 * np.array([1.0, 1.0, rng.uniform(0.85, 1.0),
                                                                   rng.uniform(0.6, 0.8), rng.uniform(0.4, 0.55)])))
        at.lobe_k = 0.0
    elif kind == "chicken_wing":  # out along the axis, a sharp turn sideways, and back along it
        L1, L3 = rng.uniform(12, 18), rng.uniform(10, 20)
        L2 = r0 * rng.uniform(1.9, 2.4) + 2.0
        n1 = J + L1 * v0
        n2 = n1 + L2 * _turn(v0, rng.uniform(80, 100), e1)
        n3 = n2 + L3 * _turn(v0, rng.uniform(105, 135), _perp(v0, toward=_rot(v0, rng.uniform(-25, 25)) @ e1))
        tubes.append((np.array([p0, J, n1, n2, n3]), r0 * np.array([1.0, 1.0, 0.95, 0.8, rng.uniform(0.5, 0.65)])))
        at.lobe_k = 0.0
    elif kind == "cactus":
        L1, L2 = rng.uniform(8, 14), rng.uniform(12, 22)
        n1 = J + L1 * v0
        d2 = _turn(v0, rng.uniform(0, 30), e1)
        n2 = n1 + L2 * d2
        main = (np.array([p0, J, n1, n2]), r0 * np.array([1.0, 1.0, rng.uniform(0.8, 0.95), rng.uniform(0.55, 0.7)]))
        tubes.append(main)
        for _ in range(int(rng.integers(1, 4))):
            for _try in range(10):  # a lobe that clears the body and veins
                f = rng.uniform(0.35, 0.85)
                s = f * (L1 + L2)
                base, dirn = (J + s * v0, v0) if s <= L1 else (n1 + (s - L1) * d2, d2)
                d = _random_turn(dirn, rng.uniform(55, 95), rng)
                rb = rng.uniform(3.5, 5.5)
                end = base + rng.uniform(7, 13) * d
                if _clear(at, end[None], [0.75 * rb]) and (end - J) @ v0 > 0.75 * rb + 1.0:
                    tubes.append((np.array([base, end]), np.array([rb, 0.75 * rb])))
                    break
        at.lobe_k = 2.0
    else:  # cauliflower: a short wide stem and 3-5 lobes clustered on it, creased where they meet
        L1 = rng.uniform(3, 7)
        n1 = J + L1 * v0
        tubes.append((np.array([p0, J, n1]), r0 * np.array([1.0, 1.0, 0.75])))
        c = n1 + rng.uniform(5, 9) * _random_turn(v0, rng.uniform(0, 15), rng)
        r = rng.uniform(6, 8)
        tubes.append((np.array([c, c + 0.5 * v0]), np.array([r, r])))
        for _ in range(int(rng.integers(3, 6))):
            for _try in range(10):  # a lobe that clears the body and veins
                d = _random_turn(v0, rng.uniform(25, 70), rng)
                c = n1 + rng.uniform(7, 11) * d
                r = rng.uniform(5, 7.5)
                if _clear(at, c[None], [r], gap=2.0) and (c - J) @ v0 > r + 1.0:
                    tubes.append((np.array([c, c + 0.5 * d]), np.array([r, r])))
                    break
        at.lobe_k = 1.0
    at.laa_k = float(rng.uniform(2.0, 5.0))
    # collisions: the appendage's main tube past its first 1.5 r0 + 4 mm (arc length from J)
    # clears the body and veins by 2.5 mm, and so do the cactus's lobes past their base
    sJ = float(np.linalg.norm(J - p0))
    for k, (nodes, radii) in enumerate(tubes):
        pts, rr, ss = _samples(nodes, radii)
        if k == 0:
            far = ss > sJ + 1.5 * r0 + 4.0
            out = ss > sJ + r0 + 2.0  # and lies wholly beyond the neck's plane
            if ((pts[out] - J) @ v0 - rr[out] < 1.0).any():
                at.why = "below the neck's plane"
                return None
        elif kind == "cactus":
            far = ss > rr[0] + 2.0
        else:
            continue
        if far.any() and not _clear(at, pts[far], rr[far]):
            at.why = f"tube {k} near the body or a vein"
            return None
    if kind == "chicken_wing":  # the distal limb apart from the proximal one
        pts, rr, ss = _samples(tubes[0][0][1:], tubes[0][1][1:], 0.5)
        a, b = ss < L1, ss > L1 + L2 + 2.0
        gap = np.linalg.norm(pts[a][:, None] - pts[b][None], axis=2) - rr[a][:, None] - rr[b][None]
        if gap.min() < 1.5:
            at.why = "limbs too close"
            return None
    at.laa = tubes
    at.ref = (J, v0)
    at.r0 = r0
    allp = np.vstack([_samples(nd, rd)[0] for nd, rd in tubes])
    at.tip = allp[int(np.argmax((allp - J) @ v0))]
    return f"{kind}_r{r0:.1f}_roll{roll:+.0f}"


def _no_appendage(at, style, ls, rng):
    """``style``: nothing at the appendage's site ("none"), a nub of 2.5-3.5 mm radius ("nub") or
    a broad low bulge (11-15 mm across-radius, 4-6 mm high, blended over 6 mm: "bulge")."""
    ant = _unit([0.55, 0.75, 0.25])
    site = _turn(ls, rng.uniform(35, 70), _perp(ls, toward=ant))
    p, nrm = at.surface_point(site)
    at.site = (p, nrm)
    if style == "nub":
        r = float(rng.uniform(2.5, 3.5))
        c = p + rng.uniform(0.0, 1.0) * nrm
        at.extra.append((lambda P, c=c, r=r: np.linalg.norm(P - c, axis=1) - r, 1.5))
        return f"nub{r:.1f}"
    if style == "bulge":
        e1 = _perp(nrm, rng)
        R = np.stack([e1, np.cross(nrm, e1), nrm], axis=1)
        ax = np.array([rng.uniform(11, 15), rng.uniform(11, 15), rng.uniform(4, 6)])
        at.extra.append((lambda P, p=p, ax=ax, R=R: sd_ellipsoid(P, p, ax, R), 6.0))
        return f"bulge{ax[2]:.1f}"
    return "none"


# ------------------------------------------------------------------ meshing
def _grid(at, spacing, pad=6.0):
    """Grid points (N, 3, x fastest) over the atrium's bounding box and its ImageData."""
    import pyvista as pv

    pts = [at.c1 - at.a1.max(), at.c1 + at.a1.max(), at.c2 - at.a2.max(), at.c2 + at.a2.max()]
    for nodes, radii in at.tubes + at.laa:
        pts += list(nodes - radii.max()[None]) + list(nodes + radii.max()[None])
    lo, hi = np.min(pts, axis=0) - pad, np.max(pts, axis=0) + pad
    dims = np.ceil((hi - lo) / spacing).astype(int) + 1
    img = pv.ImageData(dimensions=tuple(int(d) for d in dims), spacing=tuple(float(s) for s in spacing), origin=tuple(lo))
    return np.asarray(img.points, float), img


def _to_mesh(polydata):
    import pyvista as pv

    from laa_core.io.mesh import TriMesh

    out = pv.wrap(polydata).triangulate().clean()
    return H3._clean(TriMesh(np.asarray(out.points, float), out.faces.reshape(-1, 4)[:, 1:].astype(np.int64)))


def _reduce(mesh, nf):
    """``mesh`` reduced to about ``nf`` triangles by quadric decimation (``"dec"``), or, where that
    leaves a non-manifold edge, by VTK's topology-preserving ``vtkDecimatePro`` (``"pro"``)."""
    from laa_core.io.mesh import MeshError
    from laa_core.surface.meshing import decimate

    try:
        return H3._clean(decimate(mesh, nf)), "dec"
    except MeshError:
        return H3._clean(H3.decimate_pro(mesh, 1.0 - nf / mesh.n_faces)), "pro"


def _flying_edges(img, value):
    """The iso-surface ``value`` of ``img``'s point array "m" (VTK flying edges, no normals)."""
    import vtk

    f = vtk.vtkFlyingEdges3D()
    f.SetValue(0, value)
    f.ComputeNormalsOff()
    f.SetInputData(img)
    f.Update()
    return _to_mesh(f.GetOutput())


def mesh_atrium(at, style, rng):
    """The closed surface of ``at``: ``smooth`` (flying edges on the distance field at 0.9-1.2 mm,
    quadric decimation to 7,000-14,000 triangles), ``stair`` (the binary mask on a 0.75-1.0 mm
    in-plane, 0.8-2.2 mm slice grid, discrete marching cubes, not smoothed) or ``blur`` (the mask at
    0.7-1.0 mm blurred by a Gaussian of 0.6-1.0 mm, flying edges at 0.5, decimated to 8,000-15,000).
    ``(mesh, label)``."""
    import SimpleITK as sitk
    import vtk

    if style == "smooth":
        h = float(rng.uniform(0.9, 1.2))
        P, img = _grid(at, np.full(3, h))
        img.point_data["m"] = at.field(P).astype(np.float32)
        nf = int(rng.integers(7000, 14001))
        out, how = _reduce(_flying_edges(img, 0.0), nf)
        return out, f"smooth{h:.1f}_{how}{nf // 1000}k"
    if style == "stair":
        sp = np.array([rng.uniform(0.75, 1.0)] * 2 + [rng.uniform(0.8, 2.2)])
        P, img = _grid(at, sp)
        img.point_data["m"] = (at.field(P) < 0).astype(np.float32)
        f = vtk.vtkDiscreteMarchingCubes()
        f.SetValue(0, 1.0)
        f.SetInputData(img)
        f.Update()
        return _to_mesh(f.GetOutput()), f"stair{sp[0]:.1f}x{sp[2]:.1f}"
    h, s = float(rng.uniform(0.7, 1.0)), float(rng.uniform(0.6, 1.0))
    P, img = _grid(at, np.full(3, h))
    a = (at.field(P) < 0).astype(np.float32).reshape(img.dimensions[::-1])
    im = sitk.GetImageFromArray(a)
    im.SetSpacing((h, h, h))
    img.point_data["m"] = sitk.GetArrayFromImage(sitk.SmoothingRecursiveGaussian(im, s)).ravel()
    nf = int(rng.integers(8000, 15001))
    out, how = _reduce(_flying_edges(img, 0.5), nf)
    return out, f"blur{h:.1f}s{s:.1f}_{how}{nf // 1000}k"


def cut_open(mesh, openings):
    """``mesh`` cut open at each opening (centre, outward axis, radius): the surface beyond the
    plane within radius + 3 mm of the axis clipped off exactly at the plane (the scalar is the
    distance to the plane from 15 mm before it, so no edge of a decimated tube, long along its
    axis, straddles the region's end); the largest piece."""
    from laa_core.surface.clip import _clip_scalar
    from laa_core.surface.topology import largest_component

    f = np.full(mesh.n_verts, BIG)
    for c, ax, r in openings:
        q = mesh.verts - c
        a = q @ ax
        rad = np.linalg.norm(q - a[:, None] * ax, axis=1)
        f = np.minimum(f, np.where((rad < r + 3.0) & (a > -15.0) & (a < r + 12.0), -a, BIG))
    return _cap_slivers(largest_component(_clip_scalar(mesh, f)))


def _cap_slivers(mesh):
    """``mesh`` with every boundary loop of at most 6 edges and under 3 mm across fan-capped (a
    pinhole the clip's dropped zero-area slivers leave)."""
    from laa_core.io.mesh import TriMesh
    from laa_core.surface.topology import boundary_loops

    v, f = mesh.verts, [mesh.faces]
    for lp in boundary_loops(mesh):
        if len(lp) <= 6 and np.ptp(v[lp], axis=0).max() < 3.0:
            c = len(v)
            v = np.vstack([v, v[lp].mean(axis=0)])
            f.append(np.stack([np.roll(lp, -1), lp, np.full(len(lp), c)], axis=1))
    return TriMesh(v, np.vstack(f))


def euler_ok(mesh, n_loops):
    """True when ``mesh`` is a sphere with ``n_loops`` holes (Euler characteristic 2 - loops)."""
    e = np.unique(np.sort(np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]]), axis=1), axis=0)
    return mesh.n_verts - len(e) + mesh.n_faces == 2 - n_loops


def _checked(name, mesh, n_loops):
    assert H8._sound(mesh, n_loops), (name, n_loops)
    assert euler_ok(mesh, n_loops), (name, "genus")
    return mesh


def _rigid(rng):
    """A random rotation (up to 35 deg) about a random axis and a move by up to 60 mm: (R, t)."""
    return _rot(rng.normal(size=3), rng.uniform(10, 35)), rng.uniform(-60, 60, size=3)


def _moved(mesh, R, t):
    from laa_core.io.mesh import TriMesh

    return TriMesh(mesh.verts @ R.T + t, mesh.faces.copy())


def laa_volume(at, h=0.8):
    """The appendage's volume (mL) beyond the reference plane (the atrium's voxels beyond it, in
    the appendage's bounding box + 6 mm, 26-connected to the tip; NaN when that part reaches a
    vein's or the mitral's cut), its depth beyond the plane (mm) and the largest width of the
    section at the plane (mm). A sanity check of the construction; nothing of the method."""
    import pyvista as pv
    from scipy import ndimage

    J, v0 = at.ref
    pts = [J] + [p for nodes, radii in at.laa for p in list(nodes - radii.max()) + list(nodes + radii.max())]
    lo, hi = np.min(pts, axis=0) - 6.0, np.max(pts, axis=0) + 6.0
    dims = np.ceil((hi - lo) / h).astype(int) + 1
    img = pv.ImageData(dimensions=tuple(int(d) for d in dims), spacing=(h, h, h), origin=tuple(lo))
    P = np.asarray(img.points, float)
    f = at.field(P)
    d = (P - J) @ v0
    inside = (f < 0) & (d > 0)
    lab, _ = ndimage.label(inside.reshape(tuple(dims[::-1])), structure=np.ones((3, 3, 3)))
    lab = lab.ravel()
    k = lab[int(np.argmin(np.where(inside, np.linalg.norm(P - at.tip, axis=1), np.inf)))]
    comp = lab == k
    for c, ax, r in at.openings:
        if np.linalg.norm(P[comp] - c, axis=1).min() < r + 2.0:
            return np.nan, np.nan, np.nan
    slab = (f < 0) & (np.abs(d) < 0.5 * h)  # the section at the plane: its piece around J
    lab2, _ = ndimage.label(slab.reshape(tuple(dims[::-1])), structure=np.ones((3, 3, 3)))
    lab2 = lab2.ravel()
    sec = P[lab2 == lab2[int(np.argmin(np.where(slab, np.linalg.norm(P - J, axis=1), np.inf)))]] if slab.any() else P[:0]
    sec = sec[:: max(1, len(sec) // 1500)]
    wid = float(np.max(np.linalg.norm(sec[:, None] - sec[None], axis=2))) if len(sec) > 1 else 0.0
    return comp.sum() * h ** 3 / 1000.0, float(d[comp].max()), wid


def generated(k, kind, layout, style, rng, want_laa=True):
    """Generated case ``k``: ``(name, mesh, ref dict or None, stats)``."""
    from laa_core.surface.topology import cap_holes

    for attempt in range(60):
        at = Atrium(rng)
        ls = _veins(at, layout, rng)
        at.add_mitral(rng)
        if want_laa:
            lab = _appendage(at, kind, ls, rng)
            if lab is None:
                continue
            vol, depth, wid = laa_volume(at)
            if not (1.5 <= vol <= 16.0 and 14.0 <= depth <= 52.0 and 11.0 <= wid <= min(34.0, 2.0 * at.r0 + 4.0)):
                continue
        else:
            lab = _no_appendage(at, kind, ls, rng)
            vol = depth = wid = np.nan
        closed, mlab = mesh_atrium(at, style, rng)
        closed = cap_holes(closed)[0]  # the decimation's rare pinholes (a 3-edge loop, 3 mm)
        mesh = cut_open(closed, at.openings)
        R, t = _rigid(rng)
        mesh = _moved(mesh, R, t)
        name = f"gen{k:02d}_{lab}_{layout}_{mlab}" + ("" if want_laa else "-no_laa")
        _checked(name, mesh, len(at.openings))
        ref = None if not want_laa else {"origin": at.ref[0] @ R.T + t, "normal": at.ref[1] @ R.T}
        tip = None if not want_laa else at.tip @ R.T + t
        return name, mesh, ref, {"vol_ml": vol, "depth": depth, "width": wid, "attempts": attempt + 1, "tip": tip,
                                 "site": (at.site[0] @ R.T + t, at.site[1] @ R.T)}
    raise RuntimeError(f"case {k}: no draw")


# ------------------------------------------------------------------ shared atria, appendage reshaped
def appendage_part(mesh, o, n):
    """The vertex indices of the appendage beyond the reader's plane (o, n): the vertices beyond
    it joined by edges beyond it to the one nearest the tip (:func:`bench_ostium_heldout8.appendage_tip`),
    and the tip. The part holds no boundary vertex (no cut vein)."""
    from scipy.sparse.csgraph import connected_components

    from laa_core.surface.topology import boundary_loops, vertex_graph

    tip = H8.appendage_tip(mesh, o, n)
    beyond = np.flatnonzero((mesh.verts - o) @ n > 0)
    _, lab = connected_components(vertex_graph(mesh)[beyond][:, beyond], directed=False)
    part = beyond[lab == lab[int(np.argmin(np.linalg.norm(mesh.verts[beyond] - tip, axis=1)))]]
    rim = np.concatenate([np.zeros(0, np.int64)] + boundary_loops(mesh))
    assert not np.isin(part, rim).any()
    return part, tip


def _ramp(d, start, width):
    """0 before ``start``, then a C1 ramp reaching slope 1 after ``width`` mm."""
    x = np.clip(d - start, 0.0, None)
    return np.where(x < width, x * x / (2.0 * width), x - 0.5 * width)


def lengthen(p, o, n, f, start=4.0, width=6.0):
    """Points ``p`` moved along ``n`` so that lengths along it beyond ``start`` mm past the plane
    (o, n) grow by the factor ``f`` (a C1 ramp over ``width`` mm; identity before ``start``)."""
    d = (p - o) @ n
    return p + ((f - 1.0) * _ramp(d, start, width))[:, None] * n


def bend(p, o, n, e1, start, R, theta):
    """Points ``p`` bent toward ``e1`` (orthogonal to ``n``) from ``start`` mm beyond the plane
    (o, n): about the axis n x e1 through o + start n + R e1, the angle growing with the depth
    as 1/R up to ``theta`` (rad), after which the rest turns rigidly (a bend deformer; identity
    before ``start``)."""
    q = p - o
    d, u = q @ n, q @ e1
    w = q - d[:, None] * n - u[:, None] * e1
    L = R * theta
    s = np.clip(d - start, 0.0, L)
    phi = s / R
    rr = R - u
    nd = start + rr * np.sin(phi) + np.clip(d - start - L, 0.0, None) * np.cos(phi)
    nu = R - rr * np.cos(phi) + np.clip(d - start - L, 0.0, None) * np.sin(phi)
    nd = np.where(d <= start, d, nd)
    nu = np.where(d <= start, u, nu)
    return o + nd[:, None] * n + nu[:, None] * e1 + w


def lobe(p, normals, centre, m, amp, sigma, o, n, start):
    """Points ``p`` pushed along ``m`` by a Gaussian bump (amplitude ``amp``, ``sigma`` mm) about
    ``centre``, faded in over 4 mm from ``start`` mm beyond the plane (o, n): a lobe."""
    d = (p - o) @ n
    g = amp * np.exp(-np.sum((p - centre) ** 2, axis=1) / (2.0 * sigma ** 2)) * np.clip((d - start) / 4.0, 0.0, 1.0)
    return p + g[:, None] * m


def self_intersections(mesh):
    """The number of faces pymeshlab finds intersecting another face."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.verts, face_matrix=mesh.faces.astype(np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return int(ms.current_mesh().selected_face_number())


#: The reshapes of the shared atria's appendages.
RESHAPES = ("wing", "long", "lobe", "fold")


def reshaped(name, mesh, o, n, op, rng):
    """The base ``mesh`` with its appendage (:func:`appendage_part`) reshaped beyond the reader's
    plane (o, n), identity on the body's side and within 4 mm of the plane:

    - ``wing``: lengthened by 1.6-2.0 then bent back by up to 100-140 deg from 30-40 % of the new
      depth (at least 5 mm; a chicken wing);
    - ``long``: lengthened by 1.4-1.8 and gently bent (up to 20-40 deg from half the new depth);
    - ``lobe``: one or two lobes (Gaussian bumps of 5-8 mm, sigma 3.5-5 mm) on the wall at 40-85 %
      of the depth, along the wall's normal, lengthened by 1.1-1.3;
    - ``fold``: lengthened by 1.3-1.5 and the distal part (from 50-60 % of the new depth) folded
      toward the body (first try) by up to 70-110 deg.

    A bend (:func:`bend`) turns about an axis 3 mm beyond the appendage's far wall on the inner side
    (its radius R: the wall's offset + 3 mm from the appendage's axis at the bend), so its angle
    grows 1/R per mm and the tip reaches what the appendage's length allows: the label gives that
    angle (and the lengthening factor). A draw whose surface intersects itself more than the base
    does (pymeshlab), or brings a moved vertex within 1.5 mm of the rest of the atrium, is drawn
    again (another bend side; then 0.85, 0.7 of the angle). ``(mesh, label)``, not yet moved."""
    from scipy.spatial import cKDTree

    from laa_core.io.mesh import TriMesh
    from laa_core.surface.topology import vertex_normals

    part, tip = appendage_part(mesh, o, n)
    depth = float((tip - o) @ n)
    base_si = self_intersections(mesh)
    others = np.setdiff1d(np.arange(mesh.n_verts), part)
    tree = cKDTree(mesh.verts[others])
    body_c = mesh.verts[(mesh.verts - o) @ n < 0].mean(axis=0)
    P = mesh.verts[part]
    sides = [_rot(n, a) @ _perp(n, rng) for a in rng.permutation(np.arange(0, 360, 45))]
    if op == "fold":
        sides = [_perp(n, toward=body_c - o)] + sides
    f = {"wing": rng.uniform(1.6, 2.0), "long": rng.uniform(1.4, 1.8), "lobe": rng.uniform(1.1, 1.3), "fold": rng.uniform(1.3, 1.5)}[op]
    theta = {"wing": rng.uniform(100, 140), "long": rng.uniform(20, 40), "lobe": 0.0, "fold": rng.uniform(70, 110)}[op]
    at_frac = {"wing": rng.uniform(0.3, 0.4), "long": 0.5, "lobe": 0.0, "fold": rng.uniform(0.5, 0.6)}[op]
    Q0 = lengthen(P, o, n, f) if f != 1.0 else P.copy()
    nd = 4.0 + f * (depth - 4.0)  # the new depth (about)
    start = max(5.0, at_frac * nd)
    if op == "lobe":
        nrm = vertex_normals(mesh)[part]
        d = (P - o) @ n
        labels = []
        Q = Q0
        for _ in range(int(rng.integers(1, 3))):
            cand = np.flatnonzero((d > 0.4 * depth) & (d < 0.85 * depth))
            c = int(rng.choice(cand))
            amp, sig = float(rng.uniform(5, 8)), float(rng.uniform(3.5, 5.0))
            Q = lobe(Q, nrm, Q[c], nrm[c], amp, sig, o, n, 4.0)
            labels.append(f"{amp:.0f}")
        tries = [(Q, f"lobe{'+'.join(labels)}_x{f:.2f}")]
    else:
        tries = []
        dq = (Q0 - o) @ n
        ring = np.abs(dq - start) < 1.5
        cs = Q0[ring].mean(axis=0) if ring.any() else o + start * n  # the appendage's axis at the bend
        cs = cs - ((cs - o) @ n - start) * n
        for scale in (1.0, 0.85, 0.7):
            for e1 in sides:
                u_in = float(((Q0 - cs) @ e1)[dq > start].max(initial=0.0))
                R = max(u_in + 3.0, 6.0)
                th = np.radians(scale * theta)
                got = np.degrees(min(th, (dq.max() - start) / R))  # the turn the tip reaches
                tries.append((bend(Q0, cs - start * n, n, e1, start, R, th),
                              f"{op}{got:.0f}" + (f"_x{f:.2f}" if f != 1.0 else "")))
    for Q, label in tries:
        moved = np.linalg.norm(Q - P, axis=1) > 0.5
        if moved.any() and tree.query(Q[moved])[0].min() < 1.5:
            continue
        v = mesh.verts.copy()
        v[part] = Q
        out = TriMesh(v, mesh.faces.copy())
        if self_intersections(out) > base_si:
            continue
        return out, label
    raise RuntimeError(f"{name} {op}: no clean reshape")


# ------------------------------------------------------------------ the set
#: The generated atria with an appendage: (morphology, vein layout, meshing) of each.
GEN = [(KINDS[k % 4], VEINS[(k // 4) % 4], ("smooth", "stair", "blur")[k % 3]) for k in range(32)]
#: The generated atria without one: (what is at the appendage's site, vein layout, meshing).
GEN_NO = [(("none", "nub", "bulge")[k % 3], VEINS[k % 4], ("smooth", "stair", "blur")[(k // 3) % 3]) for k in range(12)]


#: Bases whose reshapes differ from the rotation of :data:`RESHAPES`: kit_ssm_la_02's appendage
#: beyond the reader's plane is joined to a cut vein there (no part to reshape alone), so its two
#: reshapes go to kit_la_mri and asc2018 (three each).
BASE_OPS = {"kit_ssm_la_02": (), "kit_la_mri": ("fold", "wing", "lobe"), "asc2018_06SR5_la": ("wing", "long", "fold")}


def _ref(R, t, o, n):
    return {"origin": np.asarray(o) @ R.T + t, "normal": np.asarray(n) @ R.T}


def _topology(mesh):
    """(boundary loops, pieces, largest edge multiplicity, Euler characteristic) of ``mesh``
    (kit_ssm_la_03 comes as two pieces with six loops; the reshapes keep whatever the base has)."""
    from laa_core.surface.topology import boundary_loops, edge_counts, face_components

    e = np.unique(np.sort(np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]]), axis=1), axis=0)
    return len(boundary_loops(mesh)), face_components(mesh)[0], int(edge_counts(mesh.faces)[1].max()), \
        mesh.n_verts - len(e) + mesh.n_faces


_BASES = []
#: The construction's statistics of each generated atrium (:func:`generated`), by name.
STATS = {}


def _bases():
    """The base atria of :func:`bench_ostium_heldout2.bases` (the nine shared atria, read in place,
    and the real-CT fixture), loaded once."""
    if not _BASES:
        _BASES.extend(H2.bases())
    return _BASES


def specs():
    """Every case as (name prefix, builder): the builder returns (name, mesh, ref or None, has_laa,
    tip or None; for an atrium without an appendage, the site where it would be: (point, normal))."""
    out = []
    for k, (kind, layout, style) in enumerate(GEN):
        def gen(k=k, kind=kind, layout=layout, style=style):
            nm, mesh, ref, st = generated(k, kind, layout, style, _rng(f"gen{k}"))
            STATS[nm] = st
            return nm, mesh, ref, True, st["tip"]
        out.append((f"gen{k:02d}", gen))
    for k, (name, _, _) in enumerate(_bases()):
        for op in BASE_OPS.get(name, (RESHAPES[k % 4], RESHAPES[(k + 1) % 4])):
            def res(k=k, name=name, op=op):
                mesh, ref = next((m, r) for nm_, m, r in _bases() if nm_ == name)
                o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
                rng = _rng(name + op)
                out_, label = reshaped(name, mesh, o, n, op, rng)
                R, t = _rigid(rng)
                out_ = _moved(out_, R, t)
                nm = f"{name}~{label}"
                assert _topology(out_) == _topology(mesh), nm  # a vertex map: only the positions change
                r = _ref(R, t, o, n)
                part, _ = appendage_part(out_, r["origin"], r["normal"])
                tip = out_.verts[part[int(np.argmax((out_.verts[part] - r["origin"]) @ r["normal"]))]]
                return nm, out_, r, True, tip
            out.append((f"{name}~{op}", res))
    for k, (what, layout, style) in enumerate(GEN_NO):
        def no(k=k, what=what, layout=layout, style=style):
            nm, mesh, _, st = generated(100 + k, what, layout, style, _rng(f"gen_no{k}"), want_laa=False)
            return nm, mesh, None, False, st["site"]
        out.append((f"gen{100 + k}", no))
    return out


def cases(with_tip=False, which=None):
    """(name, mesh, ref dict with origin/normal or None, has_laa[, tip or None]); ``which``: only
    the cases whose prefix (:func:`specs`) contains one of these strings."""
    for prefix, build in specs():
        if which and not any(w in prefix for w in which):
            continue
        nm, mesh, ref, has, tip = build()
        yield (nm, mesh, ref, has) + ((tip,) if with_tip else ())

def look(out_dir, which=None):
    """Render every case (or those whose prefix contains one of ``which``) with its reference plane
    only (green disc; orange: the part beyond it joined to the tip; without an appendage, orange:
    the surface within 15 mm of the site), before any run of the method."""
    from types import SimpleNamespace

    from laa_core.io.mesh import TriMesh
    from laa_core.surface.topology import compact

    for nm, mesh, ref, has, tip in cases(with_tip=True, which=which):
        if has:
            o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
            from scipy.sparse.csgraph import connected_components

            from laa_core.surface.topology import vertex_graph

            beyond = np.flatnonzero((mesh.verts - o) @ n > 0)
            _, lab = connected_components(vertex_graph(mesh)[beyond][:, beyond], directed=False)
            part = beyond[lab == lab[int(np.argmin(np.linalg.norm(mesh.verts[beyond] - tip, axis=1)))]]
            keep = np.isin(mesh.faces, part).all(axis=1)
            laa = compact(TriMesh(mesh.verts, mesh.faces[keep]))
            plane = SimpleNamespace(origin=o, normal=n)
        else:  # the site where the appendage would be (``tip`` holds it): orange within 15 mm
            c, nrm = tip
            near = (np.linalg.norm(mesh.verts[mesh.faces] - c, axis=2) < 15.0).all(axis=1)
            laa = compact(TriMesh(mesh.verts, mesh.faces[near]))
            plane = SimpleNamespace(origin=c, normal=nrm)
        render_ref(mesh, laa, plane, ref, Path(out_dir) / f"{nm}.png", f"{nm} (reference only)")
        print("rendered", nm, flush=True)


def render_ref(atrium, laa, plane, ref, path, title):
    """:func:`bench_ostium.render_case` with the close-ups framed on the whole part beyond the plane
    (the appendage), for looking at a reference before the method runs."""
    from laa_core.render import ensure_offscreen

    ensure_offscreen()
    import pyvista as pv
    from scipy.spatial import cKDTree

    from laa_core.io.mesh import TriMesh

    near = cKDTree(laa.verts).query(atrium.verts[atrium.faces].mean(axis=1))[0] < 1.0
    body = TriMesh(atrium.verts, atrium.faces[~near]).to_pyvista()
    n = plane.normal
    a = np.array([0, 0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0, 0])
    s1 = _unit(np.cross(n, a))
    s2 = np.cross(n, s1)
    focus = 0.5 * (plane.origin + laa.verts.mean(axis=0))
    far = 2.2 * np.ptp(atrium.verts, axis=0).max()
    close = 2.6 * max(np.ptp(laa.verts, axis=0).max(), 25.0)
    pl = pv.Plotter(off_screen=True, shape=(2, 2), window_size=(1200, 1000))
    views = [(s1, atrium.verts.mean(axis=0), far, n), (s2, focus, close, n), (s1, focus, close, n), (-n, plane.origin, close, s1)]
    B.draw_views(pl, views, body, laa, [] if ref is None else [(ref["origin"], ref["normal"], "green")], title, path)


def _group(name):
    """The kind of a case: its appendage's morphology for a generated atrium, the reshape for a
    shared one, ``no_laa`` (generated, without an appendage)."""
    if name.endswith("-no_laa"):
        return "no_laa"
    if "~" in name:
        return "reshaped_" + next(op for op in RESHAPES if name.split("~")[1].startswith(op))
    return "gen_" + next(k for k in KINDS if f"_{k}_" in name)


def summary(rows):
    """Lines: ok / refused / wrong per kind (:func:`_group`) and per meshing of the generated atria."""
    def count(rr):
        return (f"{sum(r['result'].startswith('ok') for r in rr)} / {sum(r['result'] == 'refused' for r in rr)} / "
                f"{sum(r['result'].startswith('WRONG') for r in rr)} of {len(rr)}")
    lines = []
    groups = sorted({_group(r["case"]) for r in rows})
    for g in groups:
        rr = [r for r in rows if _group(r["case"]) == g]
        if g == "no_laa":
            lines.append(f"- generated atria without an appendage: {sum(r['result'] == 'ok' for r in rr)} of {len(rr)} "
                         f"refused ({count(rr)} as ok / refused / wrong, ok = refused)")
        else:
            lines.append(f"- {g}: {count(rr)} (ok / refused / wrong)")
    gen = [r for r in rows if r["case"].startswith("gen") and not r["case"].endswith("-no_laa")]
    res = [r for r in rows if "~" in r["case"]]
    lines.append(f"- all generated with an appendage: {count(gen)}; all reshaped shared atria: {count(res)}")
    for style in ("smooth", "stair", "blur"):
        rr = [r for r in gen if f"_{style}" in r["case"]]
        lines.append(f"- generated, {style} meshing: {count(rr)}")
    return lines


def check():
    """Generate every case (nothing of the method) and print its soundness, size, construction
    statistics and a hash of its vertices and faces (to compare two generations)."""
    from laa_core.surface.topology import boundary_loops

    t0 = time.process_time()
    for prefix, build in specs():
        t = time.process_time()
        nm, mesh, ref, has, tip = build()
        hsh = hashlib.sha1(np.round(mesh.verts, 6).tobytes() + mesh.faces.astype(np.int64).tobytes()).hexdigest()[:12]
        extra = ""
        if has:
            o, n = np.asarray(ref["origin"]), np.asarray(ref["normal"])
            st = STATS.get(nm, {})
            extra = f" tip_depth {float((tip - o) @ n):.1f}" + (
                f" vol_ml {st['vol_ml']:.1f} depth {st['depth']:.1f} neck_width {st['width']:.1f} draws {st['attempts']}"
                if st else "")
        print(json.dumps({"case": nm, "faces": int(mesh.n_faces), "loops": len(boundary_loops(mesh)),
                          "topology": list(map(int, _topology(mesh))), "hash": hsh,
                          "cpu_s": round(time.process_time() - t, 1)}) + extra, flush=True)
    print(f"CPU {time.process_time() - t0:.0f} s")


def main():
    """``--write-reference`` stores the planes once (refused when ``"heldout9"`` is there);
    ``--check`` generates and prints (no method); ``--look DIR`` renders the references (no method);
    a plain run evaluates every case against its stored plane (:func:`bench_ostium.evaluate`, the
    import's path), writes the table (``--results-name``) and renders (``--render``) to
    ``--out``/ostium/heldout9/."""
    ap = H3.frozen_parser(KEY)
    ap.add_argument("--check", action="store_true", help="generate and print sizes and hashes only")
    ap.add_argument("--look", type=Path, default=None, help="render the reference planes to this folder only")
    ap.add_argument("--only", nargs="*", default=None, help="with --look/--check: case prefixes")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    if args.check:
        return check()
    if args.look is not None:
        return look(args.look, args.only)
    t0 = time.process_time()
    data = json.loads(H2.REF_PATH.read_text())
    if args.write_reference:
        if KEY in data:
            raise SystemExit(f"{KEY} is frozen: its reference planes are already stored")
        H2.write_frozen(data, KEY, ABOUT, cases())
        return
    rows = []
    out_dir = args.out / "ostium" / KEY
    t_cases = 0.0
    for nm, m, r, has in cases():
        r = H2.frozen_reference(data, KEY, nm, m, r)
        t = time.process_time()
        row = B.evaluate(nm, m, r, has_laa=has, out_dir=out_dir, render=args.render != "none",
                         render_if=None if args.render == "all" else (lambda row: not row["result"].startswith("ok")))
        t_cases += time.process_time() - t
        rows.append(row)
        print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
    path = args.out / args.results_name
    B._write(path, TITLE + (f" -- {args.label}" if args.label else ""), rows)
    lines = summary(rows)
    cpu = (f"CPU {time.process_time() - t0:.0f} s in all (time.process_time, one torch thread, generation "
           f"included; the cases themselves {t_cases:.0f} s).")
    with path.open("a") as fh:
        fh.write("\nBy kind (ok / refused / wrong; right = origin within 6 mm and normal within 30 deg of the "
                 "reference):\n\n" + "\n".join(lines) + "\n\n" + cpu + "\n")
    print("\n".join(lines))
    print(cpu)


if __name__ == "__main__":
    main()
