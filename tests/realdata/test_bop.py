"""BOP LM-O scene 000002 on the real files in ../shared/data.

Cost: under 1 s on one test worker."""

import numpy as np

from workbench.boxes import box2d_from_points, iou_2d
from workbench.camera import project_camera_points, transform_points
from workbench.dataio.bop import read_bop_scene, read_model, read_models_info, xywh_to_xyxy


def test_bop_meshes_projected_with_gt_pose_match_bbox_obj(shared_data):
    root = shared_data / "bop_lmo"
    scene = read_bop_scene(root / "test" / "000002")
    info = read_models_info(root / "models_eval" / "models_info.json")
    staged = [3, 8, 17, 27]
    gt = scene.gt[scene.gt["im_id"].isin(staged)]
    assert len(gt) == 8 * len(staged)
    models = {obj_id: read_model(root / "models_eval", obj_id) for obj_id in gt["obj_id"].unique()}
    ious = []
    for row in gt.itertuples(index=False):
        camera = scene.cameras[row.im_id]
        mesh = models[row.obj_id]
        # The model's extent agrees with models_info (both in metres).
        extent = mesh.vertices.max(0) - mesh.vertices.min(0)
        expected = (
            info.set_index("obj_id").loc[row.obj_id, ["size_x", "size_y", "size_z"]].to_numpy(float)
        )
        np.testing.assert_allclose(extent, expected, rtol=0.02)
        points_cam = transform_points(scene.object_pose(row), mesh.vertices)
        uv, valid = project_camera_points(camera, points_cam)
        assert valid.all()
        K = camera.intrinsics
        box = np.clip(box2d_from_points(uv), 0, [K.width, K.height, K.width, K.height])
        ious.append(iou_2d(box, xywh_to_xyxy(row.bbox_obj))[0, 0])
    assert min(ious) >= 0.9, sorted(ious)[:3]
