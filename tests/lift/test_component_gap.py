"""faces_cc_whole components across gaps (``LiftConfig.component_gap``, ``lift.components.join_within_gap``):
checked against a brute-force point-to-triangle distance and on objects built of unwelded
parts, like the indoor recipe's furniture.

Cost: about 1 s on one test worker."""

import numpy as np
import pandas as pd
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from data_recipes.common import box as box_mesh
from data_recipes.common import look_at, placed
from workbench.camera import project
from workbench.lift.backproject import backproject
from workbench.lift.components import _near_pairs, join_within_gap
from workbench.lift.config import LiftConfig
from workbench.lift.mesh_index import MeshIndex
from workbench.structs import Camera, Distortion, Frame, Intrinsics, Mesh, Scene


def _point_triangle_distance(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(P, 3) points, (T, 3, 3) triangles -> (P, T) exact distances: to the plane where the
    foot lies inside the triangle, else to the nearest of its three edges."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    rel = points[:, None, :] - a[None]
    height = np.einsum("ptk,tk->pt", rel, normal)
    foot = points[:, None, :] - height[..., None] * normal[None]
    inside = np.ones(height.shape, bool)
    for p, q in ((a, b), (b, c), (c, a)):  # the foot is on the inner side of every edge
        side = np.einsum("ptk,tk->pt", np.cross(q - p, foot - p[None]), normal)
        inside &= side >= 0
    best = np.where(inside, np.abs(height), np.inf)
    for p, q in ((a, b), (b, c), (c, a)):
        edge = q - p
        s = np.clip(
            np.einsum("ptk,tk->pt", points[:, None, :] - p[None], edge)
            / np.einsum("tk,tk->t", edge, edge),
            0,
            1,
        )
        nearest = p[None] + s[..., None] * edge[None]
        best = np.minimum(best, np.linalg.norm(points[:, None, :] - nearest, axis=2))
    return best


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a[:, None] == a[None, :], b[:, None] == b[None, :]))


def test_join_within_gap_matches_brute_force(rng):
    # A soup of separate small triangles: each starts as its own component.
    n = 60
    corners = rng.uniform(0, 1, (n, 1, 3)) + rng.normal(0, 0.05, (n, 3, 3))
    vertices = corners.reshape(-1, 3)
    faces = np.arange(3 * n).reshape(n, 3)
    for gap in (0.02, 0.06, 0.12):
        got = join_within_gap(vertices, faces, np.arange(n), gap)
        distance = _point_triangle_distance(vertices, vertices[faces])  # (3n, n)
        owner = np.repeat(np.arange(n), 3)
        near = distance <= gap
        near[np.arange(3 * n), owner] = False
        i, j = np.nonzero(near)
        graph = coo_matrix((np.ones(len(i)), (owner[i], j)), shape=(n, n))
        _, expected = connected_components(graph, directed=False)
        assert _same_partition(got, expected), gap
        assert got.max() + 1 == len(np.unique(got))  # labels 0..K-1
    assert len(np.unique(join_within_gap(vertices, faces, np.arange(n), 0.06))) < n


def test_near_pairs_match_all_pairs(rng):
    lo = rng.uniform(0, 10, (300, 3))
    hi = lo + rng.uniform(0, 1, (300, 3))
    lo[7], hi[7] = [-1, -1, -1], [11, 11, 0.5]  # a floor under everything
    got = {tuple(p) for p in _near_pairs(lo, hi, 0.2).tolist()}
    near = np.all((lo[:, None] <= hi[None] + 0.2) & (lo[None] <= hi[:, None] + 0.2), axis=2)
    i, j = np.nonzero(np.triu(near, 1))
    assert got == set(zip(i.tolist(), j.tolist(), strict=True))
    assert len(_near_pairs(lo, hi, 0.2)) == len(got)  # each pair once


def _table(gap_to_cabinet: float):
    """A table of 5 unwelded boxes (the legs' tops lie on the top's underside, no shared
    vertices) and a cabinet box ``gap_to_cabinet`` beside its top; returns vertices, faces and
    the part of each face (5: the cabinet)."""
    parts = [placed(box_mesh((1.0, 0.6, 0.04)), t=(0, 0, 0.72))]
    for ix in (-1, 1):
        for iy in (-1, 1):
            parts.append(placed(box_mesh((0.05, 0.05, 0.7)), t=(ix * 0.4, iy * 0.2, 0.35)))
    parts.append(placed(box_mesh((0.3, 0.3, 0.74)), t=(0.65 + gap_to_cabinet, 0, 0.37)))
    vertices, faces, part, offset = [], [], [], 0
    for k, (v, f) in enumerate(parts):
        vertices.append(v)
        faces.append(f + offset)
        part.append(np.full(len(f), k))
        offset += len(v)
    return np.vstack(vertices), np.vstack(faces), np.concatenate(part)


def test_unwelded_parts_join_only_within_the_gap():
    vertices, faces, part = _table(gap_to_cabinet=0.05)
    index = MeshIndex(vertices, faces)
    every = np.arange(len(faces))
    assert len(np.unique(index.components(every))) == 6  # shared vertices: every part alone
    joined = index.components(every, gap=1e-3)
    assert len(np.unique(joined[part < 5])) == 1  # the table is one
    assert joined[part == 5][0] != joined[0]  # the cabinet, 5 cm away, stays apart
    assert len(np.unique(index.components(every, gap=0.06))) == 1
    # The same far from the origin (UTM-like coordinates, where float32 steps are 0.25 m):
    # a regression check; the float64 bounds prefilter already keeps the cabinet apart.
    far = MeshIndex(vertices + [4_000_000.0, 4_000_000.0, 0.0], faces)
    np.testing.assert_array_equal(far.components(every, gap=1e-3), joined)


def test_gap_never_joins_across_classes():
    vertices, faces, part = _table(gap_to_cabinet=0.0)  # the cabinet touches the top's edge
    face_class = np.where(part == 5, 1, 0)
    parts = MeshIndex(vertices, faces, face_class).component_parts(0.01)
    of_face = parts.of_face[: len(faces)]
    assert len(np.unique(of_face[part < 5])) == 1
    assert not np.isin(of_face[part == 5], of_face[part < 5]).any()
    assert len(parts.size) == 2


def test_faces_cc_with_a_gap_returns_the_whole_object():
    vertices, faces, part = _table(gap_to_cabinet=0.3)
    table_vertices = np.unique(faces[part < 5])
    face_class = np.where(part < 5, 0, 1)
    vertex_class = np.zeros(len(vertices), np.int32)
    vertex_class[np.unique(faces[part == 5])] = 1
    mesh = Mesh(vertices, faces, None, vertex_class, vertex_class)
    intr = Intrinsics(400, 400, 199.5, 149.5, 400, 300)
    camera = Camera(intr, Distortion(), look_at([0.3, -2.5, 1.8], [0, 0, 0.4]))
    scene = Scene("table", mesh, (Frame(0, camera),), ("table", "cabinet"), "+z")
    uv, valid = project(camera, vertices[table_vertices])
    assert valid.all()
    (x1, y1), (x2, y2) = uv.min(axis=0), uv.max(axis=0)
    det = pd.DataFrame({"det_id": [0], "frame_id": [0], "class": ["table"], "score": [1.0],
                        "x1": [x1], "y1": [y1], "x2": [x2], "y2": [y2]})  # fmt: skip
    index = MeshIndex(vertices, faces, face_class)
    pts = vertices[table_vertices]
    whole = pts.max(axis=0) - pts.min(axis=0)
    sizes = {}
    for gap in (0.0, 0.002):
        boxes, _ = backproject(
            scene, det, index, LiftConfig(method="faces_cc_whole", component_gap=gap)
        )
        assert boxes["status"][0] == "ok"
        sizes[gap] = boxes[["sx", "sy", "sz"]].to_numpy()[0]
    np.testing.assert_allclose(sizes[0.0], [1.0, 0.6, 0.04], atol=1e-9)  # the top alone
    np.testing.assert_allclose(sizes[0.002], whole, atol=1e-9)  # top and legs


@pytest.mark.parametrize("gap", [-0.01, float("nan"), float("inf")])
def test_lift_config_rejects_bad_gaps(gap):
    with pytest.raises(ValueError, match="component_gap"):
        LiftConfig(component_gap=gap)


def test_cli_component_gap_finds_the_indoor_furniture(tmp_path):
    """The indoor recipe's furniture is built of unwelded boxes, with 4 mm vertex noise: over
    shared vertices (the paper's rule) faces_cc returns seats and table tops; joining parts
    within 2 cm (5 noise sigmas) finds every object once, with the perfect oracle."""
    import json

    import data_recipes
    from workbench.cli import main

    scene_dir = data_recipes.run("indoor_rooms", tmp_path / "room", preset="tiny", progress=False)
    counts = {}
    for gap in ("0", "0.02"):
        out = tmp_path / f"bp_{gap}"
        args = ["backproject", str(scene_dir), "--oracle", "perfect", "--method", "faces_cc_whole"]
        assert main([*args, "--component-gap", gap, "--out", str(out)]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["config"]["lift"]["component_gap"] == float(gap)
        counts[gap] = summary["counts"]
    seen = counts["0.02"]["truth_objects_seen"]
    assert counts["0"]["found"] < seen
    assert counts["0.02"]["found"] == seen
    assert counts["0.02"]["duplicated"] == counts["0.02"]["false_objects"] == 0
