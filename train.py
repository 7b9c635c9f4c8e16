"""Train a generative model: data, model (with its sampler and optimizer), callbacks, logger
and trainer from Hydra configs, then ``trainer.fit``.

    python train.py                                     # DDPM on the 8×8 digits (≈ 4 min CPU)
    python train.py experiment=vae_digits trainer.max_epochs=50 model.lr=2e-4
    python train.py ckpt_path=outputs/train/.../checkpoints/last.ckpt   # resume exactly

Writes, in Hydra's run folder: ``checkpoints/`` (``last.ckpt``, the best on ``val/loss``,
``interrupted.ckpt`` after a crash, Ctrl-C or SIGTERM), ``csv/`` (logged metrics), and at the
end ``samples.pt`` + ``samples.png`` (an image grid, or a scatter plot for 2-D data) and
``metrics.json`` (final validation metrics and the sample metric: digits Fréchet distance or
2-D MMD).
"""

from __future__ import annotations

import logging
import signal
import sys
import warnings
from pathlib import Path

import hydra
import lightning as L
import torch
from hydra.utils import instantiate
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig

from genmcmc.runs import (
    build_model,
    instantiate_group,
    sample_quality,
    trainer_overrides,
    write_json,
    write_samples,
)

log = logging.getLogger("genmcmc.train")
# With OnExceptionCheckpoint, Lightning turns fit(ckpt_path=None) into ckpt_path="last" (resume
# from the run folder's own last checkpoint, as after a SLURM requeue) and warns about it even
# when the folder is new; docs/training.md explains the behaviour.
warnings.filterwarnings("ignore", message=r".*\(ckpt_path=None\)` was called without a model")
warnings.filterwarnings("ignore", message=r".*there is no last checkpoint available")


def train(cfg: DictConfig) -> dict[str, float]:
    """Fit ``cfg.model`` on ``cfg.data``; returns the final metrics (also in metrics.json)."""
    L.seed_everything(cfg.seed, workers=True)
    out_dir = Path(cfg.output_dir)
    datamodule = instantiate(cfg.data)
    model = build_model(cfg, datamodule)
    trainer: L.Trainer = instantiate(
        cfg.trainer,
        callbacks=instantiate_group(cfg.get("callbacks")),
        logger=instantiate_group(cfg.get("logger")) or False,
        **trainer_overrides(cfg),
    )
    trainer.fit(model, datamodule=datamodule, ckpt_path=cfg.ckpt_path)

    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
    if cfg.validate_at_end:
        for results in trainer.validate(model, datamodule=datamodule, verbose=False):
            metrics.update({k: float(v) for k, v in results.items()})
    if trainer.is_global_zero:
        generator = torch.Generator(device=model.device).manual_seed(cfg.seed)
        samples = model.sample(cfg.num_grid_samples, generator=generator)
        data_range = model.run_config["data_info"]["data_range"]
        write_samples(samples, out_dir, data_range, title=f"{type(model).__name__} samples")
        metrics.update(sample_quality(samples, datamodule, seed=cfg.seed))
        write_json(metrics, out_dir / "metrics.json")
        log.info("metrics: %s", metrics)
        log.info("wrote checkpoints/, samples.png, samples.pt, metrics.json to %s", out_dir)
    return metrics


@hydra.main(version_base="1.3", config_path="configs", config_name="train")
def main(cfg: DictConfig) -> None:
    try:
        train(cfg)
    except SIGTERMException:  # Lightning stopped after the batch; on_exception checkpointed
        log.warning(
            "stopped by SIGTERM; resume with ckpt_path=%s",
            Path(cfg.output_dir) / "checkpoints" / "interrupted.ckpt",
        )
        sys.exit(128 + signal.SIGTERM)


if __name__ == "__main__":
    main()
