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
    # A trained 2D detector against the truth

    Choose a scene and a model: a folder `make models` wrote under `models/` (or `make
    models-quick` under `models/quick/`), any model folder by its path, or a small
    model trained here (60 steps on the 6 frames of another seed of the same tiny recipe,
    about 15 seconds on 2 cores: it finds the large objects, not all of them). Every frame's
    detections are matched to the truth boxes (tight boxes of the instance masks) at IoU 0.5:
    **bluish green** true positives, **vermillion** false positives, **reddish purple** missed
    objects (the Okabe-Ito colours, readable with colour blindness). The score threshold
    drops low-scoring detections before everything below is computed.
    """)


@app.cell
def _(Path, mo):
    repo = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd()
    trained = [str(p.parent) for pattern in ("*/manifest.json", "quick/*/manifest.json") for p in sorted((repo / "models").glob(pattern))]
    scenes = sorted(str(p.parent) for p in (repo / "data" / "scenes").glob("*/scene.json"))
    scene_choice = mo.ui.dropdown(["indoor_rooms (tiny)", "reef_survey (tiny)", "worksite_rgbd (tiny)"] + scenes, value="indoor_rooms (tiny)", label="scene")
    model_choice = mo.ui.dropdown(["train a small one here"] + trained, value="train a small one here", label="model")
    model_path = mo.ui.text(value="", label="or a model folder (its path)", full_width=True)
    mo.vstack([mo.hstack([scene_choice, model_choice], justify="start"), model_path])
    return model_choice, model_path, scene_choice


@app.cell
def _(Path, data_recipes, mo, read_scene, scene_choice, tempfile):
    def tiny_scene(recipe, seed):
        return data_recipes.run(recipe, Path(tempfile.mkdtemp()) / recipe, preset="tiny", seed=seed, progress=False)

    recipe = scene_choice.value.split(" ")[0]
    if scene_choice.value.endswith("(tiny)"):
        scene_dir = tiny_scene(recipe, 1)
    else:
        scene_dir = Path(scene_choice.value)
    try:  # a bad folder says why here, instead of blanking the cells below
        scene = read_scene(scene_dir)
    except (ValueError, OSError) as error:
        mo.stop(True, mo.callout(mo.md(f"**Cannot read this scene folder.** {error}"), kind="danger"))
    mo.md(f"Scene **{scene.name}**: {len(scene.frames)} frames, classes {', '.join(scene.classes)}.")
    return recipe, scene, tiny_scene


@app.cell
def _(Path, mo, model_choice, model_path, recipe, scene, tempfile, tiny_scene):
    from workbench.config import from_dict
    from workbench.models.train import TrainConfig
    from workbench.pipelines import train
    from workbench.pipelines.detection import detect_scene, load_detector

    if model_path.value.strip():
        model_dir = Path(model_path.value.strip())
    elif model_choice.value == "train a small one here":
        # One torch thread: beside the notebook server and a browser on a small machine, two
        # OpenMP threads contend and train 7x slower (measured on 2 cores).
        quick = from_dict(TrainConfig, {"epochs": 60, "batch_size": 6, "warmup_steps": 5, "learning_rate": 0.005, "checkpoint_every": 60, "validate_every": 60, "threads": 1})
        model_dir = Path(tempfile.mkdtemp()) / "model"
        train.main("detector", quick, [tiny_scene(recipe, 0)], [], model_dir)
    else:
        model_dir = Path(model_choice.value)
    try:
        detector = load_detector(model_dir, threads=1, score_threshold=0.01)
        all_detections = detect_scene(scene, detector)
    except (ValueError, OSError) as error:
        mo.stop(True, mo.callout(mo.md(f"**Cannot run this model on this scene.** {error}"), kind="danger"))
    mo.md(f"Model `{model_dir}`: {len(all_detections)} detections above score 0.01.")
    return (all_detections,)


@app.cell
def _(mo, scene):
    threshold = mo.ui.slider(0.01, 0.9, step=0.01, value=0.1, label="score threshold", show_value=True)
    valid = [f.frame_id for f in scene.frames if f.valid and f.color_path]
    frame_pick = mo.ui.slider(0, len(valid) - 1, value=0, label="frame (index)", show_value=True)
    mo.hstack([threshold, frame_pick], justify="start")
    return frame_pick, threshold, valid


@app.cell
def _(all_detections, mo, scene, threshold):
    from workbench.evaluate.plots import plot_pr_curves
    from workbench.pipelines.detection import evaluate_scene

    detections = all_detections[all_detections["score"] >= threshold.value]
    evaluation = evaluate_scene(scene, detections)
    mo.stop(evaluation is None, mo.callout(mo.md(f"**{scene.name} has no truth boxes and instance masks**, so the detections cannot be scored."), kind="warn"))
    stats = evaluation.result.stats
    mo.vstack([
        mo.md(f"## COCO AP above score {threshold.value:.2f}: AP {stats['AP']:.3f}, AP50 {stats['AP50']:.3f}, AP75 {stats['AP75']:.3f}"),
        mo.hstack([
            mo.ui.table(evaluation.result.per_class().round(3).to_dict("records"), selection=None, label="per class"),
            plot_pr_curves(evaluation.result.pr_curves(0.5), "Precision-recall at IoU 0.5"),
        ]),
    ])
    return (evaluation,)


@app.cell
def _(evaluation, frame_pick, mo, scene, valid):
    from workbench.dataio.frame_images import frame_image_path
    from workbench.dataio.images import read_color
    from workbench.detect.plots import draw_detections

    frame = next(f for f in scene.frames if f.frame_id == valid[frame_pick.value])
    dets = evaluation.detections[evaluation.detections["frame_id"] == frame.frame_id]
    truth = evaluation.truth[evaluation.truth["frame_id"] == frame.frame_id]
    picture = draw_detections(read_color(frame_image_path(scene, frame, "color")), dets, truth)
    counts = dets["outcome"].value_counts().to_dict()
    mo.vstack([
        mo.md(f"## Frame {frame.frame_id}: {counts.get('true_positive', 0)} true positives, {counts.get('false_positive', 0)} false positives, {int((~truth['found']).sum())} missed"),
        mo.image(picture),
    ])


@app.cell
def _(evaluation, mo, scene):
    # The rerun viewer, embedded (offline: RERUN_NOTEBOOK_ASSET=inline), on this run.
    import os

    os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    import rerun as rr
    import rerun.notebook  # noqa: F401

    from workbench.dataio.frame_images import read_frame_media
    from workbench.viz import log_detections, new_recording

    live = new_recording("workbench_detections_notebook")
    viewer = rr.notebook.Viewer(recording=live, width="auto", height=600)
    log_detections(live, scene, evaluation.detections, evaluation.truth, lambda f: read_frame_media(scene, f, ("color",)), evaluation.result.per_class())
    mo.vstack([mo.md("## Every frame in the rerun viewer (scrub the timeline)"), viewer])


if __name__ == "__main__":
    app.run()
