"""Automatic ostium plane: find the appendage, follow it to its neck, put the plane there.

The method, in three steps (all distances in mm):

1. **Candidate tips** (:func:`find_tips`): the closed atrium is voxelised (2 mm), the
   deepest interior point is the centre of the atrial body, and the inner (through the
   blood pool) geodesic distance from it is mapped onto the surface. Protrusions
   (appendage, pulmonary veins) end in local maxima of that distance; those lying beyond
   the body's inscribed radius are candidate tips.
2. **Branch profile** (:func:`branch_profile`): from a tip, geodesic level sets on the
   surface (1 mm apart) give loops around the protrusion; their centroids form its
   centreline. A plane through each centreline point, normal to the centreline,
   cuts a cross-section (the contour containing the point); its area ``A(s)`` grows
   slowly along an appendage or vein and jumps when the plane starts cutting the
   atrial body. The **ostium** plane goes through the centreline point of the neck
   (:func:`find_neck`), orthogonal to the long axis there (the appendage's initial
   protrusion), leaning or sliding a little only when that section runs through the fold
   (:func:`plane_at_neck`); the normal points toward the tip.
3. **Which protrusion is the LAA** (:func:`find_apex`): the pulmonary veins are tubes
   of roughly constant calibre that widen into the body (an antrum) and are straight;
   the appendage is a pouch: the largest volume beyond its neck, a body wider than its
   neck (bulbous), and often bent. Each candidate gets
   ``score = volume_ml * bulbousness**2 * (0.5 + tortuosity)`` (zero for a body-sized
   neck or a squat bump, :func:`laa_score`); the best wins. Protrusions that reach a
   hole of an open atrium (an open vein) are veins and are skipped.
   With an ``apex`` point given (a landmark or a user's click), only step 2 is run.
"""
from __future__ import annotations

import logging

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from laa_core.io.mesh import TriMesh
from laa_core.surface.errors import SurfaceError
from laa_core.surface.plane import (Plane, iso_contours_faces, point_in_polygon_2d, polygon_area_2d,
                                    polygon_perimeter)
from laa_core.io.mesh_check import boundary_loops
from laa_core.surface.topology import (cap_holes, edge_counts, signed_volume, taubin_smooth, vertex_graph,
                                       vertex_normals)

log = logging.getLogger(__name__)

#: Step between geodesic level sets along a branch (mm).
STEP_MM = 1.0
#: A branch longer than this (mm) is followed no further.
MAX_BRANCH_MM = 90.0
#: The section's equivalent diameter growing by more than max(JUMP_MM, JUMP_FRACTION * D)
#: over JUMP_WINDOW_MM marks the atrial body (D: the smallest diameter in the window).
JUMP_MM = 5.0
JUMP_FRACTION = 0.35
JUMP_WINDOW_MM = 4.0
#: The ostium is never closer to the tip than this (mm) (a funnel-shaped one: MIN_FUNNEL_MM).
MIN_DEPTH_MM = 8.0
MIN_FUNNEL_MM = 12.0
#: An opening closer to the tip than this (mm) is a lobe joining the appendage; look further
#: (if the lobe is at least MIN_LOBE_MM wide).
MIN_LAA_MM = 15.0
MIN_LOBE_MM = 9.0
#: A real opening into the body stays open for at least this long along the centreline (mm).
PERSIST_MM = 6.0
#: A section with less solidity (area / convex-hull area) than this has a notch: the fold
#: between the appendage and the body (the Coumadin ridge on the vein side).
SOLID_MIN = 0.99
#: A notch this far (mm) or farther before the sections become body-sized is a fold inside
#: a lobed appendage, not its junction with the body.
MAX_OPEN_GAP_MM = 20.0
#: A branch whose sections become convex (solidity >= SOLID_TUBE, or 0.005 below the median
#: of its sections' solidity over the 15 mm from MIN_DEPTH_MM when that is lower) and appendage-sized again
#: within RETURN_MM of a notch or of an open stretch goes on as a tube there (a curled
#: appendage): that notch is not the junction with the body.
SOLID_TUBE = 0.998
RETURN_MM = 15.0
#: A notched section this many times as wide as the section before it, with sections back at
#: the appendage's calibre soon after, is the plane catching a neighbouring fold (a lobe of a
#: lobulated appendage), not the junction.
FOLD_BLIP = 1.5
#: Beyond a notch the neck moves on (at most PLATEAU_MM) while the sections stay within
#: PLATEAU_TOL_MM of the narrowest so far: the opening is where they start to widen.
PLATEAU_MM = 12.0
PLATEAU_TOL_MM = 0.5


# ---------------------------------------------------------------- step 2: a branch's profile

class LocalSections:
    """Planar sections of ``mesh`` near a point, within ``radius`` mm (fast on big meshes).

    ``sections(origin, normal)`` -> ``(area mm^2, contour (k, 3))`` of the smallest closed
    section contour around ``origin``, or None (no closed contour contains it, e.g. one
    wider than the window). :meth:`section` also gives the contour's solidity.
    ``mesh.meta["min_fold_mm"]`` (set by :func:`analysis_surface` on a staircase surface):
    a contour that lies nowhere that deep (mm) inside its convex hull counts as convex.
    """

    def __init__(self, mesh: TriMesh, radius: float = 45.0):
        self.mesh = mesh
        self.radius = float(radius)
        self.tree = cKDTree(mesh.verts[mesh.faces].mean(axis=1))
        self.min_fold_mm = mesh.meta.get("min_fold_mm")

    def __call__(self, origin: np.ndarray, normal: np.ndarray):
        sec = self.section(origin, normal)
        return None if sec is None else (sec[0], sec[1])

    def section(self, origin: np.ndarray, normal: np.ndarray):
        """``(area mm^2, contour (k, 3), solidity)`` of the smallest closed contour around
        ``origin``, or None. Solidity = area / area of its convex hull (1 for a convex
        section; a fold such as the ridge between the LAA and a vein makes it < 1). With
        ``min_fold_mm`` set, a section whose :func:`fold_depth` is less than that has
        solidity 1 (the dents of a staircase's terraces are not folds)."""
        from scipy.spatial import ConvexHull, QhullError

        pl = Plane(origin, normal)
        idx = self.tree.query_ball_point(pl.origin, self.radius)
        if not idx:
            return None
        best = None
        for loop, closed, _ in iso_contours_faces(self.mesh, pl.signed_distance(self.mesh.verts), 0.0, idx):
            if not closed:
                continue
            p2 = pl.to_2d(loop)
            if point_in_polygon_2d(np.zeros(2), p2):
                a = polygon_area_2d(p2)
                if best is None or a < best[0]:
                    best = (a, loop, p2)
        if best is None:
            return None
        a, loop, p2 = best
        try:
            ch = ConvexHull(p2)
        except QhullError:  # a degenerate (collinear) contour
            return a, loop, 1.0
        hull = float(ch.volume)
        sol = float(a / hull) if hull > 0 else 1.0
        if self.min_fold_mm is not None and sol < 1.0 and fold_depth(p2, p2[ch.vertices]) < self.min_fold_mm:
            sol = 1.0
        return a, loop, sol


def fold_depth(contour: np.ndarray, hull: np.ndarray) -> float:
    """How deep (mm) the closed 2-D ``contour`` (k, 2) reaches inside its convex hull, whose
    vertices in order are ``hull`` (h, 2): the largest distance of a contour point from the
    hull's boundary (0 for a convex contour; a fold's depth for a notched one)."""
    a, b = hull, np.roll(hull, -1, axis=0)
    ab = b - a
    t = np.einsum("pkj,kj->pk", contour[:, None] - a[None], ab) / np.maximum((ab ** 2).sum(axis=1), 1e-12)
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return float(np.linalg.norm(contour[:, None] - foot, axis=2).min(axis=1).max())


def branch_profile(mesh: TriMesh, tip: int, graph=None, max_len: float = MAX_BRANCH_MM,
                   stop_early: bool = True) -> dict:
    """Centreline and cross-section profile of the protrusion that ends at vertex ``tip``.

    Returns a dict of arrays over ``s`` (geodesic distance from the tip, mm, step
    :data:`STEP_MM`): ``s`` (m,), ``center`` (m, 3) centreline points, ``tangent`` (m, 3)
    unit vectors toward the tip, ``area`` (m,) section area mm^2 (NaN where no section
    contains the centre), ``loops`` (m,) number of geodesic level-set loops.
    """
    graph = vertex_graph(mesh) if graph is None else graph
    g = dijkstra(graph, indices=int(tip))
    reach = float(np.nanmax(g[np.isfinite(g)]))
    levels = np.arange(STEP_MM, min(max_len, 0.95 * reach), STEP_MM)
    gf = np.where(np.isfinite(g), g, 1e12)[mesh.faces]
    gmin, gmax = gf.min(axis=1), gf.max(axis=1)
    sections = LocalSections(mesh)
    centers, nloops, keep, areas, solid = [], [], [], [], []
    c = tan = None
    # Level sets and sections in batches; stop once the opening into the body is well behind.
    for b0 in range(0, len(levels), 20):
        for s_ in levels[b0:b0 + 20]:
            near = np.flatnonzero((gmin <= s_) & (gmax >= s_))
            closed = [p for p, cl, _ in iso_contours_faces(mesh, g, s_, near) if cl]
            if not closed:
                continue
            big = max(closed, key=polygon_perimeter)
            centers.append(big.mean(axis=0))
            nloops.append(len(closed))
            keep.append(s_)
        if len(centers) < 5:
            continue
        c = gaussian_filter1d(np.asarray(centers), 2.0, axis=0, mode="nearest")
        c[0] = np.asarray(centers[0])
        tan = -np.gradient(c, axis=0)
        tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
        last = b0 + 20 >= len(levels)
        upto = len(c) if last else max(len(c) - 8, 0)  # the smoothing needs a few points ahead
        for i in range(len(areas), upto):
            sec = sections.section(c[i], tan[i])
            areas.append(np.nan if sec is None else sec[0])
            solid.append(np.nan if sec is None else sec[2])
        part = {"s": np.asarray(keep[:len(areas)]), "area": np.asarray(areas), "solidity": np.asarray(solid)}
        neck = find_ostium(part) if len(areas) > 5 else None
        if (stop_early and neck and neck["rule"] in ("notch", "opening", "sharp", "funnel") and len(areas) > neck["jump"] + 16
                and part["s"][neck["index"]] >= MIN_LAA_MM):
            break
    if c is None or len(areas) < 5:
        raise SurfaceError("the protrusion at the chosen tip is too short to follow; "
                           "pick the LAA apex on the appendage itself")
    m = len(areas)
    s = np.asarray(keep[:m])
    c, tan, area = c[:m], tan[:m], np.asarray(areas)
    nloops = nloops[:m]
    return {"s": s, "center": c, "tangent": tan, "area": area, "solidity": np.asarray(solid),
            "loops": np.asarray(nloops),
            "tip": int(tip), "tip_point": mesh.verts[int(tip)].copy(), "geodesic": g}


# The two windows of the neck searches, in profile steps.
_JUMP_STEPS = max(1, int(round(JUMP_WINDOW_MM / STEP_MM)))
_PERSIST_STEPS = max(2, int(round(PERSIST_MM / STEP_MM)))


def _sections(profile: dict, start_mm: float):
    """The branch's sections for the neck searches: ``(s, dia, big, start, none)`` with the
    distances from the tip ``s`` (mm), the equivalent diameters ``dia`` (mm), ``big`` (``dia``
    with missing sections and sections much wider than their distance from the tip, which cut
    the body rather than a protrusion, set to infinity), the first index searched ``start``,
    and ``none``: the "no neck" answer when the body is reached before ``start``, else None."""
    s, a = profile["s"], profile["area"]
    dia = 2.0 * np.sqrt(a / np.pi)
    start = int(np.searchsorted(s, max(MIN_DEPTH_MM, start_mm)))
    too_wide = dia / 2.0 > s + 6.0
    big = np.where(np.isnan(dia) | too_wide, np.inf, dia)
    lo0 = int(np.searchsorted(s, start_mm))
    bad = np.flatnonzero(too_wide[lo0:])
    first_bad = lo0 + int(bad[0]) if bad.size else len(s)
    none = None
    if first_bad < start:
        none = {"index": max(first_bad - 1, 0), "jump": first_bad, "found": False, "rule": "none"}
    return s, dia, big, start, none


def _sharp_opening(big: np.ndarray, start: int, persist: int):
    """The first section ``j >= start`` after which the diameters ``big`` (mm) exceed
    ``big[j] + max(JUMP_MM, JUMP_FRACTION big[j])`` within two steps and stay above it for
    ``persist`` more: ``(j, threshold)``, or None."""
    m = len(big)
    for j in range(start, m - 2):
        d0 = big[j]
        if not np.isfinite(d0):
            continue
        thr = d0 + max(JUMP_MM, JUMP_FRACTION * d0)
        after = big[j + 2: j + 2 + persist]
        if max(big[j + 1], big[j + 2]) > thr and after.size and after.min() > thr:
            return j, thr
    return None


def _funnel_opening(s: np.ndarray, big: np.ndarray, start_mm: float, w: int):
    """The first section ``j`` (at least :data:`MIN_FUNNEL_MM` from the tip, on a tube or a
    neck: at most 2 mm growth over the previous ``w`` steps) from which every section 8-14 mm
    further is wider than ``big[j] + max(6, 0.4 big[j])``: ``(j, threshold)``, or None."""
    m = len(big)
    lo_f, hi_f = int(round(8 / STEP_MM)), int(round(14 / STEP_MM))
    for j in range(int(np.searchsorted(s, max(MIN_FUNNEL_MM, start_mm))), m - lo_f - 2):
        d0 = big[j]
        if not np.isfinite(d0):
            continue
        # Only from a tube or a neck (little growth over the last few mm): along a cone-shaped
        # appendage that widens steadily from its tip, the funnel test would fire anywhere.
        before = big[max(j - w, 0): j + 1]
        if not np.all(np.isfinite(before)) or d0 - before.min() > 2.0:
            continue
        thr = d0 + max(6.0, 0.4 * d0)
        seg = big[j + lo_f: j + hi_f]
        if seg.size >= 3 and seg.min() > thr:
            return j, thr
    return None


def find_neck(profile: dict, start_mm: float = 0.0) -> dict:
    """Where the branch of ``profile`` opens into the atrial body, and its neck.

    Works on the sections' equivalent diameters ``D = 2 sqrt(A / pi)`` (mm) and their
    solidity (area / convex-hull area); a missing section or one much wider than its
    distance from the tip counts as infinitely wide, and one wider than
    :data:`MAX_NECK_DEQ_MM` as body-sized. Searched from ``start_mm`` (at least
    :data:`MIN_DEPTH_MM`) from the tip:

    1. *notch* (the clinical junction): an appendage's sections are convex; the first
       plane that reaches the fold between the appendage and the body (the ridge with the
       left superior pulmonary vein on one side, the wall turning into the body on the
       other) cuts a section with a notch, solidity < :data:`SOLID_MIN`. The first such
       section whose next :data:`PERSIST_MM` are mostly notched or body-sized is the
       opening, if the sections become body-sized within :data:`MAX_OPEN_GAP_MM` beyond it
       (else the notch is a fold inside a lobed appendage and the search goes on);
    2. *sharp opening*: ``D`` exceeds ``D[j] + max(JUMP_MM, JUMP_FRACTION * D[j])`` within
       2 mm and stays above it for :data:`PERSIST_MM`;
       the first of 1 and 2 along the branch is the opening, and the **neck is the last
       section before it** (not the narrowest one: on a cone-shaped appendage the narrowest
       section is near the tip);
    3. neither: a *funnel* from a tube (every section 8-14 mm further is wider than
       ``D[j] + max(6, 0.4 D[j])``), then a *knee* (:func:`_knee`), else the largest
       relative widening (``found`` False).

    Returns ``{"index": i, "jump": k, "found": bool,
    "rule": "notch"|"sharp"|"funnel"|"knee"|"fallback"|"none"}`` (``k``: the opening).
    """
    s, dia, big, start, none = _sections(profile, start_mm)
    if none is not None:
        return none
    m = len(s)
    w, persist = _JUMP_STEPS, _PERSIST_STEPS
    bodyish = ~np.isfinite(big) | (big > MAX_NECK_DEQ_MM)
    sol = profile.get("solidity")
    sol = np.asarray(sol, dtype=np.float64) if sol is not None and len(sol) == m else None
    back = int(round(RETURN_MM / STEP_MM))
    # A rough surface (marching cubes of a CT) has less convex sections even along a tube:
    # "convex again" is judged against the branch's own distal sections.
    tube = SOLID_TUBE
    if sol is not None:
        base = sol[start:start + int(round(15 / STEP_MM))]
        if np.isfinite(base).any():
            tube = min(SOLID_TUBE, float(np.nanmedian(base)) - 0.005)

    def returns_to_tube(i):
        """Convex sections for 3 mm within RETURN_MM beyond i, not much wider than the one before i:
        the branch goes on as a tube (a curled or lobulated appendage whose sections briefly
        caught its own fold), not into the body."""
        if sol is None:
            return False
        before = big[max(i - 1, 0)]
        limit = min(MAX_NECK_DEQ_MM, 1.3 * before + 2.0) if np.isfinite(before) else MAX_NECK_DEQ_MM
        ok = (big[i + 1: i + 1 + back] <= limit) & (sol[i + 1: i + 1 + back] >= tube)
        run = int(round(3.0 / STEP_MM))  # for 3 mm in a row: a tube goes on, a flicker does not
        return bool(np.any(np.convolve(ok.astype(int), np.ones(run, int), "valid") >= run)) if ok.size >= run else False

    def caught_fold(i):
        """A notched section more than FOLD_BLIP times as wide as the one before it, after
        which the sections come back to the appendage's calibre (at most 1.3x) for 3 mm in a
        row within RETURN_MM: the plane briefly caught a neighbouring fold or lobe, the
        appendage goes on. Returns the index where the sections are back, or None."""
        d0 = big[i - 1] if i > 0 else np.inf
        if not (np.isfinite(d0) and big[i] > FOLD_BLIP * d0):
            return None
        run = int(round(3.0 / STEP_MM))
        ok = np.isfinite(big[i + 1: i + 1 + back]) & (big[i + 1: i + 1 + back] <= 1.3 * d0)
        for k in range(len(ok) - run + 1):
            if ok[k:k + run].all():
                return i + 1 + k
        return None

    def plateau_end(n, stop):
        """From the last convex section ``n`` before a notch: the narrowest section of the
        stretch (up to PLATEAU_MM further, before ``stop``, the body) over which the sections
        keep the neck's calibre (no wider than the narrowest so far + PLATEAU_TOL_MM). A notch
        beyond which the appendage keeps its calibre or narrows is a fold running along its
        side; the opening into the body is where the sections start to widen."""
        j, lo_d = n, big[n]
        last = min(stop - 1, n + int(round(PLATEAU_MM / STEP_MM)), m - 1)
        while j < last and np.isfinite(big[j + 1]) and big[j + 1] <= lo_d + PLATEAU_TOL_MM:
            j += 1
            lo_d = min(lo_d, big[j])
        seg = big[n:j + 1]
        return n + int(np.flatnonzero(seg <= seg.min() + 0.1)[-1])  # the narrowest (the last of near-ties)

    def reached_body(i):
        return i + 3 <= m and bool(bodyish[i:i + 3].all()) and not returns_to_tube(i)

    i_body = next((i for i in range(start, m) if reached_body(i)), m)
    found = []
    if sol is not None:
        notched = bodyish | ~(sol >= SOLID_MIN)  # NaN (no section) counts as open
        gap = int(round(MAX_OPEN_GAP_MM / STEP_MM))
        i, hi = start, min(i_body + 1, m)
        while i < hi:
            if i < i_body and sol[i] < SOLID_MIN:
                back_at = caught_fold(i)
                if back_at is not None:  # the plane caught a neighbouring fold; the tube goes on
                    i = back_at
                    continue
            if i == i_body or (sol[i] < SOLID_MIN and np.mean(notched[i:i + persist]) >= 0.5
                               and i_body - i <= gap and not returns_to_tube(i)):
                if i > start:
                    rule = "opening" if i == i_body and not sol[i] < SOLID_MIN else "notch"
                    n = plateau_end(i - 1, i_body) if rule == "notch" else i - 1
                    found.append({"index": n, "jump": n + 1, "found": True, "rule": rule, "first_index": i - 1})
                break
            i += 1
    sharp = _sharp_opening(big, start, persist)
    if sharp is not None:
        found.append({"index": sharp[0], "jump": sharp[0] + 1, "found": True, "rule": "sharp"})
    if found:
        return min(found, key=lambda r: r["jump"])
    funnel = _funnel_opening(s, big, start_mm, w)
    if funnel is not None:
        j = funnel[0]
        return {"index": int(j), "jump": int(min(j + int(round(8 / STEP_MM)), m - 1)), "found": True,
                "rule": "funnel"}
    knee = _knee(s, big, max(MIN_LAA_MM, start_mm))
    if knee is not None:
        return {"index": int(knee), "jump": int(min(knee + 1, m - 1)), "found": True, "rule": "knee"}
    aa = np.where(np.isfinite(big), big, np.nanmax(np.where(np.isfinite(big), big, np.nan)))
    ratio = aa[1:] / np.maximum(aa[:-1], 1e-9)
    ratio[: max(start - 1, 0)] = 0
    j = int(np.argmax(ratio))
    return {"index": j, "jump": int(min(j + 1, m - 1)), "found": False, "rule": "fallback"}


def _knee(s: np.ndarray, big: np.ndarray, start_mm: float):
    """Where a smoothly widening branch (no sharp opening, no funnel from a tube) starts to
    widen clearly faster: the largest rise of the slope dD/ds (4 mm on either side),
    accepted when the slope beyond is at least 0.7 mm/mm and at least 1.5x the slope before.
    Searched from ``start_mm`` up to where D becomes body-sized. Returns an index or None."""
    m = len(s)
    lo = int(np.searchsorted(s, start_mm))
    body = np.flatnonzero(~np.isfinite(big) | (big > MAX_NECK_DEQ_MM))
    body = body[body >= lo]
    hi = int(body[0]) if body.size else m
    w = max(2, int(round(4.0 / STEP_MM)))
    if hi - lo < 2 * w + 1:
        return None
    # Sections before ``lo`` may be missing (NaN or too wide near the tip: infinite in ``big``);
    # smoothing them would spread inf - inf = NaN over the first 6 mm of the search and hide a
    # knee there. They are bridged from their finite neighbours (linear; the nearest at the ends).
    d = big[:hi].astype(np.float64)
    fin = np.isfinite(d)
    if not fin.any():
        return None
    if not fin.all():
        k = np.arange(hi)
        d = np.interp(k, k[fin], d[fin])
    d = gaussian_filter1d(d, 1.5, mode="nearest")
    best, best_rise = None, 0.0
    for j in range(max(lo, w), hi - w):
        before = (d[j] - d[j - w]) / (s[j] - s[j - w])
        after = (d[j + w] - d[j]) / (s[j + w] - s[j])
        if after >= 0.7 and after >= 1.5 * max(before, 1e-9) and after - before > best_rise:
            best, best_rise = j, after - before
    return best


def find_ostium(profile: dict) -> dict:
    """The appendage's ostium along ``profile``: :func:`find_neck`, continued past openings
    closer than :data:`MIN_LAA_MM` to the tip (a secondary lobe joining the appendage's body
    of a cactus or cauliflower LAA opens there first)."""
    return _past_lobes(profile, find_neck)


def _past_lobes(profile: dict, neck_at) -> dict:
    """The first neck ``neck_at(profile, start_mm=...)`` finds, continued past lobes: while it
    lies closer than :data:`MIN_LAA_MM` to the tip and appendage-sized sections follow it, the
    next neck further from the tip is taken."""
    neck = neck_at(profile)
    s = profile["s"]
    dia = 2.0 * np.sqrt(np.where(np.isfinite(profile["area"]), profile["area"], np.inf) / np.pi)
    while neck["found"] and s[neck["index"]] < MIN_LAA_MM and neck["jump"] + 1 < len(s):
        # Beyond a lobe's neck lies the appendage's body (sections of appendage size); beyond
        # the ostium lies the atrium (body-sized or unbounded sections): then stop.
        after = dia[neck["jump"]: neck["jump"] + int(round(PERSIST_MM / STEP_MM))]
        if after.size == 0 or not np.median(after) <= MAX_NECK_DEQ_MM:
            break
        # A lobe is at least MIN_LOBE_MM wide; a narrower stub is a bump of the wall.
        if not np.max(dia[: neck["index"] + 1][np.isfinite(dia[: neck["index"] + 1])], initial=0) >= MIN_LOBE_MM:
            break
        nxt = neck_at(profile, start_mm=float(s[neck["jump"]]) + STEP_MM)
        if not nxt["found"] or not dia[nxt["index"]] <= MAX_NECK_DEQ_MM:
            break
        neck = nxt
    return neck


def _waist_neck(profile: dict, start_mm: float = 0.0) -> dict:
    """The narrowest section before the branch opens into the body (for telling the LAA from
    the veins, :func:`find_apex`; the plane itself goes at :func:`find_neck`).

    Works on the sections' equivalent diameters ``D = 2 sqrt(A / pi)`` (mm); a missing
    section or one much wider than its distance from the tip counts as infinitely wide.
    With ``margin(D) = max(JUMP_MM, JUMP_FRACTION * D)``:

    1. *sharp opening*: the first step ``j`` after which ``D`` exceeds ``D[j] + margin``
       within 2 mm and stays above it for the next :data:`PERSIST_MM` (a plane that
       briefly catches another fold of a curled appendage drops back and is ignored);
    2. *funnel*: the first ``j`` (at least :data:`MIN_FUNNEL_MM` from the tip, where the
       branch is a tube or a neck: ``D`` grew by at most 2 mm over the previous
       :data:`JUMP_WINDOW_MM`) from which every section 8-14 mm further is wider than
       ``D[j] + max(6, 0.4 D[j])``;
       when 2 only anticipates the opening of 1 (its widening is that jump), 1 wins, else
       whichever comes first along the branch is the opening;
    3. neither: a *knee* (:func:`_knee`: the widening clearly speeds up, e.g. a smooth
       windsock whose neck a coarse segmentation blurred);
    4. none of these: the largest relative widening (``found`` False).

    The ostium is the narrowest section from ``j - JUMP_WINDOW_MM`` (funnel: from ``j``)
    to the opening.
    Returns ``{"index": i, "jump": k, "found": bool, "rule": "sharp"|"funnel"|"knee"|"fallback"}``.
    """
    s, dia, big, start, none = _sections(profile, start_mm)
    if none is not None:
        return none
    m = len(s)
    w, persist = _JUMP_STEPS, _PERSIST_STEPS

    def finish(j, rule, thr=None):
        k = j + 1
        if thr is not None:
            while k < m and big[k] <= thr:
                k += 1
        # A sharp opening: the neck may lie a little before j; a funnel widens from j on.
        lo = max(start, j - w) if rule != "funnel" else j
        seg = big[lo:k]
        idx = lo + int(np.argmin(seg)) if seg.size and np.isfinite(seg).any() else max(j, 0)
        return {"index": int(idx), "jump": int(min(k, m - 1)), "found": rule != "fallback", "rule": rule}

    found = []
    sharp = _sharp_opening(big, start, persist)
    if sharp is not None:
        found.append(finish(sharp[0], "sharp", sharp[1]))
    funnel = _funnel_opening(s, big, start_mm, w)
    if funnel is not None:
        found.append(finish(funnel[0], "funnel", funnel[1]))
    if len(found) == 2 and found[0]["jump"] <= found[1]["jump"] + 2:
        return found[0]  # the funnel rule, looking ahead, saw the same sharp opening
    if found:
        # Else the first opening along the branch: a vein's funnel into its antrum ends the
        # vein there, not where the antrum meets the body further on.
        return min(found, key=lambda r: r["index"])
    knee = _knee(s, big, max(MIN_LAA_MM, start_mm))
    if knee is not None:
        return {"index": int(knee), "jump": int(min(knee + 1, m - 1)), "found": True, "rule": "knee"}
    aa = np.where(np.isfinite(big), big, np.nanmax(np.where(np.isfinite(big), big, np.nan)))
    ratio = aa[1:] / np.maximum(aa[:-1], 1e-9)
    ratio[: max(start - 1, 0)] = 0
    return finish(int(np.argmax(ratio)), "fallback")


def _waist_ostium(profile: dict) -> dict:
    """:func:`_waist_neck` continued past lobes, as :func:`find_ostium`."""
    return _past_lobes(profile, _waist_neck)


def branch_features(profile: dict, neck: dict) -> dict:
    """Shape numbers of the branch beyond its neck (for telling the LAA from a vein).

    ``volume_ml`` (sum of section areas from tip to neck), ``length_mm`` (neck's geodesic
    distance from the tip), ``neck_area_mm2``, ``bulbousness`` (largest section area beyond
    the neck / neck area, >= 1), ``tortuosity`` (centreline path length / chord - 1).
    """
    from scipy.ndimage import median_filter

    i = neck["index"]
    a = profile["area"][: i + 1]
    a = np.where(np.isnan(a), 0.0, a)
    # A median over 11 mm drops sections that briefly caught another fold (curled LAAs).
    a = median_filter(a, size=11, mode="nearest")
    c = profile["center"][: i + 1]
    neck_area = float(profile["area"][i]) if np.isfinite(profile["area"][i]) else float(np.max(a))
    path = float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) if i > 0 else 0.0
    chord = float(np.linalg.norm(c[-1] - profile["tip_point"]))
    return {
        "volume_ml": float(a.sum() * STEP_MM / 1000.0),
        "length_mm": float(profile["s"][i]),
        "neck_area_mm2": neck_area,
        "bulbousness": float(np.clip(np.max(a) / max(neck_area, 1e-9), 1.0, 4.0)),
        "body_deq_mm": float(2.0 * np.sqrt(np.percentile(a, 75) / np.pi)),
        "tortuosity": float(max(path / max(chord, 1e-9) - 1.0, 0.0)),
        "jump_found": bool(neck["found"]),
        "rule": neck.get("rule", ""),
    }


#: A neck wider than this (equivalent diameter, mm) is a bulge of the atrial body, not an
#: appendage's ostium (clinical ostia: 10-40 mm, oval, so D_eq stays below ~35 mm).
MAX_NECK_DEQ_MM = 36.0
#: No appendage holds more than this (mL; clinical LAA volumes are about 2-20 mL).
MAX_LAA_ML = 40.0


#: A typical adult left atrium's enclosed volume (mL, with its appendage and vein stubs, the
#: openings capped): the shape-model atria of ../shared (drawn from an adult population)
#: enclose 83-95 mL. Atria larger than this (dilated, as in atrial fibrillation) have larger
#: appendages, bodies and ostia (the LAA scales with the LA).
REF_ATRIUM_ML = 90.0
#: The size scale is clipped to this range: smaller atria keep the clinical limits (they
#: hold for the whole adult population), and beyond x 1.35 (an atrium of ~220 mL) the limits
#: stop growing.
SIZE_SCALE_MAX = 1.35


def size_scale(atrium: TriMesh) -> float:
    """The atrium's linear size relative to a typical adult left atrium (dimensionless, 1 to
    :data:`SIZE_SCALE_MAX`): ``(V / REF_ATRIUM_ML) ** (1/3)`` with ``V`` the volume (mL) the
    closed surface ``atrium`` encloses. The limits that describe the body or the appendage
    relative to it (the neck signs' disagreement, the widest typical neck section, the typical
    LAA numbers, the widest automatic ostium) are multiplied by it (lengths) or by its cube (volumes); the
    hard limits are not."""
    vol = abs(signed_volume(atrium)) / 1000.0
    return float(np.clip((vol / REF_ATRIUM_ML) ** (1.0 / 3.0), 1.0, SIZE_SCALE_MAX))


def laa_score(feat: dict) -> float:
    """How appendage-like a branch is (see the module docstring); 0 for non-candidates.

    Zero when no opening into the body was found, the branch is shorter than 12 mm, its neck
    or most of its sections are body-sized (:data:`MAX_NECK_DEQ_MM`: a path through the
    atrial body itself), it holds more than :data:`MAX_LAA_ML`, or it is a squat bump
    (length < 0.8 x neck diameter). The limits are absolute, not scaled with the atrium
    (:func:`size_scale`): scaled, a x1.2 kit_la_mri's body bulge (a 37 mm neck) came to
    score beside its appendage; a large atrium's appendage may then be refused, not missed.
    """
    neck_deq = 2.0 * np.sqrt(feat["neck_area_mm2"] / np.pi)
    body = MAX_NECK_DEQ_MM
    if (not feat["jump_found"] or feat["length_mm"] < 12.0 or neck_deq > body
            or feat["length_mm"] < 0.8 * neck_deq or feat.get("body_deq_mm", 0.0) > body
            or feat["volume_ml"] > MAX_LAA_ML):
        return 0.0
    return feat["volume_ml"] * feat["bulbousness"] ** 2 * (0.5 + min(feat["tortuosity"], 1.0))


# ---------------------------------------------------------------- the plane at the neck

def _tilt_directions(normal: np.ndarray, max_deg: float, n_rings: int = 2, n_around: int = 8):
    """Unit vectors within ``max_deg`` of ``normal`` (the normal itself first)."""
    pl = Plane(np.zeros(3), normal)
    u, v = pl.basis()
    dirs = [pl.normal]
    for r in range(1, n_rings + 1):
        ang = np.radians(max_deg * r / n_rings)
        for k in range(n_around):
            phi = 2 * np.pi * k / n_around
            d = np.cos(ang) * pl.normal + np.sin(ang) * (np.cos(phi) * u + np.sin(phi) * v)
            dirs.append(d / np.linalg.norm(d))
    return dirs


def neck_axis(profile: dict, i0: int) -> np.ndarray:
    """The appendage's long axis at its neck (unit (3,), toward the tip): the chord from the
    neck's centreline point to the one ``clip(0.4 s, 5, 12)`` mm closer to the tip (the
    local tangent swings where the level sets start to slide into the body)."""
    s, c = profile["s"], profile["center"]
    back = float(np.clip(0.4 * s[i0], 5.0, 12.0))
    j = int(np.searchsorted(s, s[i0] - back))
    j = min(max(j, 0), i0)
    d = c[j] - c[i0] if j < i0 else profile["tangent"][i0]
    n = float(np.linalg.norm(d))
    return profile["tangent"][i0] if n < 1e-6 else d / n


#: Before tilting the plane by the second (larger) step, the neck may slide this far (mm)
#: toward the tip to a centreline point whose section normal to the long axis is clean
#: (issue 12, session 6): readers put the plane orthogonal to the long axis (CLINICAL.md);
#: a 15 deg lean to dodge the fold put the normal 24-30 deg off the reader's on the dev
#: sets (phantom_306, asc2018 squashed), while a section a few millimetres distal is clean.
#: 3 mm is the reading uncertainty along the axis (about +-3 mm).
SLIDE_MM = 3.0


def plane_at_neck(mesh: TriMesh, profile: dict, neck: dict, max_tilt_deg: float = 15.0) -> Plane:
    """The ostium plane at the neck: orthogonal to the long axis, tilted only if needed.

    The plane goes through the neck's centreline point, normal to the appendage's long
    axis there (:func:`neck_axis`), as readers place it. If that section's outline is not
    clean (solidity < :data:`AUTO_MIN_OSTIUM_SOLIDITY`: it already cuts into the fold at the
    ridge), in this order: the plane tilted by ``max_tilt_deg / 2`` to a convex section
    (solidity >= :data:`SOLID_MIN`, no larger than 1.5x the untilted one, the most proximal
    such one when several tie); the neck slid up to :data:`SLIDE_MM` toward the tip to the
    first centreline point whose section normal to the axis is clean; the plane tilted by
    ``max_tilt_deg``; else the untilted plane (whose notched outline the verdict refuses).
    The origin is the centreline point (the centre a reader takes; the section contour's
    vertex mean is pulled toward the body by a wide or oblique section: kit_ssm_la_02 x 1.2,
    7.8 mm from the reader's origin, 2.3 mm for the centreline point); the normal points
    toward the tip. ``plane.meta["neck_index"]``: the profile index the plane went through.
    """
    i0 = neck["index"]
    sections = LocalSections(mesh)

    def convex_tilt(i, ring, ref):
        c, axis = profile["center"][i], neck_axis(profile, i)
        best = None
        for d in ring:
            sec = sections.section(c, d)
            if sec is None or sec[0] > 1.5 * ref[0] or sec[2] < SOLID_MIN:
                continue
            proximal = float((c - sec[1].mean(axis=0)) @ axis)
            if best is None or proximal > best[0]:
                best = (proximal, d)
        return None if best is None else best[1]

    axis = neck_axis(profile, i0)
    ref = sections.section(profile["center"][i0], axis)
    chosen = (i0, axis)
    if ref is not None and ref[2] < AUTO_MIN_OSTIUM_SOLIDITY:
        dirs = _tilt_directions(axis, max_tilt_deg)
        d = convex_tilt(i0, dirs[1:9], ref)
        if d is not None:
            chosen = (i0, d)
        else:
            s = profile["s"]
            slid = None
            for i in range(i0 - 1, -1, -1):
                if s[i0] - s[i] > SLIDE_MM + 1e-9 or s[i] < MIN_DEPTH_MM:
                    break
                sec = sections.section(profile["center"][i], neck_axis(profile, i))
                if sec is not None and sec[2] >= AUTO_MIN_OSTIUM_SOLIDITY:
                    slid = i
                    break
            if slid is not None:
                chosen = (slid, neck_axis(profile, slid))
            else:
                d = convex_tilt(i0, dirs[9:17], ref)
                if d is not None:
                    chosen = (i0, d)
    i, d = chosen
    origin = profile["center"][i]
    # The normal must point toward the tip (into the LAA).
    if (profile["tip_point"] - origin) @ d < 0:
        d = -d
    plane = Plane(origin, d, "auto")
    plane.meta = {"neck_index": int(i)}
    return plane


# ---------------------------------------------------------------- step 1: candidate tips

def _inside_grid(mesh: TriMesh, spacing: float):
    """Voxelise the closed ``mesh``: (inside bool (nz, ny, nx), origin (3,), spacing)."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    lo = mesh.verts.min(axis=0) - 2 * spacing
    hi = mesh.verts.max(axis=0) + 2 * spacing
    dims = np.ceil((hi - lo) / spacing).astype(int) + 1
    img = vtk.vtkImageData()
    img.SetDimensions(*[int(x) for x in dims])
    img.SetSpacing(spacing, spacing, spacing)
    img.SetOrigin(*lo)
    img.AllocateScalars(vtk.VTK_UNSIGNED_CHAR, 1)
    img.GetPointData().GetScalars().Fill(1)
    sten = vtk.vtkPolyDataToImageStencil()
    sten.SetInputData(mesh.to_pyvista())
    sten.SetOutputOrigin(*lo)
    sten.SetOutputSpacing(spacing, spacing, spacing)
    sten.SetOutputWholeExtent(img.GetExtent())
    sten.Update()
    st = vtk.vtkImageStencil()
    st.SetInputData(img)
    st.SetStencilConnection(sten.GetOutputPort())
    st.ReverseStencilOff()
    st.SetBackgroundValue(0)
    st.Update()
    arr = vtk_to_numpy(st.GetOutput().GetPointData().GetScalars()).reshape(dims[::-1])
    return arr.astype(bool), lo, spacing


def _persistent_maxima(mesh: TriMesh, val: np.ndarray, min_persistence: float) -> list[tuple[int, float]]:
    """Local maxima of a vertex function that stand out by ``min_persistence`` (its units).

    0-dimensional persistence of the super-level sets on the mesh graph: vertices are
    added from the highest value down; when two regions meet, the one with the lower peak
    dies and its persistence is ``peak - value at the meeting``. Returns
    ``[(vertex, persistence), ...]`` by decreasing persistence (the global maximum first,
    with infinite persistence).
    """
    edges, _ = edge_counts(mesh.faces)
    nbr = [[] for _ in range(mesh.n_verts)]
    for a, b in edges:
        nbr[a].append(b)
        nbr[b].append(a)
    parent = -np.ones(mesh.n_verts, dtype=np.int64)
    peak = np.zeros(mesh.n_verts, dtype=np.int64)

    def root(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    out = []
    for v in np.argsort(-val, kind="stable"):
        parent[v] = v
        peak[v] = v
        for w in nbr[v]:
            if parent[w] < 0:
                continue
            ra, rb = root(v), root(w)
            if ra == rb:
                continue
            # The region with the lower peak dies here.
            hi, lo = (ra, rb) if val[peak[ra]] >= val[peak[rb]] else (rb, ra)
            pers = float(val[peak[lo]] - val[v])
            if pers >= min_persistence:
                out.append((int(peak[lo]), pers))
            parent[lo] = hi
    out.append((int(np.argmax(val)), float("inf")))
    out.sort(key=lambda t: -t[1])
    return out


def find_tips(mesh: TriMesh, spacing: float = 2.0, min_persistence: float = 8.0,
              max_tips: int = 10) -> list[int]:
    """Vertex indices of protrusion tips (appendage, veins), most prominent first.

    A tip is a maximum of the inner geodesic distance from the body centre that stands
    out by at least ``min_persistence`` mm (see :func:`_persistent_maxima`) and lies
    beyond the body's inscribed radius.
    """
    import scipy.sparse as sp
    from scipy.ndimage import distance_transform_edt, label

    inside, lo, h = _inside_grid(mesh, spacing)
    if inside.sum() < 10:
        raise SurfaceError("the atrium surface encloses almost no volume: is it closed?")
    lab, n = label(inside)
    if n > 1:
        inside = lab == (np.argmax(np.bincount(lab.ravel())[1:]) + 1)
    edt = distance_transform_edt(inside) * h
    centre = np.unravel_index(int(np.argmax(edt)), edt.shape)
    r_body = float(edt[centre])
    idx = -np.ones(inside.shape, dtype=np.int64)
    pts = np.argwhere(inside)
    idx[tuple(pts.T)] = np.arange(len(pts))
    rows, cols, w = [], [], []
    for dz in (0, 1):
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if (dz, dy, dx) <= (0, 0, 0):
                    continue
                q = pts + (dz, dy, dx)
                ok = np.all((q >= 0) & (q < inside.shape), axis=1)
                qq = q[ok]
                tgt = idx[tuple(qq.T)]
                good = tgt >= 0
                rows.append(np.arange(len(pts))[ok][good])
                cols.append(tgt[good])
                w.append(np.full(good.sum(), h * np.sqrt(dz * dz + dy * dy + dx * dx)))
    rows, cols, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    graph = sp.coo_matrix((w, (rows, cols)), shape=(len(pts),) * 2).tocsr()
    gd = dijkstra(graph, directed=False, indices=int(idx[centre]))
    # Surface vertex -> nearest interior voxel centre (z, y, x order in pts).
    world = lo + pts[:, ::-1] * h
    dist, near = cKDTree(world).query(mesh.verts)
    val = gd[near] + dist
    val[~np.isfinite(val)] = 0.0
    peaks = _persistent_maxima(mesh, val, min_persistence)
    tips = [v for v, _ in peaks if val[v] > r_body][:max_tips]
    return tips


def _in_body(prof: dict, waist: dict, neck: dict) -> bool:
    """The waist lies beyond the junction (``neck``, :func:`find_ostium`) and its section is
    body-sized (> :data:`MAX_NECK_DEQ_MM`) while the junction's is not: a cone-shaped
    appendage (its sections widen all the way) whose "narrowest section before the opening"
    was found in the body; its junction bounds it (kit_ssm_la_06 x 1.2: the waist at 42 mm,
    43 mm across, the fold at 33 mm, 35 mm across)."""
    i, j = waist["index"], neck["index"]
    if i <= j:
        return False
    a = prof["area"]
    d = lambda k: 2.0 * np.sqrt(a[k] / np.pi) if np.isfinite(a[k]) else np.inf  # noqa: E731
    return d(i) > MAX_NECK_DEQ_MM >= d(j)


def find_apex(mesh: TriMesh, return_all: bool = False, openings: np.ndarray | None = None):
    """The LAA apex of a closed atrium (vertex index) by :func:`laa_score`; see the module doc.

    ``openings``: (n,) bool, vertices of capped holes (open veins, mitral valve): a
    protrusion that reaches one before its neck is a vein, not the appendage (the LAA is
    blind-ended). With ``return_all``, also a list of ``(tip, features, score, profile,
    neck)`` for every candidate. Raises :class:`SurfaceError` when no protrusion looks
    like an appendage.
    """
    graph = vertex_graph(mesh)
    cands = []
    for tip in find_tips(mesh):
        if openings is not None and openings[tip]:
            continue
        try:
            prof = branch_profile(mesh, tip, graph)
        except SurfaceError:
            continue
        # The branch's shape numbers beyond its narrowest section (a pouch behind a waist vs a
        # vein's tube) tell the appendage from the veins; its plane goes at the junction.
        neck = find_ostium(prof)
        waist = _waist_ostium(prof)
        if not waist["found"] or prof["s"][waist["index"]] < 12.0 or _in_body(prof, waist, neck):
            waist = neck  # a cone with no waist: its junction bounds it
        feat = branch_features(prof, waist)
        score = laa_score(feat)
        if openings is not None and openings.any():
            reach = float(np.min(prof["geodesic"][openings]))
            feat["opening_mm"] = reach
            if reach < 0.6 * feat["length_mm"]:
                score = 0.0
        cands.append((tip, feat, score, prof, neck))
    if not cands or max(c[2] for c in cands) <= 0:
        raise SurfaceError("no protrusion of the atrium looks like an appendage; "
                           "give the LAA apex (a point on its tip) or place the plane by hand")
    best = max(cands, key=lambda c: c[2])
    if return_all:
        return best[0], cands
    return best[0]


# ---------------------------------------------------------------- the public entry point

#: The analysis copy of a rough surface is smoothed over about this length (mm):
#: ``floor((SMOOTH_MM / h)^2)`` Taubin passes for a mean edge length ``h`` (a pass acts at the
#: scale of an edge); a surface with edges longer than half of it is not smoothed (one pass
#: would move it at the scale of its features: on set 5's 1,500-2,200-triangle atria, 4-5 mm
#: edges, a single pass turned 3 right cuts into refusals and 2 refusals into wrong cuts).
SMOOTH_MM = 5.0
SMOOTH_MAX_PASSES = 40
#: A wall is rough when its vertices lie farther than this fraction of its mean edge length
#: (RMS, along the normal) from the wall smoothed by ROUGH_PASSES Taubin passes (a smooth
#: wall's triangulation alone moves its vertices in proportion to the edges' size). Issue 12,
#: session 8: every development surface without vertex noise (shape models, MRI, CT marching
#: cubes, re-meshed at 0.8-2.6 mm, subdivided, decimated to 2,500+ triangles) lies at
#: 0.05-0.116; those with 0.25-0.5 mm of vertex noise (set 5's normal noise, set 2's re-meshing
#: + 0.25 mm noise) at 0.138-0.36 (two of set 2's at 0.10 and 0.12). Smoothing only the rough
#: ones leaves every other proposal as it was: smoothing all moved the marginal decisions of
#: clean atria both ways (set 4: 3 new wrong cuts for 2 fixed).
ROUGH_REL = 0.125
ROUGH_PASSES = 10


def wall_roughness(mesh: TriMesh) -> float:
    """RMS distance (mm) along the vertex normals between ``mesh`` and its copy smoothed by
    :data:`ROUGH_PASSES` Taubin passes: the wall's roughness at the scale of a few edges
    (vertex noise, staircases), not its shape."""
    smooth = taubin_smooth(mesh, ROUGH_PASSES)
    d = np.einsum("ij,ij->i", smooth.verts - mesh.verts, vertex_normals(smooth))
    return float(np.sqrt(np.mean(d ** 2)))


#: A staircase (the surface of a binary mask meshed without smoothing: marching cubes of a
#: segmentation, flat terraces one voxel or one slice apart) has much of its area on faces whose
#: normal lies within STAIR_TOL_DEG of one grid axis. The largest such area fraction of the
#: wall (the caps of its holes left out), issue 12 session 10: 0.006-0.073 on every surface of
#: the development sets bench and 1-5 (shape models, MRI, CT marching cubes smoothed, re-meshed,
#: noisy; session 9: at most 0.112 on the 26 development atria without an appendage),
#: 0.015-0.132 on set 6's blurred masks and map-like surfaces, 0.141-0.275 on its isotropic
#: 0.9-1.6 mm voxel staircases and 0.165-0.414 on its 2-3 mm thick-slice ones. The gate's
#: margin is narrow on set 6 (0.132 blurred, 0.141 the least terraced staircase).
STAIR_TOL_DEG = 5.0
STAIR_MIN_FRACTION = 0.14
#: On a staircase surface a section counts as notched only where its contour lies at least
#: STAIR_FOLD_FACTOR x the terrace step (mm, :func:`terrace_step`) inside its convex hull: the
#: terraces that survive the smoothing dent every section by a fraction of a step (solidity
#: 0.93-0.99 along the appendage's tube, where a clean tube gives 0.997+), so the area ratio
#: fired on them; a fold between the appendage and the body is deeper. Session 8's sweep of a
#: fixed depth: 1.5 mm (0.5-0.75 x the 2-3 mm slices) was best on the thick-slice staircases,
#: at most 1.0 mm (0.6-1.1 x the 0.9-1.6 mm voxels) kept the isotropic ones.
STAIR_FOLD_FACTOR = 0.6


def _face_normals(mesh: TriMesh, faces: np.ndarray | None = None):
    """``(faces (k, 3), unit normals (k, 3), areas (k,) mm^2)`` of the faces of ``mesh``
    selected by the bool mask ``faces`` (n_faces,), default all (a degenerate face: normal 0)."""
    f = mesh.faces if faces is None else mesh.faces[np.asarray(faces, bool)]
    v = mesh.verts
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    a = np.linalg.norm(n, axis=1)
    return f, n / np.maximum(a, 1e-12)[:, None], 0.5 * a


def staircase(mesh: TriMesh, faces: np.ndarray | None = None, tol_deg: float = STAIR_TOL_DEG,
              n_axes: int = 300) -> tuple[float, np.ndarray]:
    """How much of ``mesh`` is terraced: ``(fraction, axis (3,))``, the largest area fraction of
    the faces (those selected by the bool mask ``faces`` (n_faces,), default all) whose unit
    normal lies within ``tol_deg`` of one direction ``+-axis`` (unit). The directions tried are
    the normals of ``n_axes`` faces drawn with probability proportional to their area (a fixed
    seed: the same mesh gives the same answer). A smooth wall spreads its normals (fraction
    at most 0.132 on every development surface, :data:`STAIR_MIN_FRACTION`); a binary mask's
    marching-cubes surface puts a large part of its area on flat terraces (0.141-0.414): on a
    thick-slice grid the axis is the slice direction, on an isotropic one a grid axis or a
    diagonal facet's normal."""
    frac, cand = _flat_directions(mesh, faces, tol_deg, n_axes)
    if not len(frac):
        return 0.0, np.array([0.0, 0.0, 1.0])
    k = int(np.argmax(frac))
    return float(frac[k]), cand[k]


def _flat_directions(mesh: TriMesh, faces: np.ndarray | None = None, tol_deg: float = STAIR_TOL_DEG,
                     n_axes: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """``(fractions (n_axes,), directions (n_axes, 3))`` of :func:`staircase`: the normals of
    ``n_axes`` faces drawn with probability proportional to their area (a fixed seed) and the
    area fraction of the faces whose normal lies within ``tol_deg`` of each (empty arrays when
    the faces have no area)."""
    _, u, a = _face_normals(mesh, faces)
    if a.sum() <= 0:
        return np.zeros(0), np.zeros((0, 3))
    rng = np.random.default_rng(0)
    cand = u[rng.choice(len(u), n_axes, p=a / a.sum())]
    cos_tol = np.cos(np.radians(tol_deg))
    frac = np.concatenate([(np.abs(cand[k:k + 25] @ u.T) >= cos_tol) @ a for k in range(0, n_axes, 25)]) / a.sum()
    return frac, cand


#: A family of terraces (flat faces facing one direction) holding at least this share of the
#: largest family's area is one of the grid's (issue 12, session 12; :func:`grid_terrace_step`).
STAIR_FAMILY_SHARE = 0.5
#: Directions closer than this (deg) belong to one family.
STAIR_FAMILY_SEP_DEG = 20.0


def grid_terrace_step(mesh: TriMesh, faces: np.ndarray | None = None, tol_deg: float = STAIR_TOL_DEG,
                      max_families: int = 4, flat=None) -> float | None:
    """The coarsest terrace step (mm) of a staircase: the longest :func:`terrace_step` among its
    families of flat faces (directions at least :data:`STAIR_FAMILY_SEP_DEG` apart, each holding at
    least :data:`STAIR_FAMILY_SHARE` of the largest family's area; at most ``max_families``,
    largest first), or None when none lies on evenly spaced planes. A grid of 1.1 x 1.2 mm pixels
    and 2.0 mm slices meshed by marching cubes has terraces facing along each axis and diagonal
    facets between them; the largest family may be a facet's (0.8 mm apart) while the slices'
    terraces, 2.0 mm apart, dent the sections deepest. The first family is :func:`staircase`'s
    axis, so a surface with one family keeps its step. ``flat``: :func:`_flat_directions` of the
    same ``mesh``, ``faces`` and ``tol_deg`` when already computed."""
    frac, cand = _flat_directions(mesh, faces, tol_deg) if flat is None else flat
    if not len(frac):
        return None
    picked = []
    cos_sep = np.cos(np.radians(STAIR_FAMILY_SEP_DEG))
    for k in np.argsort(-frac, kind="stable"):
        if frac[k] < STAIR_FAMILY_SHARE * frac.max() or len(picked) >= max_families:
            break
        if any(abs(float(cand[k] @ p)) > cos_sep for p in picked):
            continue
        picked.append(cand[k])
    steps = [t for t in (terrace_step(mesh, p, faces, tol_deg) for p in picked) if t is not None]
    return max(steps) if steps else None


def terrace_step(mesh: TriMesh, axis: np.ndarray, faces: np.ndarray | None = None,
                 tol_deg: float = STAIR_TOL_DEG, min_coherence: float = 0.8) -> float | None:
    """The distance (mm) between the terraces of a staircase along its ``axis`` (unit (3,)),
    or None when the flat faces do not lie on evenly spaced planes.

    The faces (mask ``faces``, default all) whose normal lies within ``tol_deg`` of ``+-axis``
    are the terraces' flat tops; their positions ``t`` along the axis (face centroids, mm) lie
    on planes one grid step apart (a voxel's size, or the slice distance of a thick-slice
    scan). For each trial period ``p`` (0.3-8 mm) the area-weighted coherence
    ``|sum a exp(2 pi i t / p)| / sum a`` is 1 when every terrace sits on the comb of period
    ``p``; a comb of period ``p`` also fits ``p/2, p/3, ...``, so the step is the **longest**
    period whose coherence reaches ``min_coherence``, among those shorter than a third of the
    terraces' span (a single flat cap is coherent at every period)."""
    f, u, a = _face_normals(mesh, faces)
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    flat = (np.abs(u @ axis) >= np.cos(np.radians(tol_deg))) & (a > 0)
    if flat.sum() < 10:
        return None
    t = mesh.verts[f[flat]].mean(axis=1) @ axis
    w = a[flat]
    # Terrace positions binned at 0.01 mm (the coherence over bins, not over every face).
    t0 = t.min()
    bins = np.bincount(np.round((t - t0) / 0.01).astype(np.int64), weights=w)
    pos = np.flatnonzero(bins) * 0.01
    wb = bins[bins > 0]
    span = float(pos.max()) if len(pos) else 0.0
    periods = np.exp(np.arange(np.log(0.3), np.log(8.0), 0.002))
    periods = periods[periods <= span / 3.0]
    if not len(periods):
        return None
    coh = np.empty(len(periods))
    for k in range(0, len(periods), 200):
        ph = np.exp(2j * np.pi * pos[None, :] / periods[k:k + 200, None])
        coh[k:k + 200] = np.abs(ph @ wb) / wb.sum()
    good = np.flatnonzero(coh >= min_coherence)
    if not len(good):
        return None
    # The longest coherent period; refined to the coherence's local peak around it.
    j = int(good[-1])
    lo = j
    while lo > 0 and coh[lo - 1] >= min_coherence:
        lo -= 1
    return float(periods[lo + int(np.argmax(coh[lo:j + 1]))])


def analysis_surface(atrium: TriMesh, cap_faces: np.ndarray | None = None) -> TriMesh:
    """The copy of the closed ``atrium`` (mm; same vertices and faces) on which the appendage
    is searched and its neck measured. A rough wall (:func:`wall_roughness` above
    :data:`ROUGH_REL` times the mean edge length ``h``) notches every section's outline (0.3-0.5 mm of noise: solidity
    0.92-0.96 where a neck's oval gives 0.99+), so that the notch rule fires anywhere and the
    notched-outline check refuses right cuts (set 5: 0 of 10 right); it is Taubin-smoothed
    (:func:`laa_core.surface.topology.taubin_smooth`) with ``floor((SMOOTH_MM / h)^2)`` passes
    (at most SMOOTH_MAX_PASSES; none when ``h``, the mean edge length, exceeds SMOOTH_MM / 2).
    Other surfaces are returned as they are. ``meta["analysis_passes"]``,
    ``meta["roughness"]`` (relative to ``h``): what was done.

    A staircase (:func:`staircase` of the wall, the faces not in the bool mask ``cap_faces``
    (n_faces,) that closed its holes, at least :data:`STAIR_MIN_FRACTION`) whose terraces lie
    on evenly spaced planes (:func:`grid_terrace_step`: the coarsest grid family's step) also gets ``meta["min_fold_mm"]`` =
    :data:`STAIR_FOLD_FACTOR` x the step: its sections count as notched only where a fold
    reaches that deep (:class:`LocalSections`); the smoothing leaves a fraction of a
    2-3 mm step in every section. ``meta["staircase"]`` (the fraction), ``meta["terrace_step_mm"]``
    (None when not a staircase) and ``meta["min_fold_mm"]`` (None: the area ratio alone)."""
    e = atrium.verts[atrium.faces[:, [1, 2, 0]]] - atrium.verts[atrium.faces]
    h = float(np.linalg.norm(e, axis=2).mean())
    ratio = SMOOTH_MM / max(h, 1e-6)
    rough = wall_roughness(atrium) / h if ratio >= 2.0 else 0.0
    passes = int(min(SMOOTH_MAX_PASSES, np.floor(ratio ** 2))) if rough > ROUGH_REL else 0
    wall = None if cap_faces is None else ~np.asarray(cap_faces, bool)
    flat = _flat_directions(atrium, wall)  # staircase()'s fraction, and the families' directions
    stairs = float(flat[0].max()) if len(flat[0]) else 0.0
    step = grid_terrace_step(atrium, wall, flat=flat) if stairs >= STAIR_MIN_FRACTION else None
    out = taubin_smooth(atrium, passes)
    out.meta.update(analysis_passes=passes, roughness=rough, staircase=stairs, terrace_step_mm=step,
                    min_fold_mm=None if step is None else STAIR_FOLD_FACTOR * step)
    return out


#: A given LAA tip (apex) farther than this (mm) from the atrium surface is refused (a typo, or
#: another coordinate system); :mod:`laa_core.pipeline` checks it before anything is stored.
MAX_APEX_GAP_MM = 15.0


def propose_plane(atrium: TriMesh, apex=None, max_tilt_deg: float = 15.0,
                  appendage_points: np.ndarray | None = None) -> Plane:
    """A proposed ostium plane for the closed atrium surface ``atrium`` (mm).

    ``apex``: a point (3,) mm on or near the LAA tip (a landmark or a click); without
    it the appendage is found automatically (:func:`find_apex`). Returns a
    :class:`Plane` with ``origin`` at the neck's centreline point and ``normal``
    pointing into the LAA; ``plane.meta`` holds the apex, centreline, section-area
    profile and, for automatic detection, every candidate's features.
    ``appendage_points`` (k, 3) mm: voxel centres a segmentation labelled as appendage
    (the CNN's label 2 on a CT): the neck is then put no closer to the tip than where the
    centreline leaves that label (:func:`label_neck`), so a lobulated appendage whose
    inner folds look like a junction is kept whole. ``plane.meta["confidence"]`` (0-1)
    and ``plane.meta["reason"]`` say how sure the proposal is and why.
    Raises :class:`SurfaceError` when the appendage cannot be followed.
    """
    if atrium.n_faces < 20:
        raise SurfaceError("the atrium mesh is too small to find an appendage on")
    # Open atria (veins or mitral valve cut open): work on the surface with its holes capped.
    n_orig = atrium.n_verts
    loops = boundary_loops(atrium)
    atrium, cap_faces = cap_holes(atrium)
    openings = np.zeros(atrium.n_verts, bool)
    openings[n_orig:] = True
    for b in loops:
        openings[b] = True
    # Search and measure the neck on a denoised copy (same vertices and faces); the plane
    # applies to the user's surface.
    atrium = analysis_surface(atrium, cap_faces)
    graph = vertex_graph(atrium)
    scale = size_scale(atrium)
    meta: dict = {"size_scale": scale}
    if apex is None:
        tip, cands = find_apex(atrium, return_all=True, openings=openings)
        meta["candidates"] = [{"tip": atrium.verts[t].tolist(), "score": sc, **f} for t, f, sc, _, _ in cands]
        prof, neck = next((p, n) for t, _, _, p, n in cands if t == tip)
        meta["apex_source"] = "auto"
    else:
        apex = np.asarray(apex, dtype=np.float64).reshape(-1)
        if apex.shape != (3,) or not np.all(np.isfinite(apex)):
            raise SurfaceError("the LAA apex must be three finite numbers (x y z, mm)")
        tip = int(np.argmin(np.linalg.norm(atrium.verts - apex, axis=1)))
        gap = float(np.linalg.norm(atrium.verts[tip] - apex))
        if gap > MAX_APEX_GAP_MM:
            raise SurfaceError(f"the LAA apex is {gap:.0f} mm from the atrium surface: "
                               "give a point on the appendage's tip (same coordinates as the mesh)")
        meta["apex_given"] = apex.tolist()
        tip = snap_to_tip(atrium, tip, graph)
        prof = branch_profile(atrium, tip, graph)
        neck = find_ostium(prof)
        meta["apex_source"] = "given"
    neck = _opening_at_waist(prof, neck, scale)
    if appendage_points is not None and len(appendage_points):
        neck = label_neck(atrium, prof, neck, np.asarray(appendage_points, dtype=np.float64))
    plane = plane_at_neck(atrium, prof, neck, max_tilt_deg)
    first = neck.get("first_index", neck["index"])
    if first != neck["index"]:
        # The neck moved along a stretch of constant calibre beyond the first notch: kept only
        # when the plane there cuts a clean oval (else it slides along the fold; back to the notch).
        sec = LocalSections(atrium).section(plane.origin, plane.normal)
        if sec is None or sec[2] < AUTO_MIN_OSTIUM_SOLIDITY:
            neck = {**neck, "index": int(first), "jump": int(first) + 1}
            plane = plane_at_neck(atrium, prof, neck, max_tilt_deg)
    if plane.meta.get("neck_index", neck["index"]) != neck["index"]:
        # The neck slid toward the tip to a clean section (plane_at_neck).
        neck = {**neck, "index": int(plane.meta["neck_index"]), "slid_mm": float(
            prof["s"][neck["index"]] - prof["s"][plane.meta["neck_index"]])}
    axis = neck_axis(prof, neck["index"])
    meta.update({
        "neck_point": prof["center"][neck["index"]].tolist(),
        "neck_axis": axis.tolist(),
        "tilt_deg": float(np.degrees(np.arccos(np.clip(abs(float(axis @ plane.normal)), 0.0, 1.0)))),
        "apex": atrium.verts[tip].tolist(),
        "neck_s_mm": float(prof["s"][neck["index"]]),
        "rule": neck.get("rule", ""),
        "jump_found": neck["found"],
        "profile_s": prof["s"].tolist(),
        "profile_area": [None if not np.isfinite(a) else float(a) for a in prof["area"]],
        "centerline": prof["center"].tolist(),
    })
    meta["analysis_passes"] = atrium.meta["analysis_passes"]
    meta["min_fold_mm"] = atrium.meta["min_fold_mm"]
    if atrium.meta["analysis_passes"] or atrium.meta["min_fold_mm"] is not None:
        # The ostium's outline is judged on the denoised copy too (assess_cut): on the user's
        # rough surface the same oval is notched by the noise (on a staircase: by the terraces,
        # judged by the fold's depth).
        sec = LocalSections(atrium).section(plane.origin, plane.normal)
        meta["outline_solidity"] = None if sec is None else float(sec[2])
    waist = _waist_ostium(prof)
    meta["waist_s_mm"] = float(prof["s"][waist["index"]]) if waist["found"] else None
    meta["confidence"], meta["reason"] = _confidence(prof, neck, cands if apex is None else None, tip, scale)
    if meta["tilt_deg"] > 0.5 * max_tilt_deg + 1.0:
        # Only the larger lean gave a clean outline: the fold crosses the section orthogonal
        # to the long axis at the neck, at half the lean and up to SLIDE_MM toward the tip, so
        # the junction is not where the plane orthogonal to the axis (the readers' plane)
        # meets it cleanly; the lean itself is half the 30 deg a reader's normal may differ.
        # On the dev sets 2 of the 3 such cuts were wrong (phantom_306 30.4 deg, asc2018
        # squashed 24 deg / 6.2 mm; kit_ssm_la_02 bent 17 deg was right): x 0.55 as for the
        # other ambiguities (a second protrusion, a vein-like tube), i.e. refused.
        meta["confidence"] = float(round(meta["confidence"] * TILT_FACTOR, 3))
        meta["reason"] += (f"; the plane had to lean {meta['tilt_deg']:.0f} deg off the appendage's long axis "
                           "to avoid the fold (the junction is oblique or unclear there)")
    if meta["waist_s_mm"] is not None and abs(meta["waist_s_mm"] - meta["neck_s_mm"]) > DISAGREE_MM * scale:
        # Two independent signs of the neck (the junction's fold or widening, and the
        # narrowest section before the opening) far apart: one of them is on something else.
        meta["confidence"] = float(round(meta["confidence"] * 0.7, 3))
        meta["reason"] += (f"; the narrowest section ({meta['waist_s_mm']:.0f} mm from the tip) and the "
                           f"junction ({meta['neck_s_mm']:.0f} mm) disagree")
    if meta["analysis_passes"]:
        # Say so: the user sees a rough surface, the numbers came from its smoothed copy.
        meta["reason"] += (f"; the wall is rough (roughness {atrium.meta['roughness']:.2f} x the mean edge), "
                           f"so the neck was found on a copy smoothed by {meta['analysis_passes']} Taubin passes")
    if meta["min_fold_mm"] is not None:
        meta["reason"] += (f"; the wall is a staircase (terraces {atrium.meta['terrace_step_mm']:.1f} mm apart), "
                           f"so a section counted as notched only where a fold reaches {meta['min_fold_mm']:.1f} mm "
                           "inside its outline")
    plane.meta = meta
    return plane


def _opening_at_waist(prof: dict, neck: dict, scale: float = 1.0) -> dict:
    """An opening found without a fold (rule "opening": the last section before the
    sections become body-sized, :data:`MAX_NECK_DEQ_MM`) moved back to the branch's waist
    (:func:`_waist_ostium`, the narrowest section before its opening) when that lies before
    it and within :data:`DISAGREE_MM` x ``scale`` (the two signs of one neck). Without a fold
    the neck is where the cross-section starts to open into the body; an appendage that
    flares gradually reaches body size 5-12 mm later (phantoms 305, 400, 401, 403: the
    waist within 4 mm of the true ostium, the body-size rule 6-12 mm into the body).
    Rule "opening-waist" (same trust as "opening"); other necks are returned unchanged."""
    if neck.get("rule") != "opening":
        return neck
    waist = _waist_ostium(prof)
    if not waist["found"]:
        return neck
    s_w, s_n = float(prof["s"][waist["index"]]), float(prof["s"][neck["index"]])
    if not (MIN_DEPTH_MM <= s_w < s_n and s_n - s_w <= DISAGREE_MM * scale):
        return neck
    return {**neck, "index": int(waist["index"]), "rule": "opening-waist", "first_index": int(waist["index"])}


#: The neck (junction) and the branch's narrowest section before its opening
#: (:func:`_waist_ostium`) farther apart than this (mm, about half a typical LAA depth):
#: confidence x 0.7. Times :func:`size_scale` (depths grow with the atrium).
DISAGREE_MM = 15.0

#: A branch whose section diameter varies less than this (std / mean over 30-90 % of its
#: length) and that joins the body without a fold is vein-like (automatic detection only).
VEIN_CV = 0.12

#: Confidence factor when only the larger tilt of :func:`plane_at_neck` gave a clean outline.
TILT_FACTOR = 0.55

#: A second protrusion scoring above this fraction of the best is a rival (the same bound
#: as the "stands out only moderately" factor x 0.8 of :func:`_confidence`).
RIVAL_RATIO = 0.5
#: ... and above this fraction it scores "almost as high" (x 0.55, refused when automatic).
CLOSE_RIVAL_RATIO = 0.75
#: A vein-like tube (:data:`VEIN_CV`) costs x 0.55 (refused) when a rival scores too: an
#: atrium without an appendage whose veins are closed offers several such tubes of similar
#: score (asc2018 without its appendage: the chosen vein's rival at 0.64-0.70). When no other
#: protrusion scores above half as much it is x 0.7 instead: a "sharp" neck (0.85) is then kept
#: but flagged unsure (0.6; UNSURE_BELOW), a weaker rule is refused. Session 7, on the dev sets:
#: 4 right cuts of shape-model appendages that are tube-like after re-meshing or smoothing
#: (kit_ssm_la_01 / 03, no rival at all) were refused by the x 0.55; no wrong cut was added.
LONE_TUBE_FACTOR = 0.7
#: The neck rules that found no fold at the junction.
NO_FOLD_RULES = ("opening", "opening-waist", "knee", "funnel", "fallback", "none")
#: No pouch beyond the waist: the widest section beyond the neck within 2 % (area) of the
#: neck's (``bulbousness`` is clipped at 1, and its 11 mm median filter leaves ~1 % noise).
FUNNEL_BULB = 1.02
#: A funnel (no fold, no pouch) with a rival: x 0.55, as the other ambiguities (refused). A
#: closed pulmonary vein is such a funnel, and an atrium without an appendage offers several
#: (kit_la_mri without its appendage, three dev copies: a closed vein cut as an appendage at
#: 0.56-0.70, its rivals at 0.44-0.68 of its score; the CT fixture warped with a hole near the
#: neck: a lobe of the body 55 mm away, rival 0.29). The appendages that open without a fold
#: (phantoms 305, 400, 401, kit_ssm_la_04 re-meshed; on the dev sets every right cut by a
#: no-fold rule with no pouch) are funnels too, but no other protrusion scores at all (0.00).
FUNNEL_FACTOR = 0.55
#: A rival for a funnel: another protrusion scoring above a quarter of the best (dev: right
#: funnels 0.00, wrong ones 0.29-0.68; a quarter is the round bound in that gap).
FUNNEL_RIVAL = 0.25
#: "Another protrusion scores almost as high" (above CLOSE_RIVAL_RATIO: x 0.55) is only x 0.8
#: (as a moderate rival) when the chosen branch is a pouch (bulbousness > FUNNEL_BULB) behind
#: a fold (rule "notch") and every such rival is a funnel. Dev (session 7): kit_la_mri re-meshed,
#: Taubin-smoothed and warped with a side hole, right cuts, were refused for a closed vein
#: 100 mm away (a funnel, 79-88 % of the score); no atrium without an appendage had a pouch
#: behind a fold chosen.
POUCH_VS_FUNNEL_FACTOR = 0.8

#: Confidence of a neck found by each rule of :func:`find_neck` (before other checks).
RULE_CONFIDENCE = {"label": 0.85, "notch": 0.9, "sharp": 0.85, "opening": 0.7, "opening-waist": 0.7,
                   "funnel": 0.6, "knee": 0.5,
                   "fallback": 0.2, "none": 0.1}
_RULE_WORDS = {"label": "the CT segmentation's appendage label ends there",
               "notch": "the first notched section (the fold at the ridge) is the junction",
               "sharp": "the sections widen abruptly into the body there",
               "opening": "the sections widen into the body there, with no fold",
               "opening-waist": "the narrowest section before the sections widen into the body, with no fold",
               "funnel": "the branch widens as a funnel there",
               "knee": "the widening speeds up there (a weak sign)",
               "fallback": "no clear junction with the body was found",
               "none": "the branch is body-sized from its tip"}


def _confidence(prof: dict, neck: dict, cands, tip: int, scale: float = 1.0) -> tuple[float, str]:
    """``(confidence in [0, 1], reason)`` for a proposal: the neck rule's trust, how clearly
    the chosen protrusion beats the others (automatic detection only), and whether the
    neck's size and depth are those of an appendage (the widest neck times ``scale``,
    :func:`size_scale`)."""
    rule = neck.get("rule", "fallback")
    conf = RULE_CONFIDENCE.get(rule, 0.3)
    s_neck = float(prof["s"][neck["index"]])
    a = prof["area"][neck["index"]]
    d_neck = float(2.0 * np.sqrt(a / np.pi)) if np.isfinite(a) else float("nan")
    why = [f"neck {s_neck:.0f} mm from the tip: {_RULE_WORDS.get(rule, rule)}"]
    if cands is not None:
        scores = sorted((c[2] for c in cands), reverse=True)
        others = len(cands) - 1
        ratio = scores[1] / scores[0] if len(scores) > 1 and scores[0] > 0 else 0.0
        bulb = next((c[1]["bulbousness"] for c in cands if c[0] == tip), None)
        close = [c for c in cands if c[0] != tip and c[2] > CLOSE_RIVAL_RATIO * scores[0]]
        # A pouch behind a fold against funnels (no fold, no pouch: closed veins score by their
        # volume): only as doubtful as a moderate rival.
        pouch_vs_funnels = (rule == "notch" and bulb is not None and bulb > FUNNEL_BULB
                            and all(c[1]["bulbousness"] <= FUNNEL_BULB for c in close))
        if len(scores) > 1 and scores[1] > 0:
            if ratio > CLOSE_RIVAL_RATIO and pouch_vs_funnels:
                conf *= POUCH_VS_FUNNEL_FACTOR
                why.append(f"another protrusion scores almost as high (score {scores[1]:.1f} vs "
                           f"{scores[0]:.1f}) but is a funnel, this one a pouch behind a fold")
            elif ratio > CLOSE_RIVAL_RATIO:
                conf *= 0.55
                why.append(f"another protrusion looks almost as much like an appendage "
                           f"(score {scores[1]:.1f} vs {scores[0]:.1f})")
            elif ratio > RIVAL_RATIO:
                conf *= 0.8
                why.append(f"it stands out from {others} other protrusions only moderately "
                           f"(score {scores[0]:.1f} vs {scores[1]:.1f})")
            else:
                why.append(f"it stands out from {others} other protrusions "
                           f"(score {scores[0]:.1f} vs {scores[1]:.1f})")
        else:
            why.append("no other protrusion looks like an appendage")
        # A tube of near-constant calibre that joins the body without a fold is what a vein
        # looks like: an atrium whose appendage is missing offers only those.
        s_, a_ = prof["s"], prof["area"]
        mid = (s_ >= 0.3 * s_neck) & (s_ <= 0.9 * s_neck) & np.isfinite(a_)
        if rule in ("sharp", "opening", "opening-waist") and mid.sum() >= 5:
            dm = 2.0 * np.sqrt(a_[mid] / np.pi)
            cv = float(np.std(dm) / max(np.mean(dm), 1e-9))
            if cv < VEIN_CV:
                # With a rival (above RIVAL_RATIO) this is what an atrium without an appendage
                # offers: several closed veins alike; alone, it is more likely the appendage.
                rival = ratio > RIVAL_RATIO
                conf *= 0.55 if rival else LONE_TUBE_FACTOR
                why.append(f"it is a tube of near-constant calibre (variation {100 * cv:.0f} %) joining the "
                           "body without a fold, as a pulmonary vein does"
                           + ("" if rival else " (but no other protrusion scores above half as much)"))
        if rule in NO_FOLD_RULES and bulb is not None and bulb <= FUNNEL_BULB and ratio > FUNNEL_RIVAL:
            conf *= FUNNEL_FACTOR
            why.append("it is a funnel: its sections widen from the tip all the way into the body, with no "
                       "fold at the junction and no pouch beyond a waist, as a closed vein or a bump of the "
                       f"body does, and another protrusion scores {100 * ratio:.0f} % as much")
    if not (10.0 <= d_neck <= 35.0 * scale):
        conf *= 0.6
        why.append(f"its section there is {d_neck:.0f} mm across (appendage ostia: 10-{35.0 * scale:.0f} mm)")
    if s_neck < 12.0:
        conf *= 0.6
        why.append(f"it is only {s_neck:.0f} mm deep")
    return float(round(conf, 3)), "; ".join(why)


#: A centreline point farther than this (mm) from every labelled appendage voxel is outside
#: the label (about two voxels of a 1.5 mm grid).
LABEL_GAP_MM = 2.5


def label_neck(mesh: TriMesh, profile: dict, neck: dict, points: np.ndarray) -> dict:
    """The neck moved to the narrowest section of the last 6 mm before the centreline leaves
    the appendage label, if that is farther
    from the tip than the shape's neck (a fold inside a lobulated appendage is not its
    junction). ``points`` (k, 3): labelled voxel centres, mm. The label's end: the first
    centreline point beyond which three in a row lie more than :data:`LABEL_GAP_MM` from
    the label. The shape's neck is kept when it is farther (a segmentation may miss part
    of a poorly filled appendage) or when the tip itself is outside the label."""
    c = profile["center"]
    d = cKDTree(points).query(c)[0]
    out = d > LABEL_GAP_MM
    if out[: max(3, len(out) // 10)].all():
        return neck  # the branch is not the labelled appendage
    k = next((i for i in range(len(out) - 2) if out[i:i + 3].all()), len(out) - 1)
    i = max(k - 1, 0)
    if i <= neck["index"]:
        return neck
    # The narrowest section (normal to the long axis, as the plane will be) over the label's
    # last 6 mm: the neck proper, not a section that already slides along the body wall.
    lo = max(neck["index"] + 1, i - int(round(6.0 / STEP_MM)))
    sections = LocalSections(mesh)
    areas = []
    for k in range(lo, i + 1):
        sec = sections.section(profile["center"][k], neck_axis(profile, k))
        areas.append(np.inf if sec is None else sec[0])
    if np.isfinite(areas).any():
        i = lo + int(np.argmin(areas))
    jump = min(i + 1, len(profile["s"]) - 1)
    return {"index": int(i), "jump": int(jump), "found": True, "rule": "label"}


def snap_to_tip(mesh: TriMesh, vertex: int, graph=None, radius_mm: float = 30.0) -> int:
    """The protrusion tip (:func:`find_tips`) nearest along the surface to ``vertex`` (a
    click on the appendage near its tip), if one lies within ``radius_mm``; else
    ``vertex`` itself. Lets a click anywhere on the distal appendage start at its tip."""
    graph = vertex_graph(mesh) if graph is None else graph
    try:
        tips = find_tips(mesh)
    except SurfaceError:
        return int(vertex)
    g = dijkstra(graph, indices=int(vertex), limit=radius_mm)
    near = [(g[t], t) for t in tips if np.isfinite(g[t])]
    return int(min(near)[1]) if near else int(vertex)


#: Typical adult LAA numbers (CLINICAL.md): outside them a cut is doubted (lengths times the
#: atrium's size scale ``plane.meta["size_scale"]``, volumes times its cube: a dilated atrium
#: has a larger appendage), outside the hard limits it is refused (absolute: no appendage is
#: larger). (volume mL, ostium maximum diameter mm, depth mm)
TYPICAL = {"volume_ml": (2.0, 15.0), "ostium_dmax_mm": (15.0, 35.0), "depth_mm": (15.0, 50.0)}
HARD = {"volume_ml": (0.5, 40.0), "ostium_dmax_mm": (8.0, 50.0), "depth_mm": (8.0, 70.0)}
_WHAT = {"volume_ml": ("volume", "mL"), "ostium_dmax_mm": ("ostium max diameter", "mm"),
         "depth_mm": ("depth", "mm")}
#: An automatic cut is refused beyond these (a given tip only warns): an ostium wider than
#: clinical ostia (CLINICAL.md: about 10-40 mm; times the atrium's size scale
#: ``plane.meta["size_scale"]``, :func:`size_scale`, up to the hard 50 mm), or a notched outline (the plane runs through
#: a fold of the wall instead of across the neck; a neck's outline is an oval, solidity ~1).
AUTO_MAX_DMAX_MM = 40.0
AUTO_MIN_OSTIUM_SOLIDITY = 0.97
#: A cut shallower than this fraction of its ostium's minimum diameter is a stump or a bump
#: of the body, not a pouch: confidence x STUMP_FACTOR (as the other ambiguities: an
#: automatic cut is refused, one from a given tip is flagged). Session 7, on the dev sets:
#: every right cut kept is at least 0.70 x as deep as its ostium's minimum diameter
#: (kit_ssm_la_02, the shallowest appendage, 0.70-0.77); the cuts on atria without an
#: appendage 0.60-0.64 (the CT fixture's bump where its appendage was: 14 mm deep, 22 mm
#: across, kept at 0.55 before; asc2018's and the CT's closed veins, refused for other signs).
#: Two thirds lies between; the margin is narrow, so the factor is a confidence, not a limit.
STUMP_DEPTH_RATIO = 2.0 / 3.0
STUMP_FACTOR = 0.55
#: An automatic proposal less sure than this is refused (the user clicks the LAA tip).
REFUSE_BELOW = 0.5
#: Below this it is kept but flagged "unsure: check it".
UNSURE_BELOW = 0.6


#: A number outside its typical range lowers the confidence by up to x 0.7, reached this
#: far (relative) beyond the range; just beyond it, less: moving the plane 1 mm changes the
#: volume by 10-15 % (CLINICAL.md), so a volume 15 % over the range is one millimetre of
#: reading, not a sign of a wrong cut (nor are 25 % over on a diameter or depth read +- 3 mm).
ATYPICAL_RAMP = 0.25


def _atypical_factor(v: float, lo: float, hi: float) -> float:
    """Confidence factor for a value ``v`` outside ``[lo, hi]``: 1 at the bound, falling
    linearly to 0.7 at :data:`ATYPICAL_RAMP` (relative) beyond it and 0.7 further out."""
    excess = v / hi - 1.0 if v > hi else lo / max(v, 1e-9) - 1.0
    return 1.0 - 0.3 * min(max(excess, 0.0) / ATYPICAL_RAMP, 1.0)


def assess_cut(plane: Plane, measurements: dict) -> dict:
    """How far to trust a proposed plane once the LAA is cut and measured.

    Starts from ``plane.meta["confidence"]`` (:func:`propose_plane`); each of volume, ostium
    maximum diameter and depth outside :data:`TYPICAL` (scaled with the atrium's size,
    ``plane.meta["size_scale"]``) multiplies it by down to 0.7 (:func:`_atypical_factor`). An automatic cut
    whose ostium is wider than :data:`AUTO_MAX_DMAX_MM` or whose outline is notched
    (``ostium_solidity`` below :data:`AUTO_MIN_OSTIUM_SOLIDITY`) is refused (from a given tip:
    x 0.7 and said). Returns
    ``{"confidence", "reason", "refused": bool, "unsure": bool}``: refused when a number is
    outside :data:`HARD`, or (automatic proposals only) when the confidence is below
    :data:`REFUSE_BELOW`; a proposal from a given apex (a click, a landmark) is refused only
    on the hard limits. A plane without proposal meta (placed by hand) gets confidence None.
    """
    meta = plane.meta or {}
    if "confidence" not in meta:
        return {"confidence": None, "reason": "placed by hand", "refused": False, "unsure": False}
    conf = float(meta["confidence"])
    why = [meta.get("reason", "")]
    refused = False
    k = float(meta.get("size_scale", 1.0))
    for key, (lo, hi) in TYPICAL.items():
        if key == "volume_ml":
            lo, hi = lo * k ** 3, hi * k ** 3
        else:
            lo, hi = lo * k, hi * k
        v = measurements.get(key)
        if v is None:
            continue
        name, unit = _WHAT[key]
        hlo, hhi = HARD[key]
        if not (hlo <= v <= hhi):
            refused = True
            why.append(f"the cut's {name} would be {v:.1f} {unit}, impossible for an appendage "
                       f"({hlo:g}-{hhi:g} {unit})")
        elif not (lo <= v <= hi):
            conf *= _atypical_factor(v, lo, hi)
            why.append(f"its {name} is {v:.1f} {unit} (typical {lo:.0f}-{hi:.0f} {unit}"
                       + (f" for an atrium of this size)" if k > 1.0 else ")"))
    depth, dmin = measurements.get("depth_mm"), measurements.get("ostium_dmin_mm")
    if depth is not None and dmin is not None and depth < STUMP_DEPTH_RATIO * dmin:
        conf *= STUMP_FACTOR
        why.append(f"the cut is a stump, not a pouch: {depth:.0f} mm deep for an ostium {dmin:.0f} mm across "
                   f"at its narrowest (an appendage is at least {STUMP_DEPTH_RATIO:.2f} x as deep)")
    auto = meta.get("apex_source") == "auto"
    dmax, sol = measurements.get("ostium_dmax_mm"), measurements.get("ostium_solidity")
    if meta.get("outline_solidity") is not None:
        sol = meta["outline_solidity"]  # a rough surface's outline, judged on its denoised copy
    outline = []
    widest = min(AUTO_MAX_DMAX_MM * k, HARD["ostium_dmax_mm"][1])
    if dmax is not None and dmax > widest:
        outline.append(f"its ostium would be {dmax:.0f} mm across (clinical ostia: up to {widest:.0f} mm"
                       + (" for an atrium of this size)" if k > 1.0 else ")"))
    if sol is not None and sol < AUTO_MIN_OSTIUM_SOLIDITY:
        outline.append(f"its outline is notched (solidity {sol:.2f}): the plane runs through a fold, "
                       "not across the neck")
    if outline:
        why.extend(outline)
        if auto:
            refused = True
        else:
            conf *= 0.7
    if auto and conf < REFUSE_BELOW:
        refused = True
    return {"confidence": round(conf, 3), "reason": "; ".join(w for w in why if w), "refused": refused,
            "unsure": (not refused) and conf < UNSURE_BELOW}
