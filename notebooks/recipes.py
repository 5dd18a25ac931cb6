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
    # Procedural recipes

    The embedded default data: scenes whose truth is known exactly, with the defects of real
    reconstructions. Choose a recipe, a preset and a seed; browse its frames and true boxes.
    """)


@app.cell
def _(data_recipes, mo):
    recipe = mo.ui.dropdown(list(data_recipes.RECIPES), value="indoor_rooms", label="recipe")
    preset = mo.ui.dropdown(["tiny", "default"], value="tiny", label="preset")
    seed = mo.ui.number(start=0, stop=1000, value=0, label="seed")
    mo.hstack([recipe, preset, seed])
    return preset, recipe, seed


@app.cell
def _(Path, data_recipes, mo, preset, read_scene, recipe, seed, tempfile):
    out = Path(tempfile.mkdtemp()) / f"{recipe.value}_{preset.value}_s{seed.value}"
    try:
        scene = read_scene(data_recipes.run(recipe.value, out, preset=preset.value, seed=int(seed.value), progress=False))
    except (ValueError, OSError) as error:
        mo.stop(True, mo.callout(mo.md(f"**Cannot generate this scene.** {error}"), kind="danger"))
    return (scene,)


@app.cell
def _(mo, scene):
    from workbench.dataio.scene_folder import describe

    mo.vstack([mo.md("## Scene"), mo.md(f"```\n{describe(scene)}\n```"), mo.md("## True boxes (metres)"), mo.ui.table(scene.truth.drop(columns=["R"]).round(3).to_dict("records"), selection=None)])


@app.cell
def _(mo, scene):
    frame_pick = mo.ui.slider(0, len(scene.frames) - 1, step=1, value=0, label="frame", show_value=True)
    frame_pick
    return (frame_pick,)


@app.cell
def _(frame_pick, mo, scene):
    import tempfile as _tempfile
    from pathlib import Path as _Path

    from data_recipes.preview import preview

    frame = scene.frames[frame_pick.value]
    picture = preview([scene.root], _Path(_tempfile.mkdtemp()) / "frame.png", frame_index=frame_pick.value, width=min(frame.camera.intrinsics.width, 480))
    mo.vstack([mo.md(f"## Frame {frame.frame_id}: colour, depth, instances"), mo.image(picture.read_bytes())])


@app.cell
def _(mo, scene):
    # The rerun viewer, embedded (offline: RERUN_NOTEBOOK_ASSET=inline): mesh, truth, cameras.
    import os

    os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    import rerun as rr
    import rerun.notebook  # noqa: F401

    from workbench.dataio.frame_images import read_frame_media
    from workbench.viz import log_scene, new_recording

    live = new_recording("workbench_scene_notebook")
    viewer = rr.notebook.Viewer(recording=live, width="auto", height=600)
    log_scene(live, scene, lambda f: read_frame_media(scene, f, ("color",)))
    mo.vstack([mo.md("## The scene in the rerun viewer (truth boxes blue, the current camera's frustum; scrub the timeline)"), viewer])


if __name__ == "__main__":
    app.run()
