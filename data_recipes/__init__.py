"""Procedural scene recipes: the embedded default data. Each recipe module has a config
dataclass, PRESETS ("tiny" for tests, "default" for `make labels`),
``frame_count(config) -> int`` (the frames it renders) and ``main(config, out_dir) -> Path``
writing a scene folder, deterministic by seed.

A scene folder named ``RECIPE[_PRESET]_sSEED`` (``reef_survey_s0``, ``harbour_train_s12``;
no preset: ``default``) says how to make it: ``scene_of_folder`` reads the name and
``render_scenes`` makes the missing ones of a list under one progress bar."""

import re
import time
from contextlib import nullcontext
from pathlib import Path

RECIPES = ("indoor_rooms", "reef_survey", "worksite_rgbd", "harbour")


def load(name: str):
    """The recipe module called ``name``."""
    import importlib

    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; choose from {', '.join(RECIPES)}")
    return importlib.import_module(f"data_recipes.{name}")


def config_for(name: str, preset: str = "default", seed: int | None = None, **overrides):
    """A recipe's preset config, with a seed and any field overrides."""
    from dataclasses import replace

    module = load(name)
    if preset not in module.PRESETS:
        raise ValueError(
            f"recipe {name!r} has no preset {preset!r}; choose from {', '.join(module.PRESETS)}"
        )
    config = module.PRESETS[preset]
    if seed is not None:
        overrides["seed"] = seed
    if overrides:
        config = replace(config, **overrides)
    if "name" not in overrides:
        config = replace(config, name=f"{name}_{preset}_s{config.seed}")
    return config


def run(name: str, out_dir, preset: str = "default", seed: int | None = None, **overrides):
    return load(name).main(config_for(name, preset, seed, **overrides), out_dir)


def frame_count(name: str, config) -> int:
    """How many frames recipe ``name`` renders with ``config``."""
    return int(load(name).frame_count(config))


def scene_of_folder(folder) -> tuple[str, str, int]:
    """(recipe, preset, seed) that a folder named ``RECIPE[_PRESET]_sSEED`` holds; a
    ``ValueError`` naming the folder when its name is not one."""
    name = Path(folder).name
    for recipe in sorted(RECIPES, key=len, reverse=True):
        match = re.fullmatch(rf"{recipe}(?:_([a-z]+))?_s(\d+)", name)
        if match:
            preset = match.group(1) or "default"
            if preset not in load(recipe).PRESETS:
                raise ValueError(
                    f"{folder}: recipe {recipe!r} has no preset {preset!r}; choose from "
                    f"{', '.join(load(recipe).PRESETS)}"
                )
            return recipe, preset, int(match.group(2))
    raise ValueError(
        f"{folder}: not a scene name RECIPE[_PRESET]_sSEED (recipes: {', '.join(RECIPES)}; "
        "for example reef_survey_s0 or harbour_train_s12)"
    )


def render_scenes(folders, progress: bool = True, say=print) -> list[Path]:
    """Render each of ``folders`` (named ``RECIPE[_PRESET]_sSEED``) that has no scene.json
    yet, in order, under one bar over all their frames with an ETA (and each scene's own);
    the folders rendered. Every name is checked before the first render."""
    from data_recipes.common import all_scenes_progress

    specs = [(Path(f), *scene_of_folder(f)) for f in folders]
    missing = [s for s in specs if not (s[0] / "scene.json").is_file()]
    for folder, *_ in sorted(set(specs) - set(missing), key=specs.index):
        say(f"{folder}: up to date (scene.json present)")
    configs = [(folder, recipe, config_for(recipe, preset, seed, progress=progress))
               for folder, recipe, preset, seed in missing]  # fmt: skip
    frames = [frame_count(recipe, config) for _, recipe, config in configs]
    total = sum(frames)
    bar = all_scenes_progress(total, f"{len(configs)} scene{'s' * (len(configs) != 1)}") if progress and configs else nullcontext()  # fmt: skip
    with bar:
        for k, (folder, recipe, config) in enumerate(configs, 1):
            start = time.perf_counter()
            load(recipe).main(config, folder)
            say(f"{folder}: rendered ({k} of {len(configs)}, {frames[k - 1]} frames) in {time.perf_counter() - start:.0f} s")  # fmt: skip
    return [folder for folder, _, _ in configs]
