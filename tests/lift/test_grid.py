"""The face-centre grid answers box queries as brute force does.

Cost: under 1 s on one test worker."""

import numpy as np

from workbench.lift.grid import CentreGrid


def test_centre_grid_box_queries_match_brute_force(rng):
    centres = rng.uniform(-5, 5, (4000, 3)) * [1, 1, 0.3]
    grid = CentreGrid(centres, 0.5)
    lo = rng.uniform(-6, 5, (60, 3))
    hi = lo + rng.uniform(0, 3, (60, 3))
    lo[3] = np.nan  # no box
    lo[4], hi[4] = [-50, -50, -50], [50, 50, 50]  # over more cells than max_cells: scanned
    lo[5], hi[5] = [20, 20, 20], [21, 21, 21]  # outside the grid
    parts, counts, got_lo, got_hi = grid.query_many(lo, hi, max_cells=2000)
    assert [len(p) for p in parts] == counts.tolist()
    for i in range(len(lo)):
        inside = np.flatnonzero(np.all((centres >= lo[i]) & (centres <= hi[i]), axis=1))
        np.testing.assert_array_equal(np.sort(parts[i]), inside)
        if len(inside):
            np.testing.assert_array_equal(got_lo[i], centres[inside].min(axis=0))
            np.testing.assert_array_equal(got_hi[i], centres[inside].max(axis=0))
        else:
            assert np.isnan(got_lo[i]).all()
        if np.isfinite(lo[i]).all():  # one box alone gives the same answer
            (single,), _, _, _ = grid.query_many(lo[i : i + 1], hi[i : i + 1], max_cells=2000)
            np.testing.assert_array_equal(single, parts[i])
    assert counts[4] == len(centres) and counts[3] == counts[5] == 0
    # The same huge box through the grid (every candidate inside: no slot to spare).
    (every,), (n_every,), _, _ = grid.query_many(lo[4:5], hi[4:5], max_cells=10**6)
    np.testing.assert_array_equal(np.sort(every), np.arange(len(centres)))
