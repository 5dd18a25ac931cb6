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
    # Back-projecting 2D detections onto a mesh (the coral paper)

    Noisy-oracle detections in every image are lifted onto the reconstruction by ray
    casting, merged across views, and evaluated as the paper's Table 2: the merged 3D boxes
    projected back into the images (mAP over IoU 0.2..0.8), plus 3D AP against the truth.
    The reef is one welded surface with crowded colonies and a segmenter's label errors
    (the viewer below shows its per-face classes and, in their own layer, the errors).
    `core`, `faces` and `faces_cc` are the paper's methods from the mapped box of the
    corner rays; the `dense_*` methods start from a ray grid; `faces_cc_whole` takes the
    whole class component. The indoor scene's furniture is built of unwelded parts:
    `faces_cc_whole` finds whole objects there only with a component gap of a few noise
    sigmas (its vertex noise is 4 mm). Pick a tiny recipe scene or type the path of a
    scene folder.
    """)


@app.cell
def _(mo):
    scene_name = mo.ui.dropdown(["reef_survey", "indoor_rooms"], value="reef_survey", label="tiny scene")
    scene_path = mo.ui.text(value="", label="or a scene folder", full_width=True)
    oracle = mo.ui.dropdown(["perfect", "default", "hard"], value="default", label="detector (noisy oracle)")
    from workbench.lift.config import METHOD_NAMES, LiftConfig

    method = mo.ui.dropdown(list(METHOD_NAMES), value=LiftConfig().method, label="method")
    merge = mo.ui.slider(0.3, 0.9, step=0.1, value=0.6, label="merge IoU", show_value=True)
    gap = mo.ui.number(start=0.0, stop=0.1, step=0.005, value=0.0, label="class components' gap (m)")
    mo.vstack([mo.hstack([scene_name, scene_path], widths=[1, 3]), mo.hstack([oracle, method, merge, gap], justify="start")])
    return LiftConfig, gap, merge, method, oracle, scene_name, scene_path


@app.cell
def _(Path, data_recipes, mo, read_scene, scene_name, scene_path, tempfile):
    if scene_path.value.strip():
        scene_dir = Path(scene_path.value.strip())
    else:
        scene_dir = data_recipes.run(scene_name.value, Path(tempfile.mkdtemp()) / scene_name.value, preset="tiny", progress=False)
    try:  # a bad folder says why here, instead of blanking the cells below
        scene = read_scene(scene_dir)
    except (ValueError, OSError) as error:
        mo.stop(True, mo.callout(mo.md(f"**Cannot read this scene folder.** {error}"), kind="danger"))
    return (scene,)


@app.cell
def _(mo, scene):
    from data_recipes.reef_labels import scene_difficulty

    difficulty = scene_difficulty(scene)  # None: the folder has no segmenter labels
    mo.vstack([mo.md("## How hard this reef is (pieces, crowding, the segmenter's error rates)"), mo.ui.table([{"measure": k, "value": round(v, 3)} for k, v in difficulty.items()], selection=None)]) if difficulty else mo.md("")


@app.cell
def _(LiftConfig, gap, merge, method, mo, oracle, scene):
    from workbench.pipelines import backprojection as bp
    from workbench.pipelines.sources import DetectionSource

    try:  # the driver's first half (read, check, truth, detections, mesh), then one run per config
        config = bp.BackprojectConfig(LiftConfig(method=method.value, component_gap=gap.value), merge.value)
        inputs = bp.prepare(config, scene.root, DetectionSource(oracle=oracle.value))
        mesh, truth, detections = inputs.mesh, inputs.truth_2d, inputs.detections
        rows = bp.compare_methods(scene, detections, truth, merge_ious=(merge.value,), lift=LiftConfig(component_gap=gap.value), mesh=mesh)
        result = bp.run(config, scene, detections, truth, mesh)
    except (ValueError, OSError) as error:
        mo.stop(True, mo.callout(mo.md(f"**Cannot back-project on this scene.** {error}"), kind="danger"))
    view_boxes, objects, evaluation = result.view_boxes, result.objects, result.evaluation
    review = bp.review_data(scene, detections, objects, mesh)
    mo.vstack([mo.md("## Methods side by side (the shape of the paper's Table 2)"), mo.ui.table(rows.round(3).to_dict("records"), selection=None)])
    return detections, evaluation, objects, review, truth, view_boxes


@app.cell
def _(mo, scene):
    frame_ids = [f.frame_id for f in scene.frames if f.valid]
    frame_pick = mo.ui.slider(0, max(len(frame_ids) - 1, 0), step=1, value=0, label="frame (index)", show_value=True)
    frame_pick
    return frame_ids, frame_pick


@app.cell
def _(detections, frame_ids, frame_pick, mo, review, scene, truth):
    import cv2

    from workbench.dataio.frame_images import read_frame_arrays
    from workbench.detect.plots import draw_backprojection

    frame_id = frame_ids[frame_pick.value]
    image = read_frame_arrays(scene, scene.frame(frame_id)).get("color")
    reprojected = review["reprojected"]
    of_frame = (lambda table, key="frame_id": table[table[key] == frame_id] if len(table) else None)
    drawn = draw_backprojection(image, of_frame(truth), of_frame(detections), of_frame(reprojected, "image_id"))
    picture = cv2.imencode(".png", drawn[:, :, ::-1])[1].tobytes()
    mo.vstack([
        mo.md(f"## Frame {frame_id}: truth **blue**, detections **orange**, merged 3D boxes reprojected **sky blue**"),
        mo.image(picture),
    ])


@app.cell
def _(evaluation, mo, objects, view_boxes):
    dropped = view_boxes.loc[view_boxes["status"] != "ok", ["det_id", "frame_id", "class", "score", "n_rays", "n_hits", "status"]]
    mo.vstack([
        mo.md("## Merged objects of the chosen method (metres)"),
        mo.ui.table(objects.drop(columns=["R", "member_det_ids", "member_frame_ids"]).round(3).to_dict("records"), selection=None),
        mo.md("## Detections without a box, and why"),
        mo.ui.table(dropped.round(3).to_dict("records"), selection=None) if len(dropped) else mo.md("(every detection got a box)"),
        mo.md("## Reprojected mAP per class and IoU"),
        mo.ui.table(evaluation.map_reprojected.round(3).to_dict("records"), selection=None),
    ])


@app.cell
def _(detections, mo, objects, os, review, scene, view_boxes):
    # The rerun viewer, embedded (offline: RERUN_NOTEBOOK_ASSET=inline), on this run.
    os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    import rerun as rr
    import rerun.notebook  # noqa: F401

    from workbench.dataio.frame_images import read_frame_media
    from workbench.viz import log_backprojection, new_recording

    live = new_recording("workbench_backprojection_notebook")
    viewer = rr.notebook.Viewer(recording=live, width="auto", height=600)
    log_backprojection(live, scene, detections, view_boxes, objects, review, lambda f: read_frame_media(scene, f, ("color",)))
    mo.vstack([mo.md("## Rays, hits and boxes in 3D (rerun)"), viewer])


@app.cell
def _(mo, objects):
    # Made from the run's boxes, so a scene that cannot be back-projected shows no button.
    record = mo.ui.run_button(label=f"write a recording of these {len(objects)} boxes")
    record
    return (record,)


@app.cell
def _(Path, detections, mo, objects, record, review, scene, tempfile, view_boxes):
    from workbench.dataio.frame_images import read_frame_media as _media
    from workbench.viz import record_backprojection

    mo.stop(not record.value, mo.md("Press the button to write a rerun recording (.rrd) of rays, hits and boxes."))
    path = record_backprojection(scene, detections, view_boxes, objects, Path(tempfile.mkdtemp()) / "backprojection.rrd", review, lambda f: _media(scene, f, ("color",)))
    mo.md(f"Wrote `{path}`: open it with `rerun {path}`.")


if __name__ == "__main__":
    app.run()
