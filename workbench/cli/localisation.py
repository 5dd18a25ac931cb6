"""``workbench localisation``, the localisation thesis' workflow: a scene's cameras from one
image each against its labelled room (the 9-keypoint network is trained by ``workbench
train keypoints``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.cli.common import (
    POSITIVE,
    UNIT,
    _check_record,
    _write_recording,
    add_config_option,
    add_device_options,
    config_default,
    detection_source,
    progress_of,
    workflow_config,
)
from workbench.dataio.frame_images import frame_image_path
from workbench.dataio.images import read_color
from workbench.dataio.summary_json import measured
from workbench.pipelines import localisation

LOCALIZE_FLAGS = {
    "localize.gate_px": "gate_px",
    "localize.ransac_px": "ransac_px",
    "fit_boxes": "fit_boxes",
}


def cmd_localisation(args: argparse.Namespace) -> int:

    config = workflow_config(args, localisation.LocalisationConfig, LOCALIZE_FLAGS)
    source = detection_source(args, model=args.model, score=args.min_score)
    inputs = [args.scene, args.labels, args.model] + ([args.crops] if args.crops else [])
    _check_record(args.record, inputs + [args.out])
    run = localisation.main(
        config, args.scene, args.out, source, labels_dir=args.labels, crops_dir=args.crops,
        progress=progress_of(args),
    )  # fmt: skip
    s = run.summary
    print(f"localised {s['n_localised']} of {s['n_frames']} frames: {localisation.errors_text(s)} -> {args.out}")  # fmt: skip
    print(
        f"objects: 5-px accuracy {measured(s['acc5_mesh'], '.3f')} (mesh vertices), "
        f"{measured(s['acc5_points'], '.3f')} (9 points), mean 9-point error "
        f"{measured(s['mean_points_px'], '.2f', ' px')}, ADD 10 % {measured(s['add_accuracy'], '.3f')}, "
        f"corner-order error {measured(s['corner_order_error'], '.3f')}, found "
        f"{measured(s['found'], '.3f')}; association gate {s['gate_px']:.1f} px ({s['gate_from']}), "
        f"RANSAC threshold {s['ransac_px']:.1f} px"
    )
    if s["refusals"]:
        print("refused: " + ", ".join(f"{k} {v}" for k, v in s["refusals"].items()))
    if args.record:
        from workbench.viz.localisation import (
            record_localisation,
        )  # rerun: loaded only when recording

        scene = run.scene
        by_id = {f.frame_id: f for f in scene.frames}
        images = lambda fid: read_color(frame_image_path(scene, by_id[fid], "color"))  # noqa: E731
        _write_recording(
            args.record, inputs + [args.out],
            lambda path: record_localisation(scene, run.labels, run.result, path, images),
        )  # fmt: skip
    return 0


def add_localisation(parser) -> None:
    """``workbench localisation SCENE --labels DIR --model DIR [--crops DIR] --out DIR``."""
    parser.add_argument("scene", type=Path, help="scene folder")
    parser.add_argument("--labels", type=Path, required=True, help="the scene's label dataset")
    parser.add_argument(
        "--model", type=Path, required=True, help="keypoint model (train keypoints)"
    )
    parser.add_argument("--crops", type=Path, default=None,
                        help="crop stage (train keypoint-crops) that refines each object's points "
                        "in its crop; its validation error then sets the gate")  # fmt: skip
    parser.add_argument("--out", type=Path, required=True, help="output folder to write")
    parser.add_argument("--min-score", type=UNIT, default=None, help="default: the model's")

    def default(field: str) -> str:
        return config_default("workbench.pipelines.localisation", "LocalisationConfig", field)

    parser.add_argument("--gate-px", type=POSITIVE, default=None,
                    help="mean distance of a prediction to a box's projection to associate it "
                    "(default: twice the model's measured validation error, its 90th percentile; "
                    "20 for a model trained without validation)")  # fmt: skip
    parser.add_argument("--ransac-px", type=POSITIVE, default=None,
                    help="the final PnP's RANSAC threshold (default: the model's measured mean "
                    "validation error; for a model trained without validation"
                    + default("localize.pnp.reprojection_px")[len(" (default:"):])  # fmt: skip
    parser.add_argument("--fit-boxes", action=argparse.BooleanOptionalAction, default=None,
                        help="replace each object's predicted points by the projection of the box "
                        "that fits them closest under the frame's camera" + default("fit_boxes"))  # fmt: skip
    add_config_option(
        parser, "LocalisationConfig (localize, fit_boxes, max_mesh_vertices, batch_size)"
    )
    add_device_options(parser)
    parser.add_argument("--record", type=Path, default=None, help="write a rerun recording (.rrd)")
    parser.set_defaults(func=cmd_localisation)
