"""Per-function tests of the back-projection's ray generation and per-detection reductions,
each against an independent computation (cv2 / the exact camera model, Open3D cast per
detection, plain per-detection loops).

Cost: about 4 s on one test worker."""

import cv2
import numpy as np
import pandas as pd
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from data_recipes.common import look_at
from tests.lift.test_backprojection import oracle_detections, two_cube_scene
from workbench.camera import (
    pixel_centre_rays,
    pixel_centre_rays_complete,
    pixel_centre_xy,
    pixel_rays,
)
from workbench.lift.backproject import backproject, hit_slack, vote_components
from workbench.lift.config import METHOD_NAMES, LiftConfig
from workbench.lift.mesh_index import MeshIndex
from workbench.lift.rays import detection_pixels, detection_rays, lattice_pixels
from workbench.structs import Camera, Distortion, Frame, Intrinsics

INTR = Intrinsics(300, 310, 159.5, 119.5, 320, 240)
LENS = Distortion(-0.25, 0.08, 0.001, -0.0005, -0.01)


# ------------------------------------------------------------------------ pixel-centre rays


def test_pixel_centre_rays_match_opencv_undistortion():
    table = pixel_centre_rays(INTR, LENS)
    assert table.shape == (320 * 240, 3) and table.dtype == np.float32
    assert not table.flags.writeable and pixel_centre_rays_complete(INTR, LENS)
    rng = np.random.default_rng(0)
    index = rng.integers(0, 320 * 240, 500)
    uv = np.stack([index % 320, index // 320], axis=1).astype(np.float64)
    K = INTR.K
    # OpenCV's iterative undistortion, run to convergence, as the reference.
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100000, 1e-14)
    xy = cv2.undistortPoints(uv[:, None], K, LENS.coeffs, criteria=criteria)[:, 0]
    np.testing.assert_allclose(table[index, :2], xy, atol=2e-6)  # float32 rounding
    assert np.all(table[:, 2] == 1)
    compact = pixel_centre_xy(INTR, LENS)  # what ray generation gathers from
    assert compact.flags.c_contiguous and not compact.flags.writeable
    np.testing.assert_array_equal(compact, table[:, :2])


def test_pixel_centre_rays_pinhole_is_inverse_intrinsics():
    table = pixel_centre_rays(INTR, Distortion())
    u, v = 17, 200
    expected = [(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, 1.0]
    np.testing.assert_allclose(table[v * INTR.width + u], expected, rtol=1e-6)


def test_pixel_centre_rays_mark_pixels_past_the_fold():
    strong = Distortion(-0.9)
    wide = Intrinsics(100, 100, 159.5, 119.5, 320, 240)
    table = pixel_centre_rays(wide, strong)
    gaps = np.isnan(table[:, 0])
    assert gaps.any() and not gaps[120 * 320 + 160]  # the corners fold, the centre does not
    assert not pixel_centre_rays_complete(wide, strong)


# ------------------------------------------------------------------------ lattice grid


def test_lattice_pixels_known_grid():
    index, counts = lattice_pixels(np.array([[10.0, 20.0, 26.0, 28.0]]), 4, 4096, 100, 50)
    u, v = index % 100, index // 100
    # Pixel centres 10..26 x 20..28, every 4th, centred: u 10, 14, ..., 26; v 20, 24, 28.
    assert counts.tolist() == [15]
    assert sorted(set(u.tolist())) == [10, 14, 18, 22, 26]
    assert sorted(set(v.tolist())) == [20, 24, 28]


def test_lattice_pixels_stay_in_box_and_image(rng):
    W, H = 320, 240
    x1 = rng.uniform(-50, 330, 300)
    y1 = rng.uniform(-50, 250, 300)
    boxes = np.stack([x1, y1, x1 + rng.uniform(0, 120, 300), y1 + rng.uniform(0, 90, 300)], 1)
    index, counts = lattice_pixels(boxes, 3, 200, W, H)
    assert index.dtype == np.int32 and counts.sum() == len(index)
    owner = np.repeat(np.arange(len(boxes)), counts)
    u, v = index % W, index // W
    assert counts.max() <= 200
    inside_image = (boxes[:, 2] >= -0.5) & (boxes[:, 0] <= W - 0.5)
    inside_image &= (boxes[:, 3] >= -0.5) & (boxes[:, 1] <= H - 0.5)
    assert np.all((counts > 0) == inside_image)
    # Every grid pixel lies in its box (or is the box's nearest pixel when it holds none).
    b = boxes[owner]
    slack = np.where((b[:, 2] - b[:, 0] < 1) | (b[:, 3] - b[:, 1] < 1), 1.0, 1e-9)
    assert np.all((u >= np.maximum(b[:, 0], 0) - slack) & (u <= b[:, 2] + slack))
    assert np.all((v >= np.maximum(b[:, 1], 0) - slack) & (v <= b[:, 3] + slack))
    # One box at a time gives the same pixels as the batch.
    for k in rng.choice(len(boxes), 20, replace=False):
        alone, _ = lattice_pixels(boxes[k : k + 1], 3, 200, W, H)
        np.testing.assert_array_equal(alone, index[owner == k])


def test_lattice_pixels_tiny_and_degenerate_boxes():
    boxes = np.array([[5.2, 5.3, 5.4, 5.45], [np.nan, 0, 3, 3], [400, 10, 500, 20]])
    index, counts = lattice_pixels(boxes, 8, 4096, 320, 240)
    assert counts.tolist() == [1, 0, 0] and index.tolist() == [5 * 320 + 5]


def test_detection_pixels_core_are_box_corners():
    det = {"x1": 1.5, "y1": 2.5, "x2": 30.25, "y2": 40.0}
    corners = detection_pixels(det, LiftConfig(method="core"), 320, 240)
    np.testing.assert_array_equal(corners, [[1.5, 2.5], [30.25, 2.5], [30.25, 40.0], [1.5, 40.0]])


# ------------------------------------------------------------------------ world rays


def _frames():
    return (
        Frame(0, Camera(INTR, LENS, look_at([1, -4, 2], [0, 0, 0.5]))),
        Frame(1, Camera(INTR, Distortion(), look_at([-3, 2, 3], [0, 0, 0.5]))),
        Frame(2, Camera(INTR, LENS, look_at([3, 3, 1], [0, 0, 0.5])), valid=False),
    )


@pytest.mark.parametrize("method", ["core", "dense"])
def test_detection_rays_match_pixel_rays(method, rng):
    frames = _frames()
    n = 40
    x1, y1 = rng.uniform(0, 280, n), rng.uniform(0, 200, n)
    det = pd.DataFrame(
        {
            "det_id": range(n),
            "frame_id": rng.choice([0, 1, 2, 7], n),  # 2 is invalid, 7 unknown
            "class": "coral",
            "score": 1.0,
            "x1": x1,
            "y1": y1,
            "x2": x1 + rng.uniform(1, 40, n),
            "y2": y1 + rng.uniform(1, 40, n),
        }
    )
    config = LiftConfig(method=method, dense_step_px=5)
    batch = detection_rays(det, frames, config)
    assert set(det["det_id"].to_numpy()[batch.order]) == set(
        det.loc[det["frame_id"].isin([0, 1]), "det_id"]
    )
    starts = np.cumsum(batch.counts) - batch.counts
    by_id = {f.frame_id: f for f in frames}
    for k, row in enumerate(det.to_dict("records")[i] for i in batch.order):
        camera = by_id[row["frame_id"]].camera
        pixels = detection_pixels(row, config, INTR.width, INTR.height)
        origins, directions = pixel_rays(camera, pixels)
        block = batch.rays[starts[k] : starts[k] + batch.counts[k]]
        assert len(block) == len(pixels)
        np.testing.assert_allclose(block[:, :3], origins, atol=1e-6)
        unit = block[:, 3:] / np.linalg.norm(block[:, 3:], axis=1, keepdims=True)
        np.testing.assert_allclose(unit, directions, atol=2e-6)


# ------------------------------------------------------------------------ reductions


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_backproject_matches_per_detection_reference(method):
    scene = two_cube_scene()
    _, det = oracle_detections(scene)
    mesh = scene.mesh
    index = MeshIndex(mesh.vertices, mesh.faces, mesh.class_id[mesh.faces[:, 0]])
    config = LiftConfig(method=method, dense_step_px=3)
    spec = config.spec
    boxes, stats = backproject(scene, det, index, config)
    frames = {f.frame_id: f for f in scene.frames}
    for row, box in zip(det.to_dict("records"), boxes.to_dict("records"), strict=True):
        camera = frames[row["frame_id"]].camera
        pixels = detection_pixels(row, config, camera.intrinsics.width, camera.intrinsics.height)
        origins, directions = pixel_rays(camera, pixels)
        t, face = index.cast(origins, directions)
        hit = face >= 0
        assert box["n_rays"] == len(pixels) and box["n_hits"] == hit.sum()
        points = origins[hit] + directions[hit] * t[hit, None]
        lo, hi = points.min(axis=0), points.max(axis=0)
        if spec.boxes != "hits":
            centres, slack = index.centres, hit_slack(index)
            inside = np.flatnonzero(np.all((centres >= lo - slack) & (centres <= hi + slack), 1))
            if spec.uses_classes:
                # The class's components over shared vertices: among the faces inside the box
                # (the largest, or the one the rays hit most), or over the whole mesh (whole).
                labelled = np.flatnonzero(index.face_class == 0)
                if spec.boxes == "class_faces_in_box":
                    labelled = np.intersect1d(labelled, inside)
                chosen = np.zeros(0, np.int64)
                if len(labelled):
                    graph = _face_graph(index.faces[labelled])
                    _, label = connected_components(graph, directed=False)
                    label = label[: len(labelled)]
                    of_face = dict(zip(labelled.tolist(), label.tolist(), strict=True))
                    if spec.component == "largest":
                        sizes = np.bincount(label)
                        chosen = labelled[label == label[np.argmax(sizes[label] == sizes.max())]]
                    else:
                        votes = np.bincount([of_face[f] for f in face[hit] if f in of_face])
                        if len(votes) and votes.max() > 0:
                            chosen = labelled[label == votes.argmax()]
                inside = chosen
                pts = index.vertices[index.faces[chosen]].reshape(-1, 3)
            else:
                pts = centres[inside]
            assert box["n_faces"] == len(inside)
            if len(inside) == 0:
                assert np.isnan(box["cx"]) and box["status"] != "ok"
                continue
            lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = [box["cx"], box["cy"], box["cz"]]
        size = [box["sx"], box["sy"], box["sz"]]
        np.testing.assert_allclose(centre, (lo + hi) / 2, atol=2e-5)
        np.testing.assert_allclose(size, hi - lo, atol=4e-5)
    assert stats["n_rays"] == boxes["n_rays"].sum()


def _face_graph(faces):
    n = len(faces)
    used, vertex = np.unique(faces.ravel(), return_inverse=True)
    rows, cols = np.repeat(np.arange(n), 3), vertex + n
    size = n + len(used)
    return coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(size, size))


def test_vote_components_matches_a_loop(rng):
    # A strip of 60 triangles: 3 classes in bands, each band split into 2 components by a gap.
    vertices, faces, classes = [], [], []
    for k in range(60):
        x = k + (k // 10) * 0.5  # a gap every 10 faces: separate components
        base = len(vertices)
        vertices += [[x, 0, 0], [x + 1, 0, 0], [x, 1, 0]]
        faces.append([base, base + 1, base + 2])
        classes.append((k // 20) % 3)
    # Join faces within each block of 10 through shared vertices.
    faces = np.array(faces)
    for k in range(60):
        if k % 10:
            faces[k, 0] = faces[k - 1, 1]
    index = MeshIndex(np.array(vertices, float), faces, np.array(classes))
    counts = rng.integers(0, 30, 50)
    face = rng.integers(-1, 60, counts.sum()).astype(np.int32)
    face[: counts[0]] = 5  # long runs, as neighbouring rays give
    det_class = rng.integers(-2, 3, len(counts))
    best, n_hits = vote_components(index, face, counts, det_class)
    starts = np.cumsum(counts) - counts
    assert n_hits.tolist() == [
        int((face[a : a + c] >= 0).sum()) for a, c in zip(starts, counts, strict=True)
    ]
    assert (best >= 0).sum() > 20 and (best == -1).sum() > 5  # both outcomes exercised
    labels = {}
    for c in range(3):
        members = np.flatnonzero(index.face_class == c)
        _, lab = connected_components(_face_graph(faces[members]), directed=False)
        for f, lab_f in zip(members, lab[: len(members)], strict=True):
            labels[int(f)] = (c, int(lab_f))
    parts_of = index.component_parts().of_face
    starts = np.cumsum(counts) - counts
    for i in range(len(counts)):
        hits = [f for f in face[starts[i] : starts[i] + counts[i]] if f >= 0]
        mine = [labels[f] for f in hits if labels[f][0] == det_class[i]]
        if not mine:
            assert best[i] == -1
            continue
        tally = pd.Series([lab for _, lab in mine]).value_counts()
        winners = sorted(tally[tally == tally.max()].index)
        # The component id the stage returns, for the winning local label (lowest on ties).
        expected = {parts_of[f] for f in hits if labels[f] == (det_class[i], winners[0])}
        assert {int(best[i])} == expected


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.drop(columns="score"), "missing columns \\['score'\\]"),
        (lambda d: d.assign(x2=[np.nan] + [5.0] * (len(d) - 1)), "column 'x2' has 1 non-finite"),
        (lambda d: d.assign(y2=d["y1"] - 1), "boxes have y2 < y1"),
        (lambda d: d.assign(det_id=0), "det_id 0 appears more than once"),
    ],
)
def test_backproject_rejects_bad_detections(change, message):
    scene = two_cube_scene()
    _, det = oracle_detections(scene)
    index = MeshIndex(scene.mesh.vertices, scene.mesh.faces)
    with pytest.raises(ValueError, match=message):
        backproject(scene, change(det), index, LiftConfig(method="dense"))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"method": "rays"},
        {"dense_step_px": 0},
        {"max_rays_per_detection": 0},
        {"dense_extent": "x"},
    ],
)
def test_lift_config_rejects_bad_values(kwargs):
    with pytest.raises(ValueError, match="LiftConfig"):
        LiftConfig(**kwargs)


def test_every_detection_without_a_box_says_why():
    scene = two_cube_scene()
    _, det = oracle_detections(scene)
    good = det.iloc[0]
    rows = [
        good.to_dict(),
        {**good.to_dict(), "det_id": 100, "frame_id": 99},  # no such frame
        {**good.to_dict(), "det_id": 101, "x1": 400.0, "x2": 420.0},  # right of the image
        {**good.to_dict(), "det_id": 102, "y1": 0.0, "y2": 20.0, "x1": 0.0, "x2": 319.0},  # sky
        {**good.to_dict(), "det_id": 103, "class": "sofa"},  # a class the scene lacks
    ]
    mesh = scene.mesh
    index = MeshIndex(mesh.vertices, mesh.faces, mesh.class_id[mesh.faces[:, 0]])
    boxes, stats = backproject(
        scene, pd.DataFrame(rows), index, LiftConfig(method="dense_faces_cc")
    )
    assert boxes["status"].tolist() == ["ok", "no_frame", "no_rays", "no_hits", "unknown_class"]
    assert boxes["cx"].notna().tolist() == [True, False, False, False, False]
    assert stats["status"] == {
        "no_frame": 1,
        "no_hits": 1,
        "no_rays": 1,
        "ok": 1,
        "unknown_class": 1,
    }
    dense, _ = backproject(scene, pd.DataFrame(rows), index, LiftConfig(method="dense"))
    assert dense["status"].tolist() == ["ok", "no_frame", "no_rays", "no_hits", "ok"]


def test_vote_components_with_many_distinct_components(rng):
    # 200 separate triangles of one class: 200 components; rays hit up to 150 of them, more
    # than the kernel's first tally holds.
    k = np.arange(200)
    vertices = np.stack([np.stack([k * 2.0, k * 0, k * 0], 1), np.stack([k * 2.0 + 1, k * 0, k * 0], 1), np.stack([k * 2.0, k * 0 + 1, k * 0], 1)], 1).reshape(-1, 3)  # fmt: skip
    faces = np.arange(600).reshape(200, 3)
    index = MeshIndex(vertices, faces, np.zeros(200, np.int64))
    counts = np.array([150, 40, 0, 300])
    face = np.concatenate(
        [
            rng.permutation(200)[:150],  # 150 components, one ray each: the lowest id wins
            np.r_[np.full(20, 7), np.full(20, 3)],  # a tie between 7 and 3
            np.zeros(0, int),
            np.r_[rng.integers(0, 200, 299), 199],
        ]
    ).astype(np.int32)
    best, _ = vote_components(index, face, counts, np.zeros(4, np.int64))
    of_face = index.component_parts().of_face
    expected = []
    starts = np.cumsum(counts) - counts
    for i in range(4):
        comps = of_face[face[starts[i] : starts[i] + counts[i]]]
        if len(comps) == 0:
            expected.append(-1)
            continue
        tally = np.bincount(comps)
        expected.append(int(np.flatnonzero(tally == tally.max())[0]))
    assert best.tolist() == expected


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_backproject_is_the_same_for_any_thread_count_and_repeat(method):
    import numba

    scene = two_cube_scene()
    _, det = oracle_detections(scene)
    mesh = scene.mesh
    index = MeshIndex(mesh.vertices, mesh.faces, mesh.class_id[mesh.faces[:, 0]])
    config = LiftConfig(method=method, dense_step_px=2)
    first, _ = backproject(scene, det, index, config)
    again, _ = backproject(scene, det, index, config)  # the reused ray buffer
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        single, _ = backproject(scene, det, index, config)
    finally:
        numba.set_num_threads(threads)
    for other in (again, single):
        pd.testing.assert_frame_equal(first.drop(columns="faces"), other.drop(columns="faces"))
        for a, b in zip(first["faces"], other["faces"], strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("method", ["faces_cc", "dense_faces_cc"])
def test_compiled_class_components_equal_scipys_on_the_crowded_reef(tmp_path, method):
    # The compiled union-find over each box's class faces against scipy's connected
    # components of the same faces (``_best_component``), on a reef whose same-class
    # colonies touch and whose labels carry a segmenter's errors.
    import data_recipes
    from workbench.dataio.scene_folder import read_scene
    from workbench.detect.oracle import NoisyOracle
    from workbench.lift.backproject import _best_component
    from workbench.pipelines.backprojection import mesh_index, truth_boxes

    scene = read_scene(data_recipes.run("reef_survey", tmp_path / "reef", preset="tiny", progress=False))  # fmt: skip
    det = NoisyOracle("default")(scene, truth_boxes(scene))
    index = mesh_index(scene)
    config = LiftConfig(method=method)
    boxes, _ = backproject(scene, det, index, config)
    core, _ = backproject(scene, det, index, LiftConfig(method="core" if method == "faces_cc" else "dense"))  # fmt: skip
    class_ids = {name: k for k, name in enumerate(scene.classes)}
    frames = {f.frame_id: f for f in scene.frames}
    checked = 0
    for row, box, hit_box in zip(det.to_dict("records"), boxes.to_dict("records"), core.to_dict("records"), strict=True):  # fmt: skip
        if hit_box["status"] != "ok":
            continue
        lo = np.array([hit_box[f"c{a}"] - hit_box[f"s{a}"] / 2 for a in "xyz"])
        hi = np.array([hit_box[f"c{a}"] + hit_box[f"s{a}"] / 2 for a in "xyz"])
        slack = hit_slack(index)
        inside = np.flatnonzero(np.all((index.centres >= lo - slack) & (index.centres <= hi + slack), 1))  # fmt: skip
        hits = None
        if method == "dense_faces_cc":
            camera = frames[row["frame_id"]].camera
            pixels = detection_pixels(row, config, camera.intrinsics.width, camera.intrinsics.height)  # fmt: skip
            _, hits = index.cast(*pixel_rays(camera, pixels))
        expected = _best_component(index, inside, hits, class_ids[row["class"]])
        np.testing.assert_array_equal(np.sort(box["faces"]), expected)
        checked += len(expected) > 0
    assert checked >= 5
