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
    # The worksite: RGB-D lifting, tracking and building-model update (the worksite paper)

    A robot drives through a corridor under construction. Each 2D detection is lifted to
    3D from the depth image (by default the object's own depth points, the floor removed,
    an upright box with its yaw, the hidden side from the class's size prior), tracked over the
    frames by a constant-velocity Kalman filter per object with per-class Hungarian
    assignment on volumetric IoU, and spawned into (or merged with) the building model once
    three detections confirm it. People are tracked but never enter the model. By default a
    short generated sequence with the noisy oracle as the detector; give a scene folder
    (`make scenes` writes `data/scenes/worksite_rgbd_s0`), a size priors file
    (`make worksite-priors`) and a refinement model (`make models` trains
    `models/worksite_refine3d`) for the real thing.
    """)


@app.cell
def _(Path, mo):
    from workbench.dataio.models import find_model

    _repo = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd()
    _found, _which = find_model(_repo / "models", "worksite_refine3d")
    _using = f"The learned lifting's refinement: `{_found}` (the {_which} set)" if _found else "No refine3d model under `models/` (`make models-quick` trains one in minutes) for the learned lifting"
    scene_path = mo.ui.text(value="", label="scene folder", full_width=True)
    refine_path = mo.ui.text(value=str(_found or ""), label="refine3d model (for learned lifting)", full_width=True)
    priors_path = mo.ui.text(value="", label="size priors file (workbench priors)", full_width=True)
    quality_path = mo.ui.text(value="", label="box quality file (workbench box-quality; geometric lifting)", full_width=True)
    oracle = mo.ui.dropdown(["perfect", "default", "hard"], value="default", label="oracle")
    lifting = mo.ui.dropdown(["anchor", "carved", "geometric", "learned"], value="geometric", label="lifting")
    tracking = mo.ui.switch(value=True, label="tracking")
    merging = mo.ui.switch(value=True, label="merging")
    min_hits = mo.ui.slider(1, 8, value=3, label="detections to confirm", show_value=True)
    max_misses = mo.ui.slider(1, 10, value=3, label="misses to drop", show_value=True)
    min_iou = mo.ui.slider(0.0, 0.5, step=0.01, value=0.01, label="least IoU_vol", show_value=True)
    mo.vstack([
        mo.md(f"Leave the scene empty for a generated 60-frame sequence (its priors are then measured on another generated one). {_using}."),
        mo.hstack([scene_path, priors_path, refine_path, quality_path]),
        mo.hstack([oracle, lifting, tracking, merging], justify="start"),
        mo.hstack([min_hits, max_misses, min_iou], justify="start"),
    ])
    return lifting, max_misses, merging, min_hits, min_iou, oracle, priors_path, quality_path, refine_path, scene_path, tracking


@app.cell
def _(Path, data_recipes, mo, priors_path, quality_path, read_scene, scene_path, tempfile):
    from workbench.dataio.box_quality_file import read_box_quality
    from workbench.dataio.size_priors_file import read_size_priors
    from workbench.pipelines import worksite as ws

    try:  # bad paths say why here, instead of blanking the cells below
        priors = read_size_priors(priors_path.value.strip()) if priors_path.value.strip() else None
        quality = read_box_quality(quality_path.value.strip()) if quality_path.value.strip() else None
        if scene_path.value.strip():
            scene = read_scene(scene_path.value.strip(), load_mesh=True)
        else:
            _root = Path(tempfile.mkdtemp())
            folder = data_recipes.run("worksite_rgbd", _root / "worksite", preset="tiny",
                                      seed=0, n_frames=60, speed=1.0, progress=False)
            scene = read_scene(folder, load_mesh=True)
            if priors is None:  # the sizes of another sequence's objects, never this one's
                _other = data_recipes.run("worksite_rgbd", _root / "priors", preset="tiny", seed=1, n_frames=1, progress=False)
                priors = ws.priors_from_scenes([_other])
        truth_2d = ws.measurable_truth_2d(scene)
    except (ValueError, OSError) as error:
        mo.stop(True, mo.callout(mo.md(f"**Cannot read this scene.** {error}"), kind="danger"))
    return priors, quality, scene, truth_2d, ws


@app.cell
def _(Path, lifting, max_misses, merging, min_hits, min_iou, mo, oracle, priors, quality, refine_path, scene, tracking, truth_2d, ws):
    from dataclasses import replace

    from workbench.dataio.summary_json import measured

    refiner = None
    if refine_path.value.strip():
        from workbench.pipelines.refine3d import load_refiner

        refiner = load_refiner(Path(refine_path.value.strip()))
    mo.stop(lifting.value == "learned" and refiner is None,
            mo.callout(mo.md("Learned lifting needs a refine3d model folder."), kind="warn"))
    detections = ws.oracle_detections(scene, oracle.value, truth_2d)
    config = ws.WorksiteConfig(lifting=lifting.value, tracking=tracking.value, merging=merging.value)
    config = replace(config, tracker=replace(config.tracker, min_hits=min_hits.value,
                                             max_misses=max_misses.value, min_iou=min_iou.value))
    scoring = quality if lifting.value == "geometric" else None  # it scores the geometric boxes
    result = ws.run_worksite(scene, detections, config, refiner, truth_2d, priors=priors, box_quality=scoring)
    s = result.summary
    _quality = "learned box quality" if scoring else "the refinement's box quality"
    mo.vstack([
        mo.md(f"## Model: {s['n_objects']} objects from {s['n_lifted']} lifted detections, {s['n_tracks']} tracks"),
        mo.md(f"precision {measured(s.get('precision'), '.3f')}, recall {measured(s.get('recall'), '.3f')}, "
              f"F1 {measured(s.get('f1'), '.3f')} at IoU_vol 0.5; refused: {s['refusals'] or 'none'}"
              + (f"; {_quality} (score_3d) median {result.lifted['score_3d'].median():.2f}" if "score_3d" in result.lifted.columns else "")),
        mo.ui.table(result.evaluation.round(3).to_dict("records") if result.evaluation is not None else [], selection=None),
    ])
    return config, detections, refiner, result


@app.cell
def _(mo, result):
    from workbench.fuse.plots import growth_figure

    mo.vstack([mo.md("## Tracks and model objects over the frames"), growth_figure(result.tracks, result.events)])


@app.cell
def _(mo, result, scene):
    with_detections = sorted(set(result.lifted.loc[result.lifted["reason"] == "", "frame_id"])) or [scene.frames[0].frame_id]
    frame_pick = mo.ui.slider(steps=with_detections, value=with_detections[len(with_detections) // 2], label="frame", show_value=True)
    frame_pick
    return (frame_pick,)


@app.cell
def _(frame_pick, mo, result, scene):
    import cv2

    from workbench.dataio.frame_images import frame_image_path
    from workbench.dataio.images import read_color
    from workbench.fuse.plots import draw_detections

    frame = scene.frame(int(frame_pick.value))
    drawn = draw_detections(read_color(frame_image_path(scene, frame, "color")), result.lifted, frame.frame_id)
    _rows = result.lifted[(result.lifted["frame_id"] == frame.frame_id) & (result.lifted["reason"] == "")]
    _options = {f"{r['class']} #{r['track_id']} (det {r['det_id']})": str(r["det_id"]) for r in _rows.to_dict("records")}
    det_pick = mo.ui.dropdown(_options, value=next(iter(_options), None), label="detection to show in 3D")
    mo.vstack([
        mo.md(f"## Frame {frame.frame_id}: detections in their track's colour, refused ones grey"),
        mo.image(cv2.imencode(".png", drawn[:, :, ::-1])[1].tobytes()),
        det_pick,
    ])
    return det_pick, frame


@app.cell
def _(config, det_pick, frame, mo, refiner, result, scene, ws):
    from workbench.fuse.plots import voxel_figure
    from workbench.lift.rgbd import voxel_centres

    mo.stop(det_pick.value is None, mo.md("Pick a detection to see its carved voxels."))
    _rows = result.lifted[result.lifted["frame_id"] == frame.frame_id]
    det = _rows[_rows["det_id"] == int(det_pick.value)]
    lifted = ws.lift_frame(scene, frame, det, ws.WorksiteConfig(lifting="carved", lift=config.lift))
    mo.stop(lifted.carving is None, mo.md("This detection has no anchor."))
    cube = [b for b in lifted.anchor_boxes if b is not None]
    centres = voxel_centres(cube, lifted.carving.state.shape[1])[0]
    voxel_figure(lifted.carving.state[0], lifted.carving.rgb[0], centres,
                 f"carved anchor of det {det_pick.value}: side {cube[0].size[0]:.2f} m")


@app.cell
def _(config, det_pick, detections, frame, mo, priors, result, scene, ws):
    from workbench.fuse.plots import object_points_figure
    from workbench.pipelines.scene_inputs import TruthBoxes
    from workbench.structs import Box3D

    mo.stop(det_pick.value is None, mo.md("Pick a detection to see its object points."))
    _rows = result.lifted[result.lifted["frame_id"] == frame.frame_id]
    _det = _rows[_rows["det_id"] == int(det_pick.value)]
    _lift = ws.lift_frame(scene, frame, _det, ws.WorksiteConfig(lift=config.lift), priors=priors)
    mo.stop(_lift.points is None or _lift.points[0] is None,
            mo.md(f"No object points: {_lift.table['reason'][0] or 'no anchor'}."))
    _r = _lift.table.iloc[0]
    _box = Box3D.from_upright([_r.cx, _r.cy, _r.cz], [_r.sx, _r.sy, _r.sz], _r.yaw)
    # The oracle's detections name their truth object; others have none to show.
    _truth = None
    _source = detections[detections["det_id"] == int(det_pick.value)]
    if "truth_object_id" in _source.columns and len(_source) and _source["truth_object_id"].iloc[0] >= 0:
        _hit = TruthBoxes(scene)(frame.frame_id, int(_source["truth_object_id"].iloc[0]))
        _truth = _hit[0] if _hit is not None else None
    object_points_figure(_lift.points[0], _box, _truth,
                         f"det {det_pick.value}: {len(_lift.points[0])} object points, the geometric box (green) and the truth (blue)")


@app.cell
def _(mo, os, result, scene, truth_2d, ws):
    # The rerun viewer, embedded (offline: RERUN_NOTEBOOK_ASSET=inline): the corridor, the
    # truth, the robot's camera with its detections, the tracks and the growing model.
    os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    import rerun as rr
    import rerun.notebook  # noqa: F401

    from workbench.dataio.frame_images import frame_image_path as _path
    from workbench.dataio.images import read_color as _read
    from workbench.viz import new_recording
    from workbench.viz.worksite import log_worksite

    live = new_recording("workbench_worksite_notebook")
    viewer = rr.notebook.Viewer(recording=live, width="auto", height=600)
    log_worksite(live, scene, result, lambda fid: _read(_path(scene, scene.frame(fid), "color")),
                 ws.seen_truth(scene, truth_2d, ws.WorksiteConfig()), frame_step=2)
    mo.vstack([mo.md("## The run in the rerun viewer"), viewer])


if __name__ == "__main__":
    app.run()
