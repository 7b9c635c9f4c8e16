"""What ``train.py`` and ``sample.py`` share: building a model from a run config, the trainer
options an optimizer needs, drawing samples through ``trainer.predict``, writing a run's
samples, image grid and metrics, the atomic checkpoint plugin of the trainer configs and the
checkpoint callback whose ``last.ckpt`` is the end of ``fit``; and :func:`train`, what
``python train.py`` runs on its composed config (also for notebooks and benchmarks)."""

from __future__ import annotations

import inspect
import json
import logging
import math
import warnings
from pathlib import Path
from typing import Any

import lightning as L
import torch
from hydra.utils import get_class, instantiate
from lightning.pytorch.callbacks import BasePredictionWriter
from lightning.pytorch.callbacks import ModelCheckpoint as LightningModelCheckpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import InterpolationKeyError
from torch import Tensor
from torchvision.utils import save_image

from genmcmc import metrics
from genmcmc.data import DigitsDataModule
from genmcmc.io import atomic_save, atomic_write
from genmcmc.models.base import SAMPLER_GROUPS, GenerativeModel, SampleRequests, sampler_names
from genmcmc.optim.base import LangevinOptimizer
from genmcmc.validation import check_count
from genmcmc.viz import plot_samples

log = logging.getLogger(__name__)

__all__ = [
    "AtomicCheckpointIO",
    "ModelCheckpoint",
    "SampleWriter",
    "build_model",
    "data_info",
    "instantiate_group",
    "model_sampler_config",
    "predict_samples",
    "sample_quality",
    "to_unit_range",
    "train",
    "trainer_overrides",
    "write_json",
    "write_samples",
]


def data_info(datamodule) -> dict[str, Any]:
    """What a model needs to know of its data: event shape, grey levels, value range."""
    data_range = datamodule.data_range
    return {
        "data_shape": list(datamodule.shape),
        "num_levels": datamodule.num_levels,
        "data_range": None if data_range is None else [float(v) for v in data_range],
    }


def build_model(cfg: DictConfig, datamodule) -> GenerativeModel:
    """``instantiate(cfg.model, sampler=..., optimizer=..., **data_info)``, the sampler from
    the config group the model draws from (:func:`model_sampler_config`); an SGLD-family
    optimizer gets ``num_data`` (the training-set size) filled in. The model keeps the
    resolved config, which its checkpoints carry (see ``load_checkpoint``)."""
    sampler_cfg = model_sampler_config(cfg)
    sampler = instantiate(sampler_cfg) if sampler_cfg is not None else None
    optimizer = None
    if cfg.get("optimizer") is not None:
        extra = {}
        if "num_data" in cfg.optimizer:
            datamodule.prepare_data()
            datamodule.setup("fit")
            extra["num_data"] = datamodule.num_train
        optimizer = instantiate(cfg.optimizer, **extra)
    info = data_info(datamodule)
    # objects go in through a partial: Hydra would try to turn a dataclass sampler into config
    model = instantiate(cfg.model, _partial_=True)(sampler=sampler, optimizer=optimizer, **info)
    model.run_config = {
        "model": OmegaConf.to_container(cfg.model, resolve=True),
        "sampler": OmegaConf.to_container(sampler_cfg, resolve=True) if sampler else None,
        "data": OmegaConf.to_container(cfg.data, resolve=True),
        "data_info": info,
    }
    return model


def model_sampler_config(cfg: DictConfig, model_class: type | None = None) -> DictConfig | None:
    """The sampler config of ``cfg`` for the model: ``cfg.sampler`` (the MCMC registry) or
    ``cfg.diffusion_sampler``, whichever group ``model_class.sampler_group`` names (default:
    the class of ``cfg.model``); ``None`` when that group is unset. A sampler set in the other
    group, or keys the chosen sampler does not take (an experiment's settings for its own
    sampler, kept when ``sampler=`` picks another), are a ``ValueError`` here, before any data
    is loaded or training starts."""
    model_class = model_class or get_class(cfg.model._target_)
    wanted = model_class.sampler_group
    for group in SAMPLER_GROUPS:
        if group != wanted and cfg.get(group) is not None:
            choice = _choice(cfg, group)
            raise ValueError(
                f"{model_class.__name__} takes its sampler from the config group {wanted} "
                f"({wanted}={'|'.join(sampler_names(model_class.sampler_types))}); got "
                f"{group}={choice}. Drop {group}=..., or pick a model that draws from {group}"
            )
    node = cfg.get(wanted)
    if node is not None:
        _check_sampler_node(node, wanted, _choice(cfg, wanted), model_class)
    return node


def _check_sampler_node(node: DictConfig, group: str, choice: str, model_class: type) -> None:
    """The node resolves (a preset may read the model's keys) and every key is a parameter of
    its ``_target_`` (unless that takes ``**kwargs``)."""
    try:
        OmegaConf.to_container(node, resolve=True)
    except InterpolationKeyError as error:
        missing = (
            error.msg.splitlines()[0].removeprefix("Interpolation key ").removesuffix(" not found")
        )
        raise ValueError(
            f"{group}={choice} reads {missing} (for {group}.{error.key}), which this config "
            f"(model {model_class.__name__}) does not have: that {group} config is for another "
            f"model, or set {group}.{error.key} on the command line"
        ) from error
    target = node.get("_target_")
    if target is None:
        return
    params = inspect.signature(get_class(target)).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    unknown = [k for k in node if not str(k).startswith("_") and k not in params]
    if unknown:
        valid = [k for k in params if k != "self"]
        removal = " ".join(f"~{group}.{k}" for k in unknown)
        raise ValueError(
            f"{group}={choice}{'' if choice == target else f' ({target})'} takes no "
            f"{', '.join(unknown)}: settings for another "
            f"sampler (an experiment's for its own, kept when {group}= picks another). It takes "
            f"{', '.join(valid)}. Remove them ({removal}) or keep the experiment's {group}"
        )


def _choice(cfg: DictConfig, group: str) -> str:
    """The option name chosen for ``group`` (``hmc``), else its ``_target_``."""
    try:
        from hydra.core.hydra_config import HydraConfig

        return HydraConfig.get().runtime.choices[group]
    except (ValueError, KeyError):
        return str(cfg[group].get("_target_", cfg[group]))


def trainer_overrides(cfg: DictConfig) -> dict[str, Any]:
    """Trainer options that ``cfg.optimizer`` needs, to pass on when instantiating
    ``cfg.trainer``: an SGLD-family optimizer (:class:`~genmcmc.optim.base.LangevinOptimizer`)
    gets ``gradient_clip_val=None`` (logged), since Lightning clips the mini-batch gradient
    before the optimizer scales it by ``num_data``, which would change the distribution
    sampled."""
    clip = cfg.trainer.get("gradient_clip_val")
    if cfg.get("optimizer") is None or not clip:
        return {}
    optimizer = get_class(cfg.optimizer._target_)
    if not issubclass(optimizer, LangevinOptimizer):
        return {}
    log.warning(
        "gradient clipping off (trainer.gradient_clip_val=%s -> null): %s samples with the "
        "unclipped gradient, and clipping would change the distribution it samples",
        clip,
        optimizer.__name__,
    )
    return {"gradient_clip_val": None}


def instantiate_group(cfg: DictConfig | None) -> list:
    """Instantiate every entry with a ``_target_`` of a config group such as ``callbacks``."""
    if not cfg:
        return []
    return [instantiate(c) for c in cfg.values() if isinstance(c, DictConfig) and "_target_" in c]


class SampleWriter(BasePredictionWriter):
    """Collects ``trainer.predict`` outputs of :class:`SampleRequests` from every process and
    concatenates them in request order on rank 0 (``self.samples``)."""

    def __init__(self, out_dir: str | Path):
        super().__init__(write_interval="epoch")
        self.out_dir, self.samples = Path(out_dir), None

    def write_on_epoch_end(self, trainer, pl_module, predictions, batch_indices) -> None:
        indices = [i for batch in batch_indices for i in batch]
        shard = {"indices": indices, "samples": [p.cpu() for p in predictions]}
        if trainer.world_size == 1:
            self.samples = _merge([shard])
            return
        path = self.out_dir / f".samples_rank{trainer.global_rank}.pt"
        atomic_save(shard, path)
        trainer.strategy.barrier("genmcmc_sample_writer")
        if trainer.is_global_zero:
            paths = [self.out_dir / f".samples_rank{r}.pt" for r in range(trainer.world_size)]
            self.samples = _merge([torch.load(p, weights_only=False) for p in paths])
            for p in paths:
                p.unlink()


def _merge(shards: list[dict]) -> Tensor:
    pairs = sorted(
        (i, s) for shard in shards for i, s in zip(shard["indices"], shard["samples"], strict=True)
    )
    return torch.cat([s for _, s in pairs])


def predict_samples(
    trainer,
    model: GenerativeModel,
    num_samples: int,
    batch_size: int,
    seed: int,
    out_dir: str | Path,
) -> Tensor | None:
    """``num_samples`` draws through ``trainer.predict`` (spread over the trainer's devices);
    the samples on rank 0, ``None`` on the other ranks. ``trainer`` must carry a
    :class:`SampleWriter` among its callbacks."""
    writers = [c for c in trainer.callbacks if isinstance(c, SampleWriter)]
    if not writers:
        raise ValueError("predict_samples needs a trainer with a SampleWriter callback")
    trainer.predict(
        model, SampleRequests(num_samples, batch_size, seed).loader(), return_predictions=False
    )
    return writers[0].samples


def to_unit_range(x: Tensor, data_range) -> Tensor:
    """Map model-space images to [0, 1] (clamped) for grids and the Fréchet distance."""
    low, high = data_range if data_range is not None else (0.0, 1.0)
    return ((x - low) / (high - low)).clamp(0.0, 1.0)


def sample_quality(samples: Tensor, datamodule, seed: int = 0) -> dict[str, float]:
    """The sample metric the data allows: MMD against fresh data for 2-D toys, the digits
    Fréchet distance for digits; nothing for other image sets. Samples MMD cannot score
    (non-finite, or collapsed to a point) get NaN and a logged warning, not an error after a
    finished fit."""
    samples = samples.detach().cpu().float()
    if isinstance(datamodule, DigitsDataModule):
        unit = to_unit_range(samples, datamodule.data_range)
        return {"frechet_distance": float(metrics.digits_frechet_distance(unit))}
    if datamodule.num_levels is None and hasattr(datamodule, "sample"):
        fresh = datamodule.sample(len(samples), torch.Generator().manual_seed(seed))
        try:
            return {"mmd": float(metrics.mmd(samples, fresh.float()))}
        except ValueError as err:
            log.warning("sample metric mmd = nan: %s", err)
            return {"mmd": math.nan}
    return {}


def write_samples(
    samples: Tensor,
    out_dir: str | Path,
    data_range=None,
    name: str = "samples",
    title: str = "",
    nrow: int | None = None,
) -> list[Path]:
    """``<name>.pt`` and, for images ``[N, C, H, W]``, a grid ``<name>.png`` (``nrow`` per
    row, default ≈ √N; small images are enlarged to ≥ 32 pixels, nearest neighbour); for
    other data a scatter plot of the first two coordinates."""
    out_dir = Path(out_dir)
    samples = samples.detach().cpu()
    paths = [atomic_save(samples, out_dir / f"{name}.pt")]
    png = out_dir / f"{name}.png"
    if samples.ndim == 4:
        nrow = nrow or max(1, round(math.sqrt(len(samples))))
        grid = to_unit_range(samples.float(), data_range)
        scale = max(1, -(-32 // min(grid.shape[-2:])))
        grid = torch.nn.functional.interpolate(grid, scale_factor=scale, mode="nearest")
        paths.append(
            atomic_write(
                png,
                lambda tmp: save_image(
                    grid, tmp, nrow=nrow, format="png", padding=2, pad_value=1.0
                ),
            )
        )
    else:
        paths.append(plot_samples(samples.reshape(len(samples), -1), png, title=title))
    return paths


def write_json(obj: dict, path: str | Path) -> Path:
    """``obj`` as indented JSON, atomically."""
    text = json.dumps(obj, indent=2, sort_keys=True) + "\n"
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoint I/O that writes local checkpoints through :func:`atomic_save`, so a
    kill during ``save_checkpoint`` leaves the previous ``last.ckpt`` intact (Lightning's own
    writer overwrites the file in place). Remote (``scheme://``) paths use Lightning's."""

    def save_checkpoint(self, checkpoint: dict, path, storage_options=None) -> None:
        if storage_options is not None or "://" in str(path):
            return super().save_checkpoint(checkpoint, path, storage_options)
        atomic_save(checkpoint, path)


class ModelCheckpoint(LightningModelCheckpoint):
    """Lightning's ``ModelCheckpoint`` whose ``last.ckpt`` always holds the end of ``fit``.

    Lightning writes ``last.ckpt`` only when it saves a monitored checkpoint, i.e. after a
    validation run: a fit that ends between two (``max_steps``, or ``max_epochs`` not a multiple
    of ``check_val_every_n_epoch``) would leave a ``last.ckpt`` of an earlier step, from which a
    resume repeats steps and ``sample.py`` draws from older weights. This one also writes it at
    the train epoch end after which ``fit`` stops, if it is older: still inside the epoch, so a
    weight-averaging callback (EMA) stores both the average (``state_dict``) and the current
    weights, and a resume is exact; after ``on_train_end`` the current weights would be gone."""

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        super().on_train_epoch_end(trainer, pl_module)
        if (
            self.save_last
            and not self._should_skip_saving_checkpoint(trainer)
            and self._last_global_step_saved != trainer.global_step
            and _fit_stops_after_this_epoch(trainer)
        ):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))


def _fit_stops_after_this_epoch(trainer) -> bool:
    """Whether ``trainer.fit`` ends after the epoch whose ``on_train_epoch_end`` runs now: the
    conditions of Lightning's ``_FitLoop.done`` (which logs as it checks), read without side
    effects; ``should_stop`` is taken as final even before ``min_epochs``/``min_steps``, so at
    worst one ``last.ckpt`` too many is written."""
    loop = trainer.fit_loop
    max_steps, max_epochs = trainer.max_steps, trainer.max_epochs
    return (
        (max_steps != -1 and trainer.global_step >= max_steps)
        or (
            max_epochs is not None
            and max_epochs != -1
            and loop.epoch_progress.current.processed >= max_epochs
        )
        or trainer.should_stop
    )


def train(cfg: DictConfig) -> dict[str, float]:
    """Fit ``cfg.model`` on ``cfg.data`` (a config composed from ``configs/train.yaml``) into
    ``cfg.output_dir``: checkpoints, logs, ``num_grid_samples`` samples (none for 0) and
    ``metrics.json``, whose final metrics it returns. The model is then
    ``load_checkpoint(output_dir/checkpoints/last.ckpt)``."""
    num_grid_samples = check_count("num_grid_samples", cfg.num_grid_samples, minimum=0)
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
    with warnings.catch_warnings():
        # With OnExceptionCheckpoint, Lightning turns fit(ckpt_path=None) into ckpt_path="last"
        # (resume from the run folder's own last checkpoint, as after a SLURM requeue) and warns
        # about it even when the folder is new; docs/training.md explains the behaviour.
        warnings.filterwarnings("ignore", r".*\(ckpt_path=None\)` was called without a model")
        warnings.filterwarnings("ignore", r".*there is no last checkpoint available")
        trainer.fit(model, datamodule=datamodule, ckpt_path=cfg.ckpt_path)

    final = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
    if cfg.validate_at_end:
        for results in trainer.validate(model, datamodule=datamodule, verbose=False):
            final.update({k: float(v) for k, v in results.items()})
    if trainer.is_global_zero:
        if num_grid_samples:
            generator = torch.Generator(device=model.device).manual_seed(cfg.seed)
            samples = model.sample(num_grid_samples, generator=generator)
            data_range = model.run_config["data_info"]["data_range"]
            write_samples(samples, out_dir, data_range, title=f"{type(model).__name__} samples")
            final.update(sample_quality(samples, datamodule, seed=cfg.seed))
        write_json(final, out_dir / "metrics.json")
        log.info("metrics: %s", final)
        log.info("wrote checkpoints/, samples.png, samples.pt, metrics.json to %s", out_dir)
    return final
