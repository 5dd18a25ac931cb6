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
    # Labels from a reconstruction

    Boxes fitted to every object of an instance-segmented reconstruction, and per frame the 9
    projected control points, with the filters of the localisation thesis. Every dropped label
    says why. Pick a scene folder or generate the `tiny` indoor scene.
    """)


@app.cell
def _(mo):
    scene_path = mo.ui.text(value="", label="scene folder (empty: generate indoor_rooms tiny)", full_width=True)
    scene_path
    return (scene_path,)


@app.cell
def _(Path, data_recipes, mo, read_scene, scene_path, tempfile):
    if scene_path.value.strip():
        scene_dir = Path(scene_path.value.strip())
    else:
        scene_dir = data_recipes.run("indoor_rooms", Path(tempfile.mkdtemp()) / "indoor_rooms_tiny", preset="tiny", progress=False)
    try:  # a bad folder says why here, instead of blanking the cells below
        scene = read_scene(scene_dir)
    except (ValueError, OSError) as error:
        mo.stop(True, mo.callout(mo.md(f"**Cannot read this scene folder.** {error}"), kind="danger"))
    return (scene,)


@app.cell
def _(mo):
    method = mo.ui.dropdown(["sweep", "pca", "min_area"], value="sweep", label="fit")
    sweep_range = mo.ui.slider(5, 45, step=5, value=30, label="sweep range (deg)", show_value=True)
    sweep_step = mo.ui.slider(1, 10, step=1, value=5, label="sweep step (deg)", show_value=True)
    occlusion = mo.ui.dropdown(["depth", "mask"], value="depth", label="occlusion method")
    max_occluded = mo.ui.slider(0.0, 1.0, step=0.05, value=0.4, label="max occluded fraction", show_value=True)
    min_corners = mo.ui.slider(0, 8, step=1, value=5, label="min corners in image", show_value=True)
    mo.hstack([method, sweep_range, sweep_step, occlusion, max_occluded, min_corners], wrap=True)
    return (
        max_occluded,
        method,
        min_corners,
        occlusion,
        sweep_range,
        sweep_step,
    )


@app.cell
def _(
    max_occluded,
    method,
    min_corners,
    mo,
    occlusion,
    scene,
    sweep_range,
    sweep_step,
):
    from workbench.labels.fitting import FitConfig
    from workbench.labels.pipeline import LabelConfig
    from workbench.pipelines.labels import label_scene_folder

    config = LabelConfig(
        fit=FitConfig(method=method.value, sweep_range_deg=sweep_range.value, sweep_step_deg=sweep_step.value),
        occlusion_method=occlusion.value,
        max_occluded_fraction=max_occluded.value,
        min_corners_in_image=min_corners.value,
    )
    try:
        result = label_scene_folder(scene, config)
    except (ValueError, OSError) as error:
        mo.stop(True, mo.callout(mo.md(f"**Cannot label this scene.** {error}"), kind="danger"))
    return (result,)


@app.cell
def _(mo, result):
    import pandas as pd

    counts = pd.DataFrame({"reason": list(result.counts()), "count": list(result.counts().values())})
    mo.vstack([mo.md("## Counts per reason"), mo.ui.table(counts.to_dict("records"), selection=None, label="counts per reason")])


@app.cell
def _(mo, result):
    columns = ["object_id", "class", "fit_method", "symmetry", "sx", "sy", "sz", "yaw", "n_vertices", "kept", "reason"]
    mo.vstack([mo.md("## Objects (sizes in metres, yaw in radians)"), mo.ui.table(result.objects[columns].round(3).to_dict("records"), selection=None)])


@app.cell
def _(mo, result):
    from workbench.labels.plots import plot_sweeps

    mo.vstack([mo.md("## Alignment sweeps (volume against yaw offset)"), plot_sweeps(result.sweeps)]) if len(result.sweeps) else mo.md("(no sweep for this fit method)")


@app.cell
def _(mo, result):
    frame_ids = [int(f) for f in sorted(result.frame_labels["frame_id"].unique())]
    frame_pick = mo.ui.slider(0, max(len(frame_ids) - 1, 0), step=1, value=0, label="frame (index)", show_value=True)
    frame_pick
    return frame_ids, frame_pick


@app.cell
def _(frame_ids, frame_pick, mo, result, scene):
    from workbench.dataio.frame_images import read_frame_arrays
    from workbench.labels.plots import draw_labels

    frame = scene.frame(frame_ids[frame_pick.value])
    import cv2

    picture = cv2.imencode(".png", draw_labels(frame, result.frame_labels, read_frame_arrays(scene, frame).get("color"))[:, :, ::-1])[1].tobytes()
    mo.vstack([mo.md(f"## Frame {frame.frame_id}: kept labels **bluish green**, dropped **vermillion** (reason shown), control points **yellow**"), mo.image(picture)])


@app.cell
def _(mo, result):
    # Made from the labels, so a scene that cannot be labelled shows no button.
    record = mo.ui.run_button(label=f"write a recording of these {int(result.frame_labels['kept'].sum())} labels")
    record
    return (record,)


@app.cell
def _(Path, mo, record, result, scene, tempfile):
    from workbench.dataio.frame_images import read_frame_media
    from workbench.viz import record_labels

    mo.stop(not record.value, mo.md("Press the button to write a rerun recording (.rrd) of these labels."))
    path = record_labels(scene, result, Path(tempfile.mkdtemp()) / f"{scene.name}_labels.rrd", lambda f: read_frame_media(scene, f, ("color",)))
    mo.md(f"Wrote `{path}`: open it with `rerun {path}` (rerun-sdk's viewer).")


@app.cell
def _(os, result, scene):
    # The rerun viewer, embedded (offline: RERUN_NOTEBOOK_ASSET=inline).
    os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    import rerun as rr
    import rerun.notebook  # noqa: F401

    from workbench.dataio.frame_images import read_frame_media as _media
    from workbench.viz import log_labels, new_recording

    live = new_recording("workbench_labels_notebook")
    viewer = rr.notebook.Viewer(recording=live, width="auto", height=600)
    log_labels(live, scene, result, lambda f: _media(scene, f, ("color",)), frame_step=1)
    viewer


if __name__ == "__main__":
    app.run()
