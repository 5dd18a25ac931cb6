"""Training: overfitting one small batch reaches AP50 = 1, the same seed gives the same
weights, a resumed run equals an uninterrupted one, checkpoints are safetensors.

Cost: about 3 s on one test worker."""

import json
import pickle
from dataclasses import replace

import pytest
import torch

from tests.models.synthetic import TINY_DETECTOR, rectangles
from workbench.config import from_dict, to_dict
from workbench.dataio.errors import DataFormatError
from workbench.dataio.models import read_model, write_model
from workbench.models.augment import AugmentConfig
from workbench.models.optimisation import optimizer_tensors
from workbench.models.train import (
    TrainConfig,
    evaluate_samples,
    train_detector,
)

TINY = TrainConfig(
    detector=TINY_DETECTOR, input_scale=1.0, batch_size=4, epochs=2, warmup_steps=5,
    learning_rate=5e-3, threads=1,
)  # fmt: skip


def test_overfits_one_small_batch():
    samples = rectangles(4, seed=1)
    config = replace(TINY, epochs=150, augment=AugmentConfig(enabled=False), learning_rate=1e-2)
    model = train_detector(config, samples, progress=False)
    result = evaluate_samples(model, samples, config)
    assert result.stats["AP50"] == 1.0


def state_equal(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_same_seed_same_weights_other_seed_other_weights():
    samples = rectangles(8, seed=2)
    a = train_detector(TINY, samples, progress=False).state_dict()
    b = train_detector(TINY, samples, progress=False).state_dict()
    c = train_detector(replace(TINY, seed=1), samples, progress=False).state_dict()
    assert state_equal(a, b)
    assert not state_equal(a, c)


def test_resumed_run_equals_uninterrupted(tmp_path):
    samples, validation = rectangles(8, seed=3), rectangles(4, seed=4, index0=8)
    reports = []
    uninterrupted = train_detector(
        TINY, samples, validation, on_epoch=lambda r, m, o: reports.append(r), progress=False
    ).state_dict()
    assert [r.epoch for r in reports] == [1, 2]
    assert set(reports[-1].validation) == {"AP", "AP50", "AP75"}

    def save_first(report, model, optimizer):
        write_model(tmp_path / "m", model.state_dict(), {"task": "detector", "config": to_dict(TINY),
                    "classes": ["red", "blue"], "epochs_done": report.epoch}, optimizer_tensors(optimizer))  # fmt: skip

    train_detector(
        replace(TINY, epochs=1), samples, validation, on_epoch=save_first, progress=False
    )
    weights, manifest, optimizer = read_model(tmp_path / "m", with_optimizer=True)
    resumed = train_detector(
        TINY, samples, validation,
        resume={"model": weights, "optimizer": optimizer, "epoch": manifest["epochs_done"]},
        progress=False,
    ).state_dict()  # fmt: skip
    assert state_equal(uninterrupted, resumed)


def test_checkpoint_is_safetensors_and_pickle_is_refused(tmp_path):
    model = train_detector(replace(TINY, epochs=1), rectangles(4), progress=False)
    folder = write_model(tmp_path / "m", model.state_dict(),
                         {"task": "detector", "config": to_dict(TINY), "classes": ["red", "blue"]})  # fmt: skip
    raw = (folder / "model.safetensors").read_bytes()
    header = int.from_bytes(raw[:8], "little")
    assert json.loads(raw[8 : 8 + header])  # a JSON header, then raw tensor bytes
    weights, _, _ = read_model(folder)
    assert state_equal(weights, {k: v.cpu() for k, v in model.state_dict().items()})
    # A pickle under the safetensors name is refused, never unpickled.
    (folder / "model.safetensors").write_bytes(pickle.dumps({"w": torch.zeros(2)}))
    with pytest.raises(DataFormatError, match="safetensors"):
        read_model(folder)
    # A folder without the model marker is not read at all.
    (tmp_path / "other").mkdir()
    with pytest.raises(DataFormatError, match="not a model folder"):
        read_model(tmp_path / "other")


def test_config_round_trip_and_errors():
    assert from_dict(TrainConfig, to_dict(TINY)) == TINY
    assert from_dict(TrainConfig, json.loads(json.dumps(to_dict(TINY)))) == TINY
    with pytest.raises(ValueError, match=r"detector.backbone: unknown keys \['depth'\]"):
        from_dict(TrainConfig, {"detector": {"backbone": {"depth": 3}}})
    with pytest.raises(ValueError, match="epochs: expected an integer"):
        from_dict(TrainConfig, {"epochs": "ten"})
    with pytest.raises(ValueError, match="widths: expected 4 values"):
        from_dict(TrainConfig, {"detector": {"backbone": {"widths": [8, 8]}}})


def test_errors():
    with pytest.raises(ValueError, match="no training images"):
        train_detector(TINY, rectangles(0), progress=False)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="torch sees no CUDA device"):
            train_detector(replace(TINY, device="cuda"), rectangles(2), progress=False)
    with pytest.raises(ValueError, match="device must be 'cpu' or 'cuda'"):
        train_detector(replace(TINY, device="tpu"), rectangles(2), progress=False)
    with pytest.raises(ValueError, match="epochs must be >= 1"):
        replace(TINY, epochs=0)
