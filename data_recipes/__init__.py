"""Procedural scene recipes: the embedded default data. Each recipe module has a config
dataclass, PRESETS ("tiny" for tests, "default" for `make labels`) and
``main(config, out_dir) -> Path`` writing a scene folder, deterministic by seed."""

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
