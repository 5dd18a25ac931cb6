"""Back-projection of BOP LM-O's visible boxes onto the GT-posed meshes (real frames)."""

import numpy as np
import pandas as pd

from workbench.boxes import Box3D, box2d_from_points, iou_2d, iou_3d
from workbench.camera import pixel_rays, project, transform_points
from workbench.dataio.bop import read_bop_scene, read_model, read_models_info, xywh_to_xyxy
from workbench.lift.mesh import LiftConfig, MeshIndex, backproject, detection_pixels
from workbench.structs import Camera, Frame, Scene


def test_dense_backprojection_on_lmo(shared_data):
    root = shared_data / "bop_lmo"
    bop = read_bop_scene(root / "test" / "000002")
    info = read_models_info(root / "models_eval" / "models_info.json").set_index("obj_id")
    models = {}
    report = []
    hits_model = {}  # obj_id -> list of per-view hit points in model coordinates
    checks = []  # (image, object, visib_fract, own-mesh hit fraction, reprojected 2D IoU)
    for im_id in (3, 8, 17, 27):
        gt = bop.gt[bop.gt["im_id"] == im_id].reset_index(drop=True)
        vertices, faces, owner, n = [], [], [], 0
        for row in gt.itertuples(index=False):
            mesh = models.setdefault(row.obj_id, read_model(root / "models_eval", row.obj_id))
            vertices.append(transform_points(bop.object_pose(row), mesh.vertices))
            faces.append(mesh.faces + n)
            owner.append(np.full(mesh.n_faces, row.gt_index))
            n += mesh.n_vertices
        index = MeshIndex(np.vstack(vertices), np.vstack(faces))
        face_owner = np.concatenate(owner)
        cam = bop.cameras[im_id]
        camera = Camera(cam.intrinsics, cam.distortion, np.eye(4))
        scene = Scene(
            f"lmo_{im_id}", None, (Frame(0, camera),), tuple(f"obj_{o}" for o in gt["obj_id"])
        )
        visible = gt[gt["visib_fract"] > 0.5]
        box = np.array([xywh_to_xyxy(b) for b in visible["bbox_visib"]])
        det = pd.DataFrame({"det_id": visible["gt_index"].to_numpy(), "frame_id": 0, "class": [f"obj_{o}" for o in visible["obj_id"]],
                            "score": 1.0, "x1": box[:, 0], "y1": box[:, 1], "x2": box[:, 2], "y2": box[:, 3]})  # fmt: skip
        config = LiftConfig(method="dense", dense_step_px=3)
        view_boxes, stats = backproject(scene, det, index, config)
        for d, vb in zip(det.to_dict("records"), view_boxes.to_dict("records"), strict=True):
            origins, directions = pixel_rays(
                camera,
                detection_pixels(d, config, camera.intrinsics.width, camera.intrinsics.height),
            )
            t, face = index.cast(origins, directions)
            hit = face >= 0
            own = float(np.mean(face_owner[face[hit]] == d["det_id"]))
            lifted = Box3D([vb["cx"], vb["cy"], vb["cz"]], [vb["sx"], vb["sy"], vb["sz"]])
            uv, valid = project(camera, lifted.corners())
            iou2d = (
                float(iou_2d(box2d_from_points(uv), [d["x1"], d["y1"], d["x2"], d["y2"]])[0, 0])
                if valid.all()
                else 0.0
            )
            checks.append(
                (
                    im_id,
                    d["class"],
                    round(float(gt.set_index("gt_index").loc[d["det_id"], "visib_fract"]), 2),
                    round(own, 3),
                    round(iou2d, 3),
                )
            )
            # Against the posed model's box, in model coordinates (a single view sees the front only).
            row = gt.set_index("gt_index").loc[d["det_id"]]
            T_model_from_cam = np.linalg.inv(bop.object_pose(row))
            points = transform_points(
                T_model_from_cam, origins[hit] + directions[hit] * t[hit, None]
            )
            points = points[face_owner[face[hit]] == d["det_id"]]
            hits_model.setdefault(int(row.obj_id), []).append(points)
    ious_single, ious_merged = [], []
    for obj_id, views in hits_model.items():
        m = info.loc[obj_id]
        lo = np.array([m.min_x, m.min_y, m.min_z])
        model_box = Box3D(
            lo + np.array([m.size_x, m.size_y, m.size_z]) / 2, [m.size_x, m.size_y, m.size_z]
        )
        for p in views:
            ious_single.append(
                iou_3d(Box3D((p.min(0) + p.max(0)) / 2, p.max(0) - p.min(0)), model_box)
            )
        allp = np.vstack(views)
        merged = iou_3d(
            Box3D((allp.min(0) + allp.max(0)) / 2, allp.max(0) - allp.min(0)), model_box
        )
        ious_merged.append(merged)
        report.append(
            (
                obj_id,
                len(views),
                round(float(np.mean(ious_single[-len(views) :])), 3),
                round(merged, 3),
            )
        )
    print("image, object, visib_fract, own-mesh hits, reprojected 2D IoU:", checks)
    print("obj_id, views, mean single-view 3D IoU, merged 3D IoU:", report)
    assert len(checks) >= 10
    # Measured (README): where another object stands inside the visible box, its rays hit the
    # occluder (own-mesh fractions 0.43-1.0, median 0.93), so the 90 % holds for the median,
    # not for every object. Where the rays hit only the object (>= 0.9), the reprojected box
    # overlaps bbox_visib with IoU 0.69-0.93: an axis-aligned box in the camera frame has a
    # depth extent, whose near face projects larger than the silhouette.
    owns = np.array([own for *_, own, _ in checks])
    assert np.median(owns) >= 0.9, checks
    clean = [iou for *_, own, iou in checks if own >= 0.9]
    assert len(clean) >= 10 and min(clean) >= 0.65, checks
