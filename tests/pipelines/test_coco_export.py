"""The label datasets' coco.json as pycocotools and FiftyOne read it: visible boxes in COCO's
corner convention (checked against the generator's instance images), the projected box as
bbox_obj, every frame listed, file names that open from the label folder, keypoint flags;
the truth evaluated against itself scores AP = 1 in pycocotools.

Cost: about 1 s on one test worker."""

import contextlib
import io
import json

import numpy as np
import pytest

import data_recipes
from workbench.dataio.coco import read_coco, read_coco_results, write_coco_results
from workbench.dataio.frame_images import frame_image_path, read_frame_images
from workbench.dataio.scene_folder import read_scene
from workbench.evaluate.coco import evaluate_coco
from workbench.executors import SerialExecutor
from workbench.image_boxes import boxes_from_coco, boxes_to_coco, mask_boxes
from workbench.pipelines.labels import main as run_labels


@pytest.fixture(scope="module", params=["reef_survey", "indoor_rooms"])
def exported(request, tmp_path_factory):
    """(scene, label folder, coco.json) of a tiny recipe scene: the reef's projected boxes
    are far from its objects' visible boxes; half the indoor frames have no kept label."""
    tmp = tmp_path_factory.mktemp("coco_export")
    scene_dir = data_recipes.run(request.param, tmp / "scene", preset="tiny", progress=False)
    result = run_labels(None, [scene_dir], tmp / "labels", SerialExecutor())
    folder = result.folders[0]
    return read_scene(scene_dir), folder, json.loads((folder / "coco.json").read_text())


def test_bbox_is_the_tight_box_of_the_objects_pixels_in_corner_convention(exported):
    scene, folder, coco = exported
    assert coco["annotations"]
    for frame in scene.frames:
        anns = [a for a in coco["annotations"] if a["image_id"] == frame.frame_id]
        if not anns:
            continue
        _, instance = read_frame_images(scene, frame)
        for ann in anns:
            rows, cols = np.nonzero(instance == ann["object_id"])
            # COCO: x is the left edge of the leftmost pixel column, w counts whole pixels.
            expected = [
                cols.min(),
                rows.min(),
                cols.max() - cols.min() + 1,
                rows.max() - rows.min() + 1,
            ]
            assert ann["bbox"] == pytest.approx(expected, abs=1e-9)
            assert ann["area"] == len(rows)
    boxes = np.array([a["bbox"] for a in coco["annotations"]])
    assert (boxes[:, :2] >= 0).all()  # no box starts at -0.5 any more


def test_bbox_obj_is_the_projected_box_and_keypoints_have_flags(exported):
    scene, folder, coco = exported
    import pandas as pd

    labels = pd.read_parquet(folder / "frame_labels.parquet").set_index(["frame_id", "object_id"])
    differs = 0
    for ann in coco["annotations"]:
        row = labels.loc[(ann["image_id"], ann["object_id"])]
        expected = boxes_to_coco([[row.x1, row.y1, row.x2, row.y2]])[0]
        assert ann["bbox_obj"] == pytest.approx(expected.tolist())
        differs += not np.allclose(ann["bbox_obj"], ann["bbox"], atol=1.0)
        points = np.reshape(ann["keypoints"], (9, 3))
        intrinsics = scene.frame(ann["image_id"]).camera.intrinsics
        width, height = intrinsics.width, intrinsics.height
        assert set(points[:, 2]) <= {1, 2} and ann["num_keypoints"] == 9
        for k in range(9):
            u, v = row[f"u{k}"], row[f"v{k}"]
            assert points[k, :2] == pytest.approx([u + 0.5, v + 0.5])
            if not (-0.5 <= u < width - 0.5 and -0.5 <= v < height - 0.5):
                assert points[k, 2] == 1  # off the image: labelled, not visible
    if scene.name.startswith("reef"):
        assert differs > 0  # the reef's boxes are not their objects' visible boxes


def test_every_frame_is_listed_and_file_names_open_from_the_label_folder(exported):
    scene, folder, coco = exported
    valid = [f.frame_id for f in scene.frames if f.valid]
    assert [image["id"] for image in coco["images"]] == valid
    with_labels = {a["image_id"] for a in coco["annotations"]}
    if scene.name.startswith("indoor"):
        assert set(valid) - with_labels, "tiny indoor scenes have frames without a kept label"
    for image in coco["images"]:
        path = folder / image["file_name"]
        expected = frame_image_path(scene, scene.frame(image["id"]), "color")
        assert path.resolve() == expected.resolve()
        assert path.read_bytes() == expected.read_bytes()


def test_truth_against_itself_is_ap_1_in_pycocotools(exported, tmp_path):
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    scene, folder, coco = exported
    results = [
        {
            "image_id": a["image_id"],
            "category_id": a["category_id"],
            "bbox": a["bbox"],
            "score": 1.0,
        }
        for a in coco["annotations"]
    ]
    # A detection on a frame without any kept label: listed, so it is a false positive
    # rather than an error ("image_id is not in the ground truth").
    unlabelled = sorted({i["id"] for i in coco["images"]} - {a["image_id"] for a in results})
    empty = (unlabelled or [coco["images"][0]["id"]])[0]
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(folder / "coco.json"))
        evaluation = COCOeval(gt, gt.loadRes(results), "bbox")
        evaluation.evaluate()
        evaluation.accumulate()
        evaluation.summarize()
    assert evaluation.stats[0] == pytest.approx(1.0)  # AP@[.5:.95]
    assert evaluation.stats[1] == pytest.approx(1.0)  # AP@.5
    results.append({"image_id": empty, "category_id": 1, "bbox": [0, 0, 20, 20], "score": 0.5})
    write_coco_results(tmp_path / "results.json", read_coco_results_list(results))
    ours = read_coco(folder / "coco.json")
    assert evaluate_coco(ours, read_coco_results(tmp_path / "results.json", ours)).stats["AP"] > 0.9


def read_coco_results_list(results):
    import pandas as pd

    return pd.DataFrame(
        [(r["image_id"], r["category_id"], *r["bbox"], r["score"]) for r in results],
        columns=["image_id", "category_id", "x", "y", "w", "h", "score"],
    )


def test_detector_samples_read_the_visible_boxes_back(exported):
    from workbench.pipelines.detection import load_samples

    scene, folder, coco = exported
    samples = load_samples([folder], input_scale=1.0)
    truth = samples.truth_table()
    n_listed = len(coco["images"])
    assert len(samples.images) == n_listed
    xyxy = boxes_from_coco([a["bbox"] for a in coco["annotations"]])
    assert len(truth) == len(xyxy)
    np.testing.assert_allclose(
        np.sort(truth[["x1", "y1", "x2", "y2"]].to_numpy(), axis=0),
        np.sort(xyxy, axis=0),
        atol=1e-6,
    )


def test_coco_box_conversion_round_trips_and_mask_boxes_are_tight():
    rng = np.random.default_rng(0)
    corners = rng.uniform(-0.5, 100, (20, 2, 2))  # two (x, y) points per box
    xyxy = np.concatenate([corners.min(axis=1), corners.max(axis=1)], axis=1)
    np.testing.assert_allclose(boxes_from_coco(boxes_to_coco(xyxy)), xyxy)
    assert boxes_to_coco([[-0.5, -0.5, 9.5, 4.5]]).tolist() == [[0.0, 0.0, 10.0, 5.0]]
    labels = np.full((6, 8), -1)
    labels[1:3, 2:5] = 7
    labels[5, 7] = 3
    boxes, counts = mask_boxes(labels, [7, 3, 9])
    np.testing.assert_array_equal(boxes[:2], [[1.5, 0.5, 4.5, 2.5], [6.5, 4.5, 7.5, 5.5]])
    assert np.isnan(boxes[2]).all() and counts.tolist() == [6, 1, 0]
    with pytest.raises(ValueError, match="label image"):
        mask_boxes(np.zeros(5), [1])
