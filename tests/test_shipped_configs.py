"""The training configs under ``configs/`` that the Makefile passes to ``workbench train KIND
... --config FILE``: each parses into KIND's config (a misspelt field or a wrong value fails
here, not hours into ``make models``), and every file under ``configs/`` is one of them.

Cost: under 1 s on one test worker."""

import json
import re
from pathlib import Path

import pytest

from workbench.pipelines.train import config_from_dict

ROOT = Path(__file__).resolve().parents[1]


def makefile_training_configs(makefile: Path) -> list[tuple[str, str]]:
    """(kind, config path) of every ``workbench train KIND ... --config FILE`` recipe of the
    Makefile, backslash-continued lines joined."""
    text = makefile.read_text().replace("\\\n", " ")
    found = []
    for line in text.splitlines():
        kind = re.search(r"workbench train (\S+)", line)
        config = re.search(r"--config (\S+)", line)
        if kind and config:
            found.append((kind.group(1), config.group(1)))
    return found


TRAINING_CONFIGS = makefile_training_configs(ROOT / "Makefile")


def test_the_makefile_names_its_training_configs():
    assert ("keypoint-crops", "configs/keypoint_crops.json") in TRAINING_CONFIGS
    named = {path for _, path in TRAINING_CONFIGS}
    shipped = {str(p.relative_to(ROOT)) for p in (ROOT / "configs").rglob("*.json")}
    assert shipped == named, f"configs no make target uses: {sorted(shipped - named)}"


@pytest.mark.parametrize(("kind", "path"), TRAINING_CONFIGS, ids=[p for _, p in TRAINING_CONFIGS])
def test_each_config_parses_into_its_kind(kind, path):
    data = json.loads((ROOT / path).read_text())
    config = config_from_dict(kind, data)
    assert config.epochs == data.get("epochs", config.epochs)
    for name in ("threads", "learning_rate", "first_stage", "init_backbone"):
        if name in data:
            assert getattr(config, name) == data[name]


def test_a_misspelt_field_is_refused():
    with pytest.raises(ValueError, match="unknown keys .*jitter_shfit"):
        config_from_dict("keypoint-crops", {"crops": {"jitter_shfit": 0.1}})
