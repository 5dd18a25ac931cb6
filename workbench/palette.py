"""The workbench's colours, shared by recordings (viz) and notebook pictures (the stages'
plots): the Okabe-Ito palette (Okabe & Ito 2008, "Color universal design"), whose colours
stay distinct for the common forms of colour blindness. RGB tuples, 0-255."""

TRUTH = (0, 114, 178)  # blue
KEPT = (0, 158, 115)  # bluish green: kept labels, true positives, merged boxes
DROPPED = (213, 94, 0)  # vermillion: dropped labels, false positives
PREDICTED = (230, 159, 0)  # orange: detections, per-view boxes, the camera's frustum
MISSED = (204, 121, 167)  # reddish purple: missed truth
REPROJECTED = (86, 180, 233)  # sky blue: merged boxes reprojected into an image
HIGHLIGHT = (240, 228, 66)  # yellow: control points, ray hits
NEUTRAL = (150, 150, 150)  # grey: rays that missed, unlabelled surface

NAMES = {
    TRUTH: "blue", KEPT: "bluish green", DROPPED: "vermillion", PREDICTED: "orange",
    MISSED: "reddish purple", REPROJECTED: "sky blue", HIGHLIGHT: "yellow", NEUTRAL: "grey",
}  # fmt: skip

# One colour per label-stage reason (the per-frame counts).
REASON_COLORS = {
    "kept": KEPT, "too_few_vertices": (120, 80, 40), "size_ratio": PREDICTED,
    "invalid_pose": NEUTRAL, "behind_camera": (0, 0, 0), "centre_outside": REPROJECTED,
    "corners_outside": MISSED, "occluded": DROPPED, "too_small": HIGHLIGHT,
}  # fmt: skip


# Tracks cycle through the palette's seven colours (grey stays for what was refused).
TRACK_COLORS = (PREDICTED, REPROJECTED, KEPT, HIGHLIGHT, TRUTH, DROPPED, MISSED)


def track_color(track_id: int) -> tuple[int, int, int]:
    """A fixed colour per track id: the palette's colours in turn, so neighbouring ids differ
    and every colour stays readable with colour blindness."""
    return TRACK_COLORS[int(track_id) % len(TRACK_COLORS)]
