"""Captions on pictures (``workbench.captions``) and the track colours (``workbench.palette``):
captions never overlap and stay inside the image; tracks take the palette's colours.

Cost: about 1 s on one test worker."""

import itertools

import numpy as np

from workbench.captions import Captions
from workbench.palette import NAMES, NEUTRAL, track_color


def _overlap(a, b) -> bool:
    return not (a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1])


def test_captions_at_one_anchor_do_not_overlap():
    image = np.zeros((240, 320, 3), np.uint8)
    captions = Captions(image)
    rects = [captions.put(f"chair {k}", (100, 120), (160, 180)) for k in range(5)]
    assert not any(_overlap(a, b) for a, b in itertools.combinations(rects, 2))
    # The first sits just above the box, the second just below it.
    assert rects[0][3] <= 120 and rects[1][1] >= 180
    assert image.any()  # drawn in place


def test_captions_stay_inside_the_image():
    image = np.zeros((100, 120, 3), np.uint8)
    captions = Captions(image)
    for anchor in [(-40, -20), (115, 2), (110, 99), (0, 500)]:
        x1, y1, x2, y2 = captions.put("a long caption here", anchor, anchor)
        assert 0 <= x1 and x2 < 120 and 0 <= y1 and y2 <= 100


def test_a_crowded_image_still_draws_every_caption_inside_it():
    image = np.zeros((30, 60, 3), np.uint8)
    captions = Captions(image)
    rects = [captions.put("crowd", (10, 15), (40, 20)) for _ in range(12)]
    assert len(rects) == 12 and all(
        0 <= r[0] and r[2] < 60 and 0 <= r[1] and r[3] <= 30 for r in rects
    )


def test_tracks_take_the_palette_colours_and_keep_them():
    colours = [track_color(k) for k in range(14)]
    assert all(c in NAMES and c != NEUTRAL for c in colours)
    assert all(a != b for a, b in itertools.pairwise(colours))
    assert colours[:7] == colours[7:] and track_color(3) == track_color(3)
