"""Sample with the registry: a plain target, a trained model, completions, or a rendering.

    python sample.py target=banana sampler=hmc num_chains=256 num_samples=2000 num_warmup=1000
    python sample.py ckpt_path=outputs/train/.../checkpoints/last.ckpt num_samples=64
    python sample.py ckpt_path=... diffusion_sampler=ddim diffusion_sampler.num_steps=50
    python sample.py ckpt_path=... mode=inpaint sampler=hmc                  # VAE / HVAE
    python sample.py target=render scene=caustic render.method=pssmlt render.spp=64

One function per ``mode`` (``configs/sample.yaml``; by default ``generate`` with a
``ckpt_path``, ``render`` with ``target=render``, else ``target``), each with its own
defaults (``mode_defaults``). Writes, in Hydra's run folder:
- ``target``: ``samples.pt`` (draws ``[draws, chains, *event]``, info, adapted sampler
  parameters), ``summary.csv`` (also printed), ``samples.png`` (scatter and density of the
  first two coordinates, with the exact density's contours where known), ``traces.png``;
- ``generate``: ``samples.pt``, ``samples.png`` (an image grid, or a scatter plot for 2-D
  data) and ``metrics.json``; sampling runs through Lightning's predict loop, so
  ``trainer=ddp`` spreads it over devices;
- ``inpaint``: ``inpaint.png`` (each row: the masked test digit, then completions sampled
  from the latent posterior with the registry sampler) and ``inpaint.pt``;
- ``render``: ``image.npy`` and ``image.pfm`` (linear HDR), ``image.png`` (tone-mapped,
  gamma 2.2) and ``render.json``, by path tracing (``render.method=pt|pt_mis``) or PSSMLT
  (``render.method=pssmlt``: ``render.mutation=kelemen`` is ``mh`` on primary samples with
  Kelemen's mixture from ``render.*`` unless the ``mh`` config names a proposal; ``mala``
  and ``hmc`` mix Kelemen's large steps with gradient-based moves; ``sampler=`` gives
  ``mh``, ``mala``/``hmc`` with ``sampler.wrap=true``, or a ``compose`` of them).

Without ``sampler=...`` (or ``diffusion_sampler=...``) a checkpoint samples with the sampler
it was trained with, and a target with ``hmc``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from genmcmc.io import atomic_save
from genmcmc.models import load_checkpoint
from genmcmc.render import render, render_pssmlt, save_image
from genmcmc.runs import (
    SampleWriter,
    model_sampler_config,
    predict_samples,
    sample_quality,
    to_unit_range,
    write_json,
    write_samples,
)
from genmcmc.samplers import sample
from genmcmc.samplers.initial import uniform_initial_state
from genmcmc.targets import half_mask
from genmcmc.validation import check_choice
from genmcmc.viz import plot_samples, plot_traces

log = logging.getLogger("genmcmc.sample")

CONFIGS = Path(__file__).resolve().parent / "configs"
DTYPES = {"float32": torch.float32, "float64": torch.float64}
RENDER_METHODS = ("pt", "pt_mis", "pssmlt")
PROPOSAL_OPTIONS = ("large_step_prob", "small_step", "s1", "s2", "sigma")  # render.*


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Run ``cfg.mode`` (or the mode ``cfg`` implies) and write its files into ``out_dir``."""
    mode = cfg.mode
    if mode is None:
        mode = "generate" if cfg.ckpt_path else "render" if cfg.get("render") else "target"
    check_choice("mode", mode, list(MODES))
    if mode in ("generate", "inpaint") and not cfg.ckpt_path:
        raise ValueError(f"mode={mode} samples a trained model: give ckpt_path=.../last.ckpt")
    if mode == "render" and cfg.get("render") is None:
        raise ValueError("mode=render needs the renderer's config: target=render scene=...")
    if mode in ("target", "render") and cfg.get("diffusion_sampler") is not None:
        raise ValueError(
            f"mode={mode} runs a registry MCMC sampler (sampler=hmc, mh, ...); "
            "diffusion_sampler=... is for checkpoints of diffusion and score models"
        )
    return MODES[mode](cfg, settings(cfg, mode), Path(out_dir))


def settings(cfg: DictConfig, mode: str) -> DictConfig:
    """``num_chains``, ``num_samples``, ``num_warmup``: the command line's, else the mode's
    entry in ``cfg.mode_defaults``."""
    defaults = cfg.mode_defaults.get(mode) or {}
    return OmegaConf.create(
        {
            key: cfg[key] if cfg[key] is not None else defaults.get(key)
            for key in ("num_chains", "num_samples", "num_warmup")
        }
    )


def run_target(cfg: DictConfig, n: DictConfig, out_dir: Path) -> dict:
    """Chains of ``cfg.sampler`` (default ``hmc``) on ``cfg.target``, with diagnostics."""
    check_choice("dtype", cfg.dtype, sorted(DTYPES))
    device, dtype = torch.device(cfg.device), DTYPES[cfg.dtype]
    target = instantiate(cfg.target)
    if hasattr(target, "to"):
        target = target.to(device=device, dtype=dtype)
    sampler_cfg = cfg.get("sampler") or OmegaConf.load(CONFIGS / "sampler" / "hmc.yaml")
    sampler = instantiate(sampler_cfg)
    generator = torch.Generator(device=device).manual_seed(cfg.seed)
    x0 = uniform_initial_state(target, n.num_chains, cfg.init_radius, generator, dtype)
    chains = sample(
        target,
        sampler,
        x0,
        n.num_samples,
        num_warmup=n.num_warmup,
        thin=cfg.thin,
        seed=generator,
        progress=cfg.progress,
    )

    atomic_save(
        {
            "samples": chains.samples.cpu(),
            "info": {k: v.cpu() for k, v in chains.info.items()},
            "params": chains.params,
        },
        out_dir / "samples.pt",
    )
    summary = chains.summary()
    summary.to_csv(out_dir / "summary.csv")
    log.info("%s on %s\n%s", sampler.name, type(target).__name__, summary)

    marginal = getattr(target, "marginal", None)
    log_density = marginal([0, 1]).log_prob if callable(marginal) else None
    plot_samples(
        chains.samples,
        out_dir / "samples.png",
        log_density,
        title=f"{sampler.name} on {type(target).__name__}:",
    )
    plot_traces(chains.samples, out_dir / "traces.png", max_chains=cfg.plot_chains)
    log.info("wrote samples.pt, summary.csv, samples.png, traces.png to %s", out_dir)
    return {"chains": chains, "summary": summary}


def run_render(cfg: DictConfig, n: DictConfig, out_dir: Path) -> dict:
    """Render ``cfg.scene`` by path tracing or PSSMLT; write the HDR and tone-mapped images."""
    r = cfg.render
    check_choice("render.method", r.method, RENDER_METHODS)
    check_choice("render.dtype", r.dtype, sorted(DTYPES))
    scene = instantiate(cfg.scene)
    common = dict(
        max_depth=r.max_depth,
        seed=cfg.seed,
        device=torch.device(cfg.device),
        dtype=DTYPES[r.dtype],
        time_limit_s=r.time_limit_s,
        progress=cfg.progress,
        batch_paths=r.batch_paths,
        compile=r.compile,
    )
    if r.method == "pssmlt":
        result = render_pssmlt(
            scene,
            r.width,
            r.height,
            r.spp,
            r.integrand,
            sampler=instantiate(cfg.sampler) if cfg.get("sampler") is not None else None,
            mutation=r.mutation,
            proposal_options={k: r[k] for k in PROPOSAL_OPTIONS},
            num_chains=r.num_chains,
            num_bootstrap=r.num_bootstrap,
            num_warmup=r.num_warmup,
            bootstrap_fraction=r.bootstrap_fraction,
            combine_large_steps=r.combine,
            **common,
        )
        image = result.image
        stats = {
            k: v.item() if isinstance(v, torch.Tensor) else v
            for k, v in result._asdict().items()
            if k != "image"
        }
    else:
        if cfg.get("sampler") is not None:
            raise ValueError(
                f"render.method={r.method} traces independent paths, no Markov chain; drop "
                f"sampler=... or use render.method=pssmlt"
            )
        paths = [0]
        image = render(
            scene,
            r.width,
            r.height,
            r.spp,
            r.method,
            callback=lambda done, total: paths.__setitem__(0, done),
            **common,
        )
        stats = {"paths": paths[0], "paths_per_pixel": paths[0] / (r.width * r.height)}
    stats = {"scene": scene.name, "method": r.method, **stats}
    for suffix in (".npy", ".pfm", ".png"):
        save_image(out_dir / f"image{suffix}", image)
    write_json(stats, out_dir / "render.json")
    log.info("%s: %s; wrote image.npy, image.pfm, image.png to %s", scene.name, stats, out_dir)
    return {"image": image, "stats": stats}


def load_model(cfg: DictConfig, device: str | torch.device = "cpu"):
    """The checkpoint's model, with ``sampler=``/``diffusion_sampler=`` (whichever group the
    model draws from) replacing its training sampler."""
    model = load_checkpoint(cfg.ckpt_path, map_location=device)
    sampler_cfg = model_sampler_config(cfg, type(model))
    if sampler_cfg is not None:
        model.sampler = instantiate(sampler_cfg)
    return model


def run_generate(cfg: DictConfig, n: DictConfig, out_dir: Path) -> dict:
    """``num_samples`` draws from the model saved in ``cfg.ckpt_path``, and their metric."""
    model = load_model(cfg)
    datamodule = instantiate(model.run_config["data"])
    writer = SampleWriter(out_dir)
    trainer = instantiate(
        cfg.trainer, callbacks=[writer], logger=False, enable_progress_bar=cfg.progress
    )
    samples = predict_samples(trainer, model, n.num_samples, cfg.batch_size, cfg.seed, out_dir)
    if samples is None:  # not rank 0
        return {}
    data_range = model.run_config["data_info"]["data_range"]
    write_samples(samples, out_dir, data_range, title=f"{type(model).__name__} samples")
    metrics = sample_quality(samples, datamodule, seed=cfg.seed)
    write_json(metrics, out_dir / "metrics.json")
    log.info(
        "%d samples from %s with %s: %s",
        len(samples),
        cfg.ckpt_path,
        type(model.sampler).__name__,
        metrics,
    )
    return {"samples": samples, "metrics": metrics}


def run_inpaint(cfg: DictConfig, n: DictConfig, out_dir: Path) -> dict:
    """Complete the masked half of test images by sampling the model's latent posterior: a
    grid whose rows are the input (hidden half grey), then ``num_chains`` completions."""
    device = torch.device(cfg.device)
    model = load_model(cfg, device)
    if not hasattr(model, "complete"):
        raise ValueError(
            f"mode=inpaint needs a latent-variable model (vae, hvae); got {type(model).__name__}"
        )
    if model.sampler is None:
        raise ValueError("mode=inpaint needs a registry sampler: sampler=hmc (or mala, mh)")
    datamodule = instantiate(model.run_config["data"])
    datamodule.setup("test")
    images = next(iter(datamodule.test_dataloader()))[: cfg.inpaint.num_inputs].to(device)
    mask = half_mask(images.shape[1:], which=cfg.inpaint.mask).to(device)
    generator = torch.Generator(device=device).manual_seed(cfg.seed)
    completions = model.complete(
        images,
        mask,
        n.num_chains,
        num_samples=n.num_samples,
        num_warmup=n.num_warmup,
        generator=generator,
        progress=cfg.progress,
    ).unflatten(0, (len(images), n.num_chains))
    rows = torch.cat([images[:, None], completions], dim=1).flatten(0, 1)
    grid = to_unit_range(rows, model.run_config["data_info"]["data_range"])
    inputs = slice(None, None, n.num_chains + 1)
    grid[inputs] = torch.where(mask, grid[inputs], 0.5)  # hidden: grey
    write_samples(grid, out_dir, None, name="inpaint", nrow=n.num_chains + 1)
    log.info(
        "wrote inpaint.png (%d inputs × %d completions) to %s", len(images), n.num_chains, out_dir
    )
    return {"grid": grid, "mask": mask}


MODES = {
    "target": run_target,
    "generate": run_generate,
    "inpaint": run_inpaint,
    "render": run_render,
}


@hydra.main(version_base="1.3", config_path="configs", config_name="sample")
def main(cfg: DictConfig) -> None:
    run(cfg, Path(HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    main()
