"""Every config composes and instantiates; the registries and their config groups stay equal."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from hydra.utils import get_class, instantiate
from omegaconf import OmegaConf

from genmcmc.models.diffusion_samplers import DIFFUSION_SAMPLERS
from genmcmc.samplers import SAMPLERS, Sampler

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def group(name: str) -> list[str]:
    return sorted(p.stem for p in (CONFIGS / name).glob("*.yaml"))


def compose_sample(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="sample", overrides=overrides)


@pytest.mark.parametrize(
    ("group_name", "registry"), [("sampler", SAMPLERS), ("diffusion_sampler", DIFFUSION_SAMPLERS)]
)
def test_registries_equal_their_config_groups(group_name, registry):
    """configs/sampler holds the MCMC registry, configs/diffusion_sampler the diffusion
    samplers: one config per registry name, which instantiates its class, plus presets (a
    paper's recipe) whose defaults start from one of them and build the same class."""
    assert set(SAMPLERS).isdisjoint(DIFFUSION_SAMPLERS)
    assert set(group(group_name)) >= set(registry)
    for name, cls in registry.items():
        assert get_class(OmegaConf.load(CONFIGS / group_name / f"{name}.yaml")._target_) is cls
        assert cls.name == name
        built = instantiate(compose_sample([f"{group_name}={name}"])[group_name])
        assert built.name == name and isinstance(built, Sampler) == (group_name == "sampler")
    for preset in set(group(group_name)) - set(registry):
        base = OmegaConf.load(CONFIGS / group_name / f"{preset}.yaml").defaults[0]
        while base not in registry:  # a preset of a preset
            base = OmegaConf.load(CONFIGS / group_name / f"{base}.yaml").defaults[0]
        target = compose_sample([f"{group_name}={preset}"])[group_name]._target_
        assert get_class(target) is registry[base], preset


def test_noise_conditional_annealing_from_overrides():
    cfg = compose_sample(
        [
            "sampler=annealed_langevin",
            "sampler.initial_temperature=null",
            "sampler.sigma_max=10",
            "sampler.sigma_min=0.01",
        ]
    )
    assert instantiate(cfg.sampler).mode == "noise_conditional"


@pytest.mark.parametrize("name", [t for t in group("target") if t != "render"])
def test_target_config_instantiates(name):
    target = instantiate(compose_sample([f"target={name}"]).target)
    assert callable(target.log_prob) and len(target.event_shape) == 1


@pytest.mark.parametrize("scene", group("scene"))
def test_render_target_config_composes_with_every_scene(scene):
    """target=render (a global package) brings the scene group and the render.* options;
    sample.py renders instead of sampling a `target` node."""
    cfg = compose_sample(["target=render", f"scene={scene}", "render.method=pt"])
    assert "target" not in cfg and cfg.render.method == "pt"
    assert instantiate(cfg.scene).name == scene
    assert set(cfg.render) >= {"method", "integrand", "spp", "time_limit_s", "num_chains"}
    assert "render" not in compose_sample([]) and "scene" not in compose_sample([])


def test_unknown_keys_are_rejected():
    with pytest.raises(ConfigCompositionException):
        compose_sample(["sampler=hmc", "sampler.stepsize=0.1"])
    with pytest.raises(ConfigCompositionException):
        compose_sample(["num_chain=3"])


def test_bad_sampler_value_is_named():
    with pytest.raises(Exception, match="step_size"):
        instantiate(compose_sample(["sampler=hmc", "sampler.step_size=-1"]).sampler)
