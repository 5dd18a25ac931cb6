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
    # The harbour: monocular 3D boxes and camera + lidar fusion (the ship thesis)

    An own vessel's camera sees ships, small craft and buoys. Each 2D detection's crop goes
    to MultiBin (local yaw and dimensions); the ray through the box turns the local yaw into
    the global one (Eq. 3.13); the correspondence constraint (each side of the 2D box is
    the projection of a box corner, Eq. 3.19-3.25) gives 256 candidate translations, solved
    by least squares at once, and the one whose reprojected box fits best is kept. With the
    lidar, each detection's cluster of points measures the yaw (L-shape fit) and the
    position, and chooses among the candidates; a Kalman filter per track fuses camera and
    lidar (Eq. 3.26-3.40). By default a short generated sequence with the noisy oracle, and
    MultiBin replaced by the truth; give a MultiBin model (`make models` trains
    `models/harbour_multibin`) for the learned one.
    """)


@app.cell
def _(Path, mo):
    from workbench.dataio.models import find_model

    _repo = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd()
    _found, _which = find_model(_repo / "models", "harbour_multibin")
    _using = f"MultiBin from `{_found}` (the {_which} set)" if _found else "no MultiBin under `models/` (`make models-quick` trains one in a minute): the truth's yaw and size stand in"
    scene_path = mo.ui.text(value="", label="scene folder", full_width=True)
    multibin_path = mo.ui.text(value=str(_found or ""), label="MultiBin model (empty: the truth's yaw and size)", full_width=True)
    oracle = mo.ui.dropdown(["perfect", "default", "hard"], value="default", label="oracle")
    lidar = mo.ui.switch(value=True, label="lidar")
    configurations = mo.ui.dropdown(["256", "1024", "4096"], value="256", label="configurations")
    mo.vstack([
        mo.md(f"Leave the scene empty for a generated 30-frame harbour sequence. {_using}."),
        mo.hstack([scene_path, multibin_path]),
        mo.hstack([oracle, lidar, configurations], justify="start"),
    ])
    return configurations, lidar, multibin_path, oracle, scene_path


@app.cell
def _(Path, data_recipes, mo, read_scene, scene_path, tempfile):
    from workbench.dataio.truth import read_truth_tracks

    try:  # bad paths say why here, instead of blanking the cells below
        if scene_path.value.strip():
            scene = read_scene(scene_path.value.strip(), load_mesh=False)
        else:
            folder = data_recipes.run("harbour", Path(tempfile.mkdtemp()) / "harbour", preset="tiny",
                                      seed=0, n_frames=30, progress=False)
            scene = read_scene(folder, load_mesh=False)
        truth = read_truth_tracks(scene.root)
    except (ValueError, OSError) as error:
        mo.stop(True, mo.callout(mo.md(f"**Cannot read this scene.** {error}"), kind="danger"))
    return scene, truth


@app.cell
def _(Path, configurations, lidar, mo, multibin_path, oracle, scene):
    from dataclasses import replace

    from workbench.pipelines import mono3d, mono3d_eval
    from workbench.pipelines.scene_inputs import oracle_detections

    if multibin_path.value.strip():
        from workbench.pipelines.multibin import load_multibin

        estimator = load_multibin(Path(multibin_path.value.strip()))
    else:
        estimator = mono3d_eval.TruthEstimator(scene)
    config = mono3d.Mono3DConfig(use_lidar=lidar.value)
    config = replace(config, monocular=replace(config.monocular, configurations=int(configurations.value)))
    detections = oracle_detections(scene, oracle.value)
    result = mono3d.run_mono3d(scene, detections, estimator, config)
    matched = mono3d_eval.match_truth(scene, result.boxes)
    evaluation = mono3d_eval.evaluation_table(matched)
    _lifted = int((matched["reason"] == "").sum())
    mo.vstack([
        mo.md(f"## Lifted {_lifted} of {len(matched)} detections: camera, lidar and fused against the truth"),
        mo.ui.table(evaluation.round(3).to_dict("records"), selection=None),
    ])
    return config, matched, result


@app.cell
def _(matched, mo):
    _frames = sorted(set(matched.loc[matched["reason"] == "", "frame_id"])) or [0]
    frame_pick = mo.ui.slider(steps=_frames, value=_frames[len(_frames) // 2], label="frame", show_value=True)
    frame_pick
    return (frame_pick,)


@app.cell
def _(frame_pick, matched, mo, scene, truth):
    import cv2

    from workbench.dataio.frame_images import frame_image_path
    from workbench.dataio.images import read_color
    from workbench.lift.mono_plots import draw_frame

    frame = scene.frame(int(frame_pick.value))
    drawn = draw_frame(read_color(frame_image_path(scene, frame, "color")), frame.camera, matched, frame.frame_id, truth)
    _rows = matched[(matched["frame_id"] == frame.frame_id) & (matched["reason"] == "")]
    _options = {f"{r['class']} (det {r['det_id']})": str(r["det_id"]) for r in _rows.to_dict("records")}
    det_pick = mo.ui.dropdown(_options, value=next(iter(_options), None), label="object to show its candidates")
    mo.vstack([
        mo.md(f"## Frame {frame.frame_id}: 2D boxes, the camera's 3D boxes (orange) and the truth (blue)"),
        mo.image(cv2.imencode(".png", drawn[:, :, ::-1])[1].tobytes()),
        det_pick,
    ])
    return det_pick, frame


@app.cell
def _(config, det_pick, frame, matched, mo):
    import numpy as np

    from workbench.lift import monocular
    from workbench.lift.mono_plots import candidates_figure
    from workbench.transforms import invert_pose

    mo.stop(det_pick.value is None, mo.md("Pick an object to see its candidate translations."))
    row = matched[(matched["frame_id"] == frame.frame_id) & (matched["det_id"] == int(det_pick.value))].iloc[0]
    _P = monocular.pinhole_projection(frame.camera.intrinsics.K)
    _image = (frame.camera.intrinsics.width, frame.camera.intrinsics.height)
    solved = monocular.solve_translation([[row.x1, row.y1, row.x2, row.y2]], [[row.h, row.w, row.l]],
                                         [row.rotation_y], _P, config.monocular, _image)
    _true = None
    if np.isfinite(row.true_cx):
        _, _true, _ = monocular.camera_boxes_from_upright([row.true_cx, row.true_cy, row.true_cz],
                                                           [row.true_sx, row.true_sy, row.true_sz], [row.true_yaw],
                                                           invert_pose(frame.camera.T_world_from_cam))
    candidates_figure(solved.candidates[0], np.where(solved.in_front[0], solved.fit_error[0], np.inf),
                      int(solved.chosen[0]), None if _true is None else _true[0],
                      f"{row['class']}: {solved.candidates.shape[1]} candidate translations (bird's-eye, camera frame)")


@app.cell
def _(matched, mo, truth):
    from workbench.lift.mono_plots import birdseye_figure

    mo.vstack([mo.md("## Bird's-eye: camera only, fused and true positions over time"),
               birdseye_figure(matched, truth)])


@app.cell
def _(config, mo, os, result, scene, truth):
    # The rerun viewer, embedded (offline: RERUN_NOTEBOOK_ASSET=inline): the own vessel's
    # camera with its detections, the lidar scans, the camera's, the lidar's and the fused boxes.
    os.environ.setdefault("RERUN_NOTEBOOK_ASSET", "inline")
    import rerun as rr
    import rerun.notebook  # noqa: F401

    from workbench.dataio.frame_images import frame_image_path as _path
    from workbench.dataio.images import read_color as _read
    from workbench.dataio.lidar import read_scan, read_scan_index
    from workbench.viz import new_recording
    from workbench.viz.mono3d import log_mono3d

    _index = read_scan_index(scene.root)
    _rows = {int(r["frame_id"]): r for _, r in _index.iterrows()} if _index is not None else {}
    live = new_recording("workbench_mono3d_notebook")
    viewer = rr.notebook.Viewer(recording=live, width="auto", height=600)
    log_mono3d(live, scene, result, 2, lambda fid: _read(_path(scene, scene.frame(fid), "color")),
               (lambda fid: read_scan(scene.root, _rows[fid]).points_world() if fid in _rows else None) if config.use_lidar else None,
               truth)
    mo.vstack([mo.md("## The run in the rerun viewer"), viewer])


if __name__ == "__main__":
    app.run()
