"""Sample a plain target with any registry sampler, or a trained model from its checkpoint.

    python sample.py target=banana sampler=hmc num_chains=256 num_samples=2000 num_warmup=1000
    python sample.py ckpt_path=outputs/train/.../checkpoints/last.ckpt num_samples=64
    python sample.py ckpt_path=... sampler=ddim sampler.num_steps=50      # or ancestral, pc
    python sample.py ckpt_path=... task=inpaint sampler=hmc               # VAE / HVAE
    python sample.py target=render scene=caustic sampler=mh render.method=pssmlt render.spp=64

Writes, in Hydra's run folder:
- target mode: ``samples.pt`` (draws ``[draws, chains, *event]``, info, adapted sampler
  parameters), ``summary.csv`` (also printed), ``samples.png`` (scatter and density of the
  first two coordinates, with the exact density's contours where known), ``traces.png``;
- checkpoint mode (``task=generate``): ``samples.pt``, ``samples.png`` (an image grid, or a
  scatter plot for 2-D data) and ``metrics.json``; sampling runs through Lightning's predict
  loop, so ``trainer=ddp`` spreads it over devices;
- ``task=inpaint``: ``inpaint.png`` (each row: the masked test digit, then completions
  sampled from the latent posterior with the registry sampler) and ``inpaint.pt``;
- ``target=render`` (``configs/target/render.yaml``): ``image.npy`` and ``image.pfm`` (linear
  HDR), ``image.png`` (tone-mapped, gamma 2.2) and ``render.json``, rendered by path tracing
  (``render.method=pt|pt_mis``) or by PSSMLT (``render.method=pssmlt``: ``mh`` on primary
  samples; an ``mh`` config without a proposal gets Kelemen's mixture from ``render.*``).

Without ``sampler=...`` a checkpoint samples with the sampler it was trained with, and a
target with ``hmc``.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from genmcmc.io import atomic_save
from genmcmc.models import load_checkpoint
from genmcmc.render import num_dims, pssmlt_proposal, render, render_pssmlt, save_image
from genmcmc.runs import (
    SampleWriter,
    predict_samples,
    sample_quality,
    to_unit_range,
    write_json,
    write_samples,
)
from genmcmc.samplers import MH, sample
from genmcmc.targets import half_mask
from genmcmc.viz import plot_samples, plot_traces

log = logging.getLogger("genmcmc.sample")

CONFIGS = Path(__file__).resolve().parent / "configs"
DTYPES = {"float32": torch.float32, "float64": torch.float64}
TASKS = ("generate", "inpaint")
RENDER_METHODS = ("pt", "pt_mis", "pssmlt")


def initial_state(target, num_chains: int, radius: float, generator, device, dtype):
    """Chains uniform in ``[-radius, radius]^event`` (Stan's default initialisation)."""
    event_shape = getattr(target, "event_shape", None)
    if event_shape is None:
        raise ValueError(f"{type(target).__name__} declares no event_shape; cannot place chains")
    u = torch.rand((num_chains, *event_shape), generator=generator, device=device, dtype=dtype)
    return radius * (2.0 * u - 1.0)


def run(cfg: DictConfig, out_dir: Path) -> dict:
    if cfg.ckpt_path is not None:
        return run_checkpoint(cfg, Path(out_dir))
    if cfg.get("render") is not None:
        return run_render(cfg, Path(out_dir))
    if cfg.dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}; got {cfg.dtype!r}")
    device, dtype = torch.device(cfg.device), DTYPES[cfg.dtype]
    target = instantiate(cfg.target)
    if hasattr(target, "to"):
        target = target.to(device=device, dtype=dtype)
    sampler_cfg = (
        cfg.sampler
        if cfg.get("sampler") is not None
        else OmegaConf.load(CONFIGS / "sampler" / "hmc.yaml")
    )
    sampler = instantiate(sampler_cfg)
    generator = torch.Generator(device=device).manual_seed(cfg.seed)
    x0 = initial_state(target, cfg.num_chains, cfg.init_radius, generator, device, dtype)
    chains = sample(
        target,
        sampler,
        x0,
        cfg.num_samples,
        num_warmup=cfg.num_warmup,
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


def run_render(cfg: DictConfig, out_dir: Path) -> dict:
    """Render ``cfg.scene`` by path tracing or PSSMLT; write the HDR and tone-mapped images."""
    r = cfg.render
    if r.method not in RENDER_METHODS:
        raise ValueError(f"render.method must be one of {list(RENDER_METHODS)}; got {r.method!r}")
    if r.dtype not in DTYPES:
        raise ValueError(f"render.dtype must be one of {sorted(DTYPES)}; got {r.dtype!r}")
    scene = instantiate(cfg.scene)
    common = dict(
        max_depth=r.max_depth,
        seed=cfg.seed,
        device=torch.device(cfg.device),
        dtype=DTYPES[r.dtype],
        time_limit_s=r.time_limit_s,
        progress=cfg.progress,
        batch_paths=r.batch_paths,
    )
    if r.method == "pssmlt":
        result = render_pssmlt(
            scene,
            r.width,
            r.height,
            r.spp,
            r.integrand,
            sampler=pssmlt_sampler(cfg),
            num_chains=r.num_chains,
            num_bootstrap=r.num_bootstrap,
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


def pssmlt_sampler(cfg: DictConfig) -> MH:
    """The ``mh`` of ``cfg.sampler`` (default ``mh``) with Kelemen's mixture from
    ``cfg.render`` as its proposal unless the config names one."""
    r = cfg.render
    proposal = pssmlt_proposal(
        num_dims(r.max_depth, r.integrand), r.large_step_prob, r.small_step, r.s1, r.s2, r.sigma
    )
    if cfg.get("sampler") is None:
        return MH(proposal=proposal)
    sampler = instantiate(cfg.sampler)
    if isinstance(sampler, MH) and sampler.proposal is None:
        sampler = dataclasses.replace(sampler, proposal=proposal)
    return sampler


def run_checkpoint(cfg: DictConfig, out_dir: Path) -> dict:
    """Generate from (or inpaint with) the model saved in ``cfg.ckpt_path``."""
    if cfg.task not in TASKS:
        raise ValueError(f"task must be one of {list(TASKS)}; got {cfg.task!r}")
    model = load_checkpoint(cfg.ckpt_path)
    if cfg.get("sampler") is not None:
        model.sampler = instantiate(cfg.sampler)
    datamodule = instantiate(model.run_config["data"])
    data_range = model.run_config["data_info"]["data_range"]
    if cfg.task == "inpaint":
        return inpaint(cfg, model, datamodule, out_dir)

    writer = SampleWriter(out_dir)
    trainer = instantiate(
        cfg.trainer, callbacks=[writer], logger=False, enable_progress_bar=cfg.progress
    )
    samples = predict_samples(trainer, model, cfg.num_samples, cfg.batch_size, cfg.seed, out_dir)
    if samples is None:  # not rank 0
        return {}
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


def inpaint(cfg: DictConfig, model, datamodule, out_dir: Path) -> dict:
    """Complete the masked half of test images by sampling the model's latent posterior: a
    grid whose rows are the input (hidden half grey), then ``num_chains`` completions."""
    if not hasattr(model, "complete"):
        raise ValueError(
            f"task=inpaint needs a latent-variable model (vae, hvae); got {type(model).__name__}"
        )
    if model.sampler is None:
        raise ValueError("task=inpaint needs a registry sampler: sampler=hmc (or mala, mh)")
    device = torch.device(cfg.device)
    model = model.to(device)
    datamodule.setup("test")
    images = next(iter(datamodule.test_dataloader()))[: cfg.inpaint.num_inputs].to(device)
    mask = half_mask(images.shape[1:], which=cfg.inpaint.mask).to(device)
    generator = torch.Generator(device=device).manual_seed(cfg.seed)
    rows = []
    for image in images:
        completions = model.complete(
            image[None],
            mask,
            cfg.num_chains,
            sampler=model.sampler,
            num_samples=cfg.num_samples,
            num_warmup=cfg.num_warmup,
            generator=generator,
            progress=cfg.progress,
        )
        rows.append(torch.cat([image[None], completions]))
    data_range = model.run_config["data_info"]["data_range"]
    grid = to_unit_range(torch.cat(rows), data_range)
    grid[:: cfg.num_chains + 1] = torch.where(
        mask, grid[:: cfg.num_chains + 1], 0.5
    )  # hidden: grey
    write_samples(grid, out_dir, None, name="inpaint", nrow=cfg.num_chains + 1)
    log.info(
        "wrote inpaint.png (%d inputs × %d completions) to %s", len(images), cfg.num_chains, out_dir
    )
    return {"grid": grid, "mask": mask}


@hydra.main(version_base="1.3", config_path="configs", config_name="sample")
def main(cfg: DictConfig) -> None:
    run(cfg, Path(HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    main()
