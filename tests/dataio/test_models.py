"""Model folders: which one a workflow uses (the full set, else the quick set) and how
``workbench info`` describes one.

Cost: about 3 s on one test worker."""

import torch

from workbench.cli import main
from workbench.dataio.models import find_model, write_model


def _model(folder, task="multibin", history=()):
    manifest = {"task": task, "config": {}, "classes": ["buoy", "tug"], "train": ["/d/harbour_train_s10"],
                "validation": ["/d/harbour_s3"], "n_train_samples": 12, "epochs_done": 3,
                "training_seconds": 42.0, "history": list(history)}  # fmt: skip
    return write_model(folder, {"w": torch.zeros(2)}, manifest)


def test_the_full_set_wins_then_the_quick_set_then_none(tmp_path):
    assert find_model(tmp_path, "harbour_multibin") == (None, "none")
    quick = _model(tmp_path / "quick" / "harbour_multibin")
    assert find_model(tmp_path, "harbour_multibin") == (quick, "quick")
    full = _model(tmp_path / "harbour_multibin")
    assert find_model(tmp_path, "harbour_multibin") == (full, "full")
    # A folder that is not a model of ours (no marker) is not taken for one.
    (tmp_path / "quick" / "foreign").mkdir()
    (tmp_path / "quick" / "foreign" / "manifest.json").write_text("{}")
    assert find_model(tmp_path, "foreign") == (None, "none")


def test_info_describes_a_model_folder(tmp_path, capsys):
    validation = {"OS": 0.9, "OE_deg": 5.0, "median_error_deg": 3.0, "MSE_d": 0.5}
    folder = _model(tmp_path / "m", history=[{"epoch": 3, "validation": validation}])
    assert main(["info", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "model      multibin (m)" in out and "classes    buoy, tug" in out
    assert "trained on harbour_train_s10" in out and "validation harbour_s3" in out
    assert "12 train samples" in out and "epochs     3 in 42 s" in out
    assert "validated  at epoch 3: OS 0.9000 (OE 5.0 deg)" in out
