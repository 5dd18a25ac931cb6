"""Trained-model folders: ``model.safetensors`` (the weights), ``optimizer.safetensors`` (to
resume), ``manifest.json`` (config, data hashes, metrics per epoch, versions).

Weights are safetensors, never pickle: loading reads tensors and nothing else runs. The
folder is an owned output (kind "model"), replaced atomically at every checkpoint, so a run
killed mid-epoch leaves the previous epoch's checkpoint whole.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from workbench.dataio.atomic import atomic_directory, default_mode, output_kind
from workbench.dataio.errors import DataFormatError, read_json

MODEL_FORMAT = "workbench-model/1"
WEIGHTS = "model.safetensors"
OPTIMIZER = "optimizer.safetensors"


def write_model(
    out_dir: str | Path,
    weights: dict,
    manifest: dict,
    optimizer: dict | None = None,
    inputs=(),
) -> Path:
    """Write (or atomically replace) a model folder: named tensors and the manifest."""
    # heavy: loaded on first use, so importing this module stays cheap
    from safetensors.torch import save_file

    with atomic_directory(out_dir, "model", inputs) as tmp:
        tensors = {WEIGHTS: weights, OPTIMIZER: optimizer or {}}
        for name, named in tensors.items():
            if named:
                save_file({k: v.detach().cpu().contiguous() for k, v in named.items()}, tmp / name)
                # safetensors creates files private (0600); models are shared like any output.
                os.chmod(tmp / name, default_mode(False))
        text = json.dumps({"format": MODEL_FORMAT, **manifest}, indent=2, default=str)
        (tmp / "manifest.json").write_text(text + "\n")
    return Path(out_dir)


def read_model_manifest(folder: str | Path) -> dict:
    """The manifest of a model folder the workbench wrote; DataFormatError otherwise."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataFormatError(folder, "model folder not found")
    if output_kind(folder) != "model":
        raise DataFormatError(folder, "not a model folder of the workbench (no model marker)")
    manifest = read_json(folder / "manifest.json")
    if not isinstance(manifest, dict) or manifest.get("format") != MODEL_FORMAT:
        raise DataFormatError(
            folder / "manifest.json", f"not a {MODEL_FORMAT} manifest", key="format"
        )
    for key in ("task", "config", "classes"):
        if key not in manifest:
            raise DataFormatError(folder / "manifest.json", "missing", key=key)
    return manifest


QUICK_SET = "quick"  # models/quick/: `make models-quick`'s small models, under the same names


def find_model(models_dir: str | Path, name: str) -> tuple[Path | None, str]:
    """The model ``name`` to use from ``models_dir``: the full set's (``make models``) when
    it holds a model folder of ours, else the quick set's (``make models-quick``), with
    which set it is ("full", "quick"); (None, "none") without either."""
    for folder, which in ((Path(models_dir) / name, "full"), (Path(models_dir) / QUICK_SET / name, "quick")):  # fmt: skip
        if output_kind(folder) == "model" and (folder / "manifest.json").is_file():
            return folder, which
    return None, "none"


def _load(path: Path) -> dict:
    # heavy: loaded on first use, so importing this module stays cheap
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    if not path.is_file():
        raise DataFormatError(path, "not found")
    try:
        return load_file(path)
    except (SafetensorError, OSError, ValueError) as err:
        raise DataFormatError(path, f"not a readable safetensors file: {err}") from err


def read_model(folder: str | Path, with_optimizer: bool = False) -> tuple[dict, dict, dict | None]:
    """(weights, manifest, optimizer tensors or None) of a model folder."""
    folder = Path(folder)
    manifest = read_model_manifest(folder)
    weights = _load(folder / WEIGHTS)
    for name, tensor in weights.items():
        # A diverged training saves NaN weights, which would load and predict nothing.
        if tensor.is_floating_point() and not bool(tensor.isfinite().all()):
            count = int((~tensor.isfinite()).sum())
            raise DataFormatError(folder / WEIGHTS, f"{count} of {tensor.numel()} values are not finite (a training that diverged?)", key=name)  # fmt: skip
    optimizer = None
    if with_optimizer and (folder / OPTIMIZER).is_file():
        optimizer = _load(folder / OPTIMIZER)
    return weights, manifest, optimizer


def check_weights(expected: dict, weights: dict, path: str | Path, what: str = "the manifest's config and classes") -> None:  # fmt: skip
    """Refuse ``weights`` (name -> tensor, as read from ``path``) that do not fit the network
    built from the manifest: ``expected`` is that network's state dict. One line names the
    file, the first tensor that is missing, extra, of another shape or of another dtype,
    and the problem (a model folder whose manifest was edited, or whose weights come from
    another configuration, otherwise fails inside torch's loader).

    Raises:
        DataFormatError: keyed by the tensor's name.
    """
    path = Path(path)
    missing = [name for name in expected if name not in weights]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise DataFormatError(path, f"missing: {what} need this tensor{more}", key=missing[0])
    extra = [name for name in weights if name not in expected]
    if extra:
        more = f" (and {len(extra) - 1} more)" if len(extra) > 1 else ""
        raise DataFormatError(path, f"a tensor that {what} do not have{more}", key=extra[0])
    for name, tensor in expected.items():
        got = weights[name]
        if tuple(got.shape) != tuple(tensor.shape):
            raise DataFormatError(path, f"shape {tuple(got.shape)}, but {what} give {tuple(tensor.shape)}", key=name)  # fmt: skip
        if got.dtype != tensor.dtype:
            raise DataFormatError(path, f"dtype {got.dtype}, but {what} give {tensor.dtype}", key=name)  # fmt: skip
