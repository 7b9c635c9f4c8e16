"""Train a generative model: data, model (with its sampler and optimizer), callbacks, logger
and trainer from Hydra configs, then ``trainer.fit`` (``genmcmc.runs.train``, which notebooks
and benchmarks call on configs they compose).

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
from pathlib import Path

import hydra
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig

from genmcmc.runs import train

log = logging.getLogger("genmcmc.train")
__all__ = ["train"]  # genmcmc.runs.train, the function behind this CLI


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
