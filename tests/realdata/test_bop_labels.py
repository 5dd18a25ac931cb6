"""The label stage on BOP LM-O: GT-posed models as the reconstruction of each frame.

Cost: about 1 s on one test worker."""

import numpy as np

from workbench.boxes import iou_2d
from workbench.camera import transform_points
from workbench.dataio.bop import read_bop_scene, read_model, xywh_to_xyxy
from workbench.labels.pipeline import LabelConfig, label_scene
from workbench.structs import Camera, Frame, Mesh, Scene


def test_labels_on_bop_lmo_match_bbox_obj(shared_data):
    root = shared_data / "bop_lmo"
    bop = read_bop_scene(root / "test" / "000002")
    models = {}
    config = LabelConfig(min_corners_in_image=0, max_occluded_fraction=1.0, min_box_px=0)
    checked = 0
    for im_id in (3, 8, 17, 27):
        gt = bop.gt[bop.gt["im_id"] == im_id].reset_index(drop=True)
        vertices, faces, inst, n = [], [], [], 0
        for row in gt.itertuples(index=False):
            if row.obj_id not in models:
                models[row.obj_id] = read_model(root / "models_eval", row.obj_id)
            mesh = models[row.obj_id]
            vertices.append(
                transform_points(bop.object_pose(row), mesh.vertices)
            )  # camera frame = world
            faces.append(mesh.faces + n)
            inst.append(np.full(mesh.n_vertices, row.gt_index))
            n += mesh.n_vertices
        instance = np.concatenate(inst)
        classes = tuple(f"obj_{o:06d}" for o in gt["obj_id"])
        reconstruction = Mesh(np.vstack(vertices), np.vstack(faces), None, instance, instance)
        camera = bop.cameras[im_id]
        frame = Frame(0, Camera(camera.intrinsics, camera.distortion, np.eye(4)))
        # Camera y points down, so the scene's up axis is -y.
        scene = Scene(f"lmo_{im_id}", reconstruction, (frame,), classes, "-y")
        result = label_scene(scene, config)
        labels = result.frame_labels.set_index("object_id")
        assert len(result.objects) == len(gt) == 8 and result.objects["kept"].all()
        for row in gt.itertuples(index=False):
            label = labels.loc[row.gt_index]
            uv = np.array([[label[f"u{k}"], label[f"v{k}"]] for k in range(9)])
            assert np.all(np.isfinite(uv)), "every object gets its 9 projected control points"
            mesh_box = [label.mesh_x1, label.mesh_y1, label.mesh_x2, label.mesh_y2]
            assert iou_2d(mesh_box, xywh_to_xyxy(row.bbox_obj))[0, 0] >= 0.9
            checked += 1
    assert checked == 32
