import marimo

__generated_with = "0.26.0"
app = marimo.App(width="full")


@app.cell
def _():
    import os
    import tempfile
    from pathlib import Path

    import marimo as mo

    import data_recipes
    from workbench.dataio.scene_folder import read_scene

    return Path, data_recipes, mo, os, read_scene, tempfile


@app.cell
def _(mo):
    mo.md(r"""
    # Localisation from one image (the localisation thesis)

    The keypoint network predicts the 9 control points (8 box corners and the centre) of
    every object it sees; each prediction is associated with one of the room's labelled
    boxes and all of them go into one PnP (EPnP + RANSAC + Levenberg-Marquardt), which
    gives the camera's pose in the room. By default a tiny generated room, its labels and a
    small network trained here for a few seconds (so expect large errors); give a scene, its
    label dataset and a model folder (`make models` trains `models/indoor_keypoints`) for
    the real thing.
    """)


@app.cell
def _(Path, mo):
    from workbench.dataio.models import find_model

    # A trained model (the full set, else the quick set) on the validation room that
    # `make models-quick` labels; else the tiny room and a model trained here.
    _repo = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd()
    _found, _which = find_model(_repo / "models", "indoor_keypoints")
    _room, _room_labels = _repo / "data" / "scenes" / "indoor_rooms_s2", _repo / "data" / "labels" / "indoor_rooms_default_s2"
    _ready = _found is not None and (_room / "scene.json").is_file() and (_room_labels / "manifest.json").is_file()
    _using = f"The keypoint model `{_found}` (the {_which} set) on `{_room.name}`." if _ready else "No trained keypoint model and labelled room under `models/` and `data/` (`make models-quick`)."
    scene_path = mo.ui.text(value=str(_room) if _ready else "", label="scene folder", full_width=True)
    labels_path = mo.ui.text(value=str(_room_labels) if _ready else "", label="its label dataset", full_width=True)
    model_path = mo.ui.text(value=str(_found) if _ready else "", label="keypoint model folder", full_width=True)
    model_gate = mo.ui.checkbox(value=True, label="association gate and RANSAC threshold from the model's measured error (twice its 90th percentile; its mean)")
    gate = mo.ui.slider(5, 60, step=5, value=20, label="otherwise this gate (px)", show_value=True)
    ransac = mo.ui.slider(2, 60, step=2, value=8, label="otherwise this PnP RANSAC threshold (px)", show_value=True)
    mo.vstack([
        mo.md(f"Leave the paths empty for the generated room and a quickly trained model. {_using}"),
        mo.hstack([scene_path, labels_path, model_path]),
        mo.hstack([model_gate, gate, ransac], justify="start"),
    ])
    return gate, labels_path, model_gate, model_path, ransac, scene_path


@app.cell
def _(Path, data_recipes, labels_path, mo, model_path, read_scene, scene_path, tempfile):
    from workbench.cli import main as workbench
    from workbench.dataio.label_dataset import read_label_dataset
    from workbench.models.backbone import BackboneConfig
    from workbench.models.keypoint_train import KeypointTrainConfig
    from workbench.models.keypoints import KeypointConfig
    from workbench.pipelines import train
    from workbench.pipelines.keypoints import load_keypoint_model, measured_point_error

    try:  # bad paths say why here, instead of blanking the cells below
        if scene_path.value.strip():
            scene = read_scene(scene_path.value.strip())
            labels_dir = Path(labels_path.value.strip())
        else:
            root = Path(tempfile.mkdtemp())
            scene = read_scene(data_recipes.run("indoor_rooms", root / "room", preset="tiny", seed=1, progress=False))
            workbench(["labels", str(scene.root), "--out", str(root / "labels"), "--quiet"])
            labels_dir = root / "labels" / scene.name
        labels = read_label_dataset(labels_dir)
        if model_path.value.strip():
            model_dir = Path(model_path.value.strip())
        else:
            small = KeypointConfig(backbone=BackboneConfig(widths=(8, 16, 32, 32), stem_channels=8, pyramid_channels=16), head_channels=32)
            quick = KeypointTrainConfig(keypoints=small, epochs=10, batch_size=6, input_scale=1.0, warmup_steps=10, threads=1)
            model_dir = root / "model"
            train.main("keypoints", quick, [labels_dir], [], model_dir)
        model, train_config = load_keypoint_model(model_dir)
        measured_px = measured_point_error(model_dir)
        mean_px = measured_point_error(model_dir, "mean_px")
    except (ValueError, OSError) as error:
        mo.stop(True, mo.callout(mo.md(f"**Cannot read these inputs.** {error}"), kind="danger"))
    return labels, mean_px, measured_px, model, scene, train_config


@app.cell
def _(gate, labels, mean_px, measured_px, mo, model, model_gate, ransac, scene, train_config):
    from workbench.dataio.summary_json import measured
    from workbench.pipelines.localisation import (
        KeypointPredictor,
        LocalisationConfig,
        errors_text,
        localize_scene,
    )
    from workbench.pose.localize import LocalizeConfig

    from_model = model_gate.value
    config = LocalisationConfig(LocalizeConfig(gate_px=None if from_model else gate.value, ransac_px=None if from_model else ransac.value))
    predictor = KeypointPredictor(model, train_config, gate_px=measured_px, ransac_px=mean_px, fit_boxes=config.fit_boxes)
    result = localize_scene(scene, labels, predictor, config, match_px=train_config.match_px)
    s = result.summary
    mo.vstack([
        mo.md(f"## Localised {s['n_localised']} of {s['n_frames']} frames: {errors_text(s)}"),
        mo.md(f"Association gate {s['gate_px']:.1f} px ({s['gate_from']}), RANSAC threshold {s['ransac_px']:.1f} px. "
              f"5-px accuracy {measured(s['acc5_mesh'], '.3f')} (mesh vertices), "
              f"{measured(s['acc5_points'], '.3f')} (9 points); ADD 10 % {measured(s['add_accuracy'], '.3f')}; "
              f"corner-order error {measured(s['corner_order_error'], '.3f')}; refused: {s['refusals'] or 'none'}"),
        mo.ui.table(result.poses.drop(columns=["T_world_from_cam"]).round(3).to_dict("records"), selection=None),
    ])
    return (result,)


@app.cell
def _(mo, result, scene):
    frames_with_objects = sorted(set(result.keypoints["frame_id"])) or [scene.frames[0].frame_id]
    frame_pick = mo.ui.dropdown([str(f) for f in frames_with_objects], value=str(frames_with_objects[0]), label="frame")
    frame_pick
    return (frame_pick,)


@app.cell
def _(frame_pick, labels, mo, result, scene):
    import cv2

    from workbench.dataio.frame_images import frame_image_path
    from workbench.dataio.images import read_color
    from workbench.pose.plots import draw_keypoints, error_histograms

    frame = scene.frame(int(frame_pick.value))
    drawn = draw_keypoints(read_color(frame_image_path(scene, frame, "color")), labels.frame_labels, result.keypoints, frame.frame_id)
    mo.vstack([
        mo.md(f"## Frame {frame.frame_id}: labelled points **blue**, predicted **orange**"),
        mo.image(cv2.imencode(".png", drawn[:, :, ::-1])[1].tobytes()),
        mo.md("## Error histograms"),
        error_histograms(result.poses, result.objects),
    ])


@app.cell
def _(labels, mo, os, result, scene):
    # The rerun viewer, embedded (offline: RERUN_NOTEBOOK_ASSET=inline): the room's boxes,
    # the stored and the localised cameras, the image with the points, the error curves.
    os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    import rerun as rr
    import rerun.notebook  # noqa: F401

    from workbench.dataio.frame_images import frame_image_path as _path
    from workbench.dataio.images import read_color as _read
    from workbench.viz import new_recording
    from workbench.viz.localisation import log_localisation

    live = new_recording("workbench_localisation_notebook")
    viewer = rr.notebook.Viewer(recording=live, width="auto", height=600)
    log_localisation(live, scene, labels, result, lambda fid: _read(_path(scene, scene.frame(fid), "color")))
    mo.vstack([mo.md("## Stored and localised cameras in the room (rerun)"), viewer])


if __name__ == "__main__":
    app.run()
