import marimo

__generated_with = "0.26.0"
app = marimo.App(width="full")


@app.cell
def _():
    import tempfile
    from pathlib import Path

    import marimo as mo

    import data_recipes
    from workbench.dataio.scene_folder import read_scene

    return Path, data_recipes, mo, read_scene, tempfile


@app.cell
def _(mo):
    mo.md(r"""
    # Back-projecting 2D detections onto a mesh (the coral paper)

    Noisy-oracle detections in every image are lifted onto the reconstruction by ray
    casting, merged across views, and evaluated as the paper's Table 2: the merged 3D boxes
    projected back into the images (mAP over IoU 0.2..0.8), plus 3D AP against the truth.
    The indoor scene's furniture is built of unwelded parts: `faces_cc` finds whole objects
    there only with a component gap of a few noise sigmas (its vertex noise is 4 mm).
    """)


@app.cell
def _(mo):
    oracle = mo.ui.dropdown(["perfect", "default", "hard"], value="default", label="detector")
    method = mo.ui.dropdown(["core", "dense", "faces", "faces_cc"], value="faces_cc", label="method")
    merge = mo.ui.slider(0.3, 0.9, step=0.1, value=0.6, label="merge IoU")
    scene_name = mo.ui.dropdown(["reef_survey", "indoor_rooms"], value="reef_survey", label="scene (tiny preset)")
    gap = mo.ui.number(start=0.0, stop=0.1, step=0.005, value=0.0, label="faces_cc component gap (m)")
    mo.hstack([scene_name, oracle, method, merge, gap])
    return gap, merge, method, oracle, scene_name


@app.cell
def _(Path, data_recipes, read_scene, scene_name, tempfile):
    scene = read_scene(data_recipes.run(scene_name.value, Path(tempfile.mkdtemp()) / scene_name.value, preset="tiny", progress=False))
    return (scene,)


@app.cell
def _(gap, merge, method, mo, oracle, scene):
    from workbench.detect.oracle import NoisyOracle
    from workbench.lift.config import LiftConfig
    from workbench.pipelines import backprojection as bp

    truth = bp.truth_boxes(scene)
    detections = NoisyOracle(oracle.value)(scene, truth)
    mesh = bp.mesh_index(scene)
    rows = bp.compare_methods(scene, detections, truth, merge_ious=(merge.value,), lift=LiftConfig(component_gap=gap.value), mesh=mesh)
    result = bp.run(bp.BackprojectConfig(LiftConfig(method=method.value, component_gap=gap.value), merge.value), scene, detections, truth, mesh)
    view_boxes, objects, evaluation = result.view_boxes, result.objects, result.evaluation
    mo.vstack([mo.md("## Methods side by side (the shape of the paper's Table 2)"), mo.ui.table(rows.round(3), selection=None)])
    return detections, evaluation, mesh, objects, view_boxes


@app.cell
def _(evaluation, mo, objects, view_boxes):
    mo.vstack([
        mo.md("## Merged objects of the chosen method"),
        mo.ui.table(objects.drop(columns=["R", "member_det_ids", "member_frame_ids"]).round(3), selection=None),
        mo.md("## Detections without a box, and why"),
        mo.ui.table(view_boxes.loc[view_boxes["status"] != "ok", ["det_id", "frame_id", "class", "score", "n_rays", "n_hits", "status"]], selection=None),
        mo.md("## Reprojected mAP per class and IoU"),
        mo.ui.table(evaluation.map_reprojected.round(3), selection=None),
    ])


@app.cell
def _(mo):
    record = mo.ui.run_button(label="write a recording")
    record
    return (record,)


@app.cell
def _(Path, detections, mesh, mo, objects, record, scene, tempfile, view_boxes):
    from workbench.dataio.frame_images import read_frame_media
    from workbench.pipelines.backprojection import review_data
    from workbench.viz import record_backprojection

    mo.stop(not record.value, mo.md("Press the button to write a rerun recording of rays, hits and boxes."))
    review = review_data(scene, detections, objects, mesh)
    path = record_backprojection(scene, detections, view_boxes, objects, Path(tempfile.mkdtemp()) / "backprojection.rrd", review, lambda f: read_frame_media(scene, f))
    mo.md(f"Wrote `{path}`: open it with `rerun {path}`.")


if __name__ == "__main__":
    app.run()
