"""Discrimination on the synthetic cohort: each shape's nearest neighbour is of its own family.

The reduced version for the test suite: 2 shapes per family (8 shapes, 28 pairs: every
shape's nearest neighbour must be its one sibling), 200 vertices, random rigid motions and
alignment on (the bend and lobe directions of a family are random, so without the rotation two
chicken wings bent different ways are farther apart than either is from a straight windsock),
one direction per pair, the ``test`` preset. Measured margin: each shape's sibling is at most
0.62 x as far as its nearest shape of another family. (With one alignment start instead of the
preset's three, one shape of eight fails: the test sees a broken alignment.)
benchmarks/bench_elastic_heatmap.py runs the full version (both directions, symmetrised);
the previous reduced version (3 per family, 300 vertices, 66 pairs) took 114 s.
"""
import itertools

import numpy as np
import pytest

from laa_core.elastic import match

synthetic = pytest.importorskip("laa_core.synthetic")


@pytest.mark.slow
def test_nearest_neighbour_is_own_family():
    cohort = synthetic.make_cohort(2, seed=7, n_verts=200)
    fam = [c[1] for c in cohort]
    n = len(cohort)
    D = np.zeros((n, n))
    for i, j in itertools.combinations(range(n), 2):
        D[i, j] = D[j, i] = match(cohort[i][2], cohort[j][2], preset="test").distance
    nn = [int(np.argmin(np.where(np.arange(n) == i, np.inf, D[i]))) for i in range(n)]
    acc = np.mean([fam[i] == fam[j] for i, j in enumerate(nn)])
    np.set_printoptions(precision=1, suppress=True, linewidth=200)
    assert acc == 1.0, (acc, [(fam[i], fam[j]) for i, j in enumerate(nn)], D)
