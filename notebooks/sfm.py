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
    # Reconstruction from two images (the SfM paper)

    The paper's pipeline, every step switchable: median and Gaussian filters, FAST features
    with a binary descriptor, FLANN matching with the ratio test, RANSAC, the essential
    matrix (from the fundamental matrix as the paper, or the five-point method), the pose,
    triangulation, the point filters, and a Delaunay surface. By default two frames of a
    tiny generated reef, 0.5 m apart along the survey line, whose true poses say how good
    the estimated pose is; or give two images and a camera file (`workbench calibrate`).
    """)


@app.cell
def _(mo):
    image1_path = mo.ui.text(value="", label="image 1", full_width=True)
    image2_path = mo.ui.text(value="", label="image 2", full_width=True)
    camera_path = mo.ui.text(value="", label="camera.json / OpenCV YAML", full_width=True)
    preset = mo.ui.dropdown(["default", "paper"], value="default", label="settings")
    median = mo.ui.slider(0, 11, step=1, value=0, label="median (0 off, odd)", show_value=True)
    gaussian = mo.ui.slider(0, 11, step=1, value=0, label="Gaussian (0 off, odd)", show_value=True)
    threshold = mo.ui.slider(2, 40, step=1, value=5, label="FAST threshold", show_value=True)
    essential = mo.ui.dropdown(["direct", "fundamental"], value="direct", label="essential matrix")
    mo.vstack([
        mo.md("Leave the paths empty for the generated reef."),
        mo.hstack([image1_path, image2_path, camera_path]),
        mo.hstack([preset, median, gaussian, threshold, essential], justify="start"),
    ])
    return camera_path, essential, gaussian, image1_path, image2_path, median, preset, threshold


@app.cell
def _(Path, camera_path, data_recipes, image1_path, image2_path, mo, read_scene, tempfile):
    from workbench.dataio.camera_file import read_camera
    from workbench.dataio.frame_images import frame_image_path
    from workbench.dataio.images import read_color
    from workbench.evaluate.poses import relative_camera_pose

    try:  # bad paths say why here, instead of blanking the cells below
        if image1_path.value.strip() or image2_path.value.strip() or camera_path.value.strip():
            paths = [Path(image1_path.value.strip()), Path(image2_path.value.strip())]
            camera = read_camera(camera_path.value.strip())
            truth = None
        else:
            reef = read_scene(data_recipes.run("reef_survey", Path(tempfile.mkdtemp()) / "reef", preset="tiny", progress=False))
            paths = [frame_image_path(reef, reef.frame(i), "color") for i in (0, 4)]
            camera = reef.frame(0).camera
            truth = relative_camera_pose(reef.frame(0).camera.T_world_from_cam, reef.frame(4).camera.T_world_from_cam)
        images = [read_color(p) for p in paths]
    except (ValueError, OSError) as error:
        mo.stop(True, mo.callout(mo.md(f"**Cannot read these inputs.** {error}"), kind="danger"))
    return camera, images, paths, truth


@app.cell
def _(essential, gaussian, median, preset, threshold):
    from dataclasses import replace

    from workbench.sfm.two_view import TwoViewConfig

    odd = lambda k: k if k in (0,) or k % 2 else k + 1  # noqa: E731  filters take odd sizes
    base = TwoViewConfig.paper() if preset.value == "paper" else TwoViewConfig()
    config = replace(base, median_kernel=odd(median.value), gaussian_kernel=odd(gaussian.value),
                     fast_threshold=threshold.value, essential=essential.value)
    return (config,)


@app.cell
def _(config, images, mo):
    import cv2

    from workbench.sfm.plots import filter_panels

    panels = filter_panels(images[0], config)
    mo.vstack([mo.md("## The filters side by side (image 1, FAST keypoints counted)"), mo.image(cv2.imencode(".png", panels[:, :, ::-1])[1].tobytes())])


@app.cell
def _(camera, config, images, mo, truth):
    from workbench.evaluate.poses import relative_pose_error
    from workbench.sfm.compare import compare_settings, filter_settings
    from workbench.sfm.two_view import reconstruct_two_view

    try:
        result = reconstruct_two_view(images[0], images[1], camera, camera, config)
    except ValueError as error:
        mo.stop(True, mo.callout(mo.md(f"**No pose from these settings.** {error}"), kind="warn"))
    table = compare_settings(images[0], images[1], camera, camera, filter_settings(config), truth)
    errors = relative_pose_error(result.T_cam2_from_cam1, truth) if truth is not None else None
    said = f"rotation error {errors[0]:.2f} deg, translation direction error {errors[1]:.2f} deg" if errors else "no true pose to compare with"
    mo.vstack([
        mo.md(f"## These settings: {result.counts['matched']} matches, {result.counts['inliers']} inliers, {result.counts['points']} points kept; {said}"),
        mo.md("### The filter rows of the paper's Table I on this pair"),
        mo.ui.table(table.round(3).to_dict("records"), selection=None),
    ])
    return (result,)


@app.cell
def _(images, mo, result):
    import cv2 as _cv2

    from workbench.sfm.plots import draw_matches

    drawn = draw_matches(images[0], images[1], result)
    dropped = result.points["reason"].value_counts().to_dict()
    mo.vstack([
        mo.md("## Matches: RANSAC's inliers **bluish green**, rejected **vermillion**"),
        mo.image(_cv2.imencode(".png", drawn[:, :, ::-1])[1].tobytes()),
        mo.md(f"Triangulated inliers by filter outcome ('' = kept): {dropped}"),
    ])


@app.cell
def _(camera, images, mo, os, paths, result):
    # The rerun viewer, embedded (offline: RERUN_NOTEBOOK_ASSET=inline): cameras, points
    # coloured by reprojection error, the Delaunay surface.
    os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    import rerun as rr
    import rerun.notebook  # noqa: F401

    from workbench.pipelines.reconstruct import two_view_reconstruction
    from workbench.viz import new_recording
    from workbench.viz.sfm import log_reconstruction

    reconstruction = two_view_reconstruction(result, paths, camera, "notebook")
    live = new_recording("workbench_sfm_notebook")
    viewer = rr.notebook.Viewer(recording=live, width="auto", height=600)
    log_reconstruction(live, reconstruction, images)
    mo.vstack([mo.md("## Cameras, points and surface in 3D (rerun)"), viewer])


if __name__ == "__main__":
    app.run()
