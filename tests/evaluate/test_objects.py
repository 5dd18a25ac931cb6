"""Object-level evaluation: reprojection into member and visible frames.

Cost: under 1 s on one test worker."""

import numpy as np
import pandas as pd
import pytest

from data_recipes.common import look_at
from workbench.evaluate.objects import reproject, visible_frames
from workbench.lift.mesh_index import MeshIndex
from workbench.structs import Camera, Distortion, Frame, Intrinsics

INTR = Intrinsics(300, 310, 159.5, 119.5, 320, 240)
LENS = Distortion(-0.25, 0.08, 0.001, -0.0005, -0.01)


def test_visible_frames_and_reprojection_into_visible_frames():
    from data_recipes.common import box as box_mesh
    from data_recipes.common import placed
    from workbench.structs import Mesh, Scene

    # A 1 m cube; frame 0 sees it, frame 1 looks at it through a wall, frame 2 looks away.
    parts = [
        (placed(box_mesh((1, 1, 1), 2), t=(0, 0, 0.5)), 0),
        (placed(box_mesh((4, 0.1, 4), 2), t=(0, 2, 0.5)), -1),
    ]
    vertices, faces, n = [], [], 0
    for (v, f), _ in parts:
        vertices.append(v)
        faces.append(f + n)
        n += len(v)
    mesh = Mesh(np.vstack(vertices), np.vstack(faces))
    frames = (
        Frame(0, Camera(INTR, LENS, look_at([0, -5, 2], [0, 0, 0.5]))),
        Frame(1, Camera(INTR, Distortion(), look_at([0, 5, 2], [0, 0, 0.5]))),
        Frame(2, Camera(INTR, Distortion(), look_at([0, -5, 2], [0, -10, 2]))),
    )
    scene = Scene("occluded", mesh, frames, ("cube",), "+z")
    objects = pd.DataFrame(
        {"object_id": [7], "class": ["cube"], "score": [0.9], "cx": [0.0], "cy": [0.0],
         "cz": [0.5], "sx": [1.0], "sy": [1.0], "sz": [1.0], "R": [np.eye(3).ravel().tolist()],
         "member_frame_ids": [[0]]}
    )  # fmt: skip
    index = MeshIndex(mesh.vertices, mesh.faces)
    assert visible_frames(scene, objects, index) == {7: [0]}
    # Without the wall frame 1 sees the cube too.
    alone = MeshIndex(*placed(box_mesh((1, 1, 1), 2), t=(0, 0, 0.5)))
    assert visible_frames(scene, objects, alone) == {7: [0, 1]}
    both = reproject(scene, objects, "visible", alone)
    assert both["image_id"].tolist() == [0, 1]
    members = reproject(scene, objects)
    assert members["image_id"].tolist() == [0]
    np.testing.assert_allclose(members.iloc[0][["x1", "y1", "x2", "y2"]].to_numpy(float),
                               both.iloc[0][["x1", "y1", "x2", "y2"]].to_numpy(float))  # fmt: skip
    with pytest.raises(ValueError, match="into"):
        reproject(scene, objects, "all")
