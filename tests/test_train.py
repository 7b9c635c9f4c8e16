"""``train.py``: every train config composes and instantiates, every experiment trains for a
batch, a resumed run equals an uninterrupted one, SIGTERM leaves a usable checkpoint, and
``train.py`` → ``sample.py`` works end to end."""

from __future__ import annotations

import logging
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import lightning as L
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from hydra.utils import get_class, instantiate
from lightning.pytorch.callbacks import ModelCheckpoint, OnExceptionCheckpoint, WeightAveraging
from omegaconf import OmegaConf

from genmcmc.models import GenerativeModel, load_checkpoint
from genmcmc.models.diffusion_samplers import DDIM, DIFFUSION_SAMPLERS
from genmcmc.optim import PosteriorSampling
from genmcmc.runs import build_model, instantiate_group, trainer_overrides
from genmcmc.samplers import SAMPLERS, build

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
sys.path.insert(0, str(ROOT))
import sample as sample_script  # noqa: E402
import train as train_script  # noqa: E402

# A DDPM with a small MLP on two moons: a few seconds per epoch on one core.
TOY = [
    "model=ddpm_mlp",
    "data=two_moons",
    "data.num_train=512",
    "data.num_val=256",
    "data.batch_size=128",
    "model.net.hidden_dim=32",
    "model.net.num_layers=1",
    "model.schedule.num_timesteps=100",
    "diffusion_sampler=ddim",
    "diffusion_sampler.num_steps=10",
    "num_grid_samples=32",
    "trainer.enable_progress_bar=false",
    "trainer.log_every_n_steps=1",
    "trainer.check_val_every_n_epoch=1",
]


def group(name: str) -> list[str]:
    return sorted(p.stem for p in (CONFIGS / name).glob("*.yaml"))


def compose_train(overrides: list[str], out_dir: Path | None = None):
    out = [f"output_dir={out_dir}"] if out_dir is not None else []
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="train", overrides=overrides + out)


# --------------------------------------------------------------------------- composition
@pytest.mark.parametrize(
    "group_name", ["data", "model", "optimizer", "trainer", "callbacks", "logger", "experiment"]
)
def test_every_group_file_composes(group_name, tmp_path):
    for name in group(group_name):
        cfg = compose_train([f"{group_name}={name}"], tmp_path)
        OmegaConf.resolve(cfg)


def _data_for(model_name: str) -> str:
    return "two_moons" if model_name.endswith("_mlp") else "digits"


@pytest.mark.parametrize("name", group("model"))
def test_model_config_instantiates_and_computes_a_loss(name, tmp_path):
    cfg = compose_train([f"model={name}", f"data={_data_for(name)}"], tmp_path)
    datamodule = instantiate(cfg.data)
    model = build_model(cfg, datamodule)
    assert isinstance(model, GenerativeModel) and model.data_shape == tuple(datamodule.shape)
    datamodule.setup("fit")
    loss = model.loss(next(iter(datamodule.train_dataloader())))["loss"]
    assert loss.ndim == 0 and torch.isfinite(loss)


@pytest.mark.parametrize("name", ["trainer", "callbacks", "logger"])
def test_trainer_callback_and_logger_configs_instantiate(name, tmp_path):
    for choice in group(name):
        cfg = compose_train([f"{name}={choice}"], tmp_path)
        if name == "trainer":
            if choice == "gpu" and not torch.cuda.is_available():
                continue
            instantiate(cfg.trainer, logger=False)
        elif choice == "tensorboard" and not _has_tensorboard():
            with pytest.raises(Exception, match="tensorboard"):
                instantiate_group(cfg[name])
        else:
            assert all(obj is not None for obj in instantiate_group(cfg[name]))


def _has_tensorboard() -> bool:
    import importlib.util

    return any(importlib.util.find_spec(m) for m in ("tensorboard", "tensorboardX"))


def test_slurm_launcher_config_composes(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    cfg = compose_train(["hydra/launcher=slurm"], tmp_path)
    assert cfg is not None


def test_unknown_keys_are_rejected():
    with pytest.raises(ConfigCompositionException):
        compose_train(["model.lrr=1e-3"])
    with pytest.raises(ConfigCompositionException):
        compose_train(["trainer.max_epoch=3"])


# --------------------------------------------------------------------------- checks before fit
class _FitCalled(Exception):
    pass


@pytest.fixture
def no_fit(monkeypatch) -> list[L.Trainer]:
    """``Trainer.fit`` records its trainer and raises ``_FitCalled`` instead of training."""
    trainers = []

    def fit(self, *args, **kwargs):
        trainers.append(self)
        raise _FitCalled

    monkeypatch.setattr(L.Trainer, "fit", fit)
    return trainers


@pytest.mark.parametrize(
    ("model", "sampler"),
    [
        ("vdm_mlp", "sampler=hmc"),
        ("ddpm_mlp", "sampler=mala"),
        ("vae", "diffusion_sampler=ddim"),
        ("hvae", "diffusion_sampler=pc"),
    ],
)
def test_a_sampler_of_the_wrong_group_is_an_error_before_data_or_training(
    model, sampler, tmp_path, no_fit, monkeypatch
):
    """A registry sampler for a diffusion model (or the reverse) fails when the model is built,
    before the data module loads anything, naming the group and options the model takes."""
    cfg = compose_train([f"model={model}", f"data={_data_for(model)}", sampler], tmp_path)
    loaded = []
    monkeypatch.setattr(type(instantiate(cfg.data)), "setup", lambda self, stage: loaded.append(1))
    model_cls = get_class(cfg.model._target_)
    group_name = model_cls.sampler_group
    valid = "|".join(sorted(DIFFUSION_SAMPLERS if group_name == "diffusion_sampler" else SAMPLERS))
    with pytest.raises(
        ValueError,
        match=rf"{model_cls.__name__} takes its sampler from the config "
        rf"group {group_name} \({group_name}={valid}\); got {sampler.split('=')[0]}",
    ):
        train_script.train(cfg)
    assert not no_fit and not loaded


def _sampler_conflicts(pairs: list[tuple[str, str]]) -> dict[tuple[str, str], str]:
    """``experiment=X <group>=Y`` for each (X, Y): the sampler is built, or its config error
    (a ``ValueError`` before any data loads) is returned; any other exception propagates."""
    from genmcmc.runs import model_sampler_config

    conflicts = {}
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        for experiment, option in pairs:
            base = compose("train", [f"experiment={experiment}"])
            g = get_class(base.model._target_).sampler_group
            cfg = compose("train", [f"experiment={experiment}", f"{g}={option}"])
            try:
                node = model_sampler_config(cfg)
            except ValueError as error:
                conflicts[experiment, option] = str(error)
                continue
            instantiate(node)
    return conflicts


def test_an_experiment_takes_another_sampler_or_names_the_conflict():
    """``experiment=X sampler=Y``: an experiment keeps no settings of its own sampler in its
    body (they are presets, ``configs/sampler/annealed_langevin_ncsn.yaml``), so picking another
    sampler builds it; where a key stays (or a preset reads keys another model lacks), the
    error names it before any data loads."""
    conflicts = _sampler_conflicts(
        [
            ("ebm_toy", "mh"),  # the experiment's own documented switch
            ("ncsn_toy", "ula"),
            ("ncsn_digits", "mala"),
            ("sde_digits", "ode"),
            ("recovery_likelihood_toy", "mh"),  # keeps its ULA step, in units of sigma
            ("ebm_toy", "annealed_langevin_ncsn"),  # an NCSN preset on an EBM
        ]
    )
    assert conflicts.keys() == {
        ("recovery_likelihood_toy", "mh"),
        ("ebm_toy", "annealed_langevin_ncsn"),
    }
    assert "takes no step_size" in conflicts["recovery_likelihood_toy", "mh"]
    assert "(~sampler.step_size)" in conflicts["recovery_likelihood_toy", "mh"]
    assert "reads 'model.num_scales'" in conflicts["ebm_toy", "annealed_langevin_ncsn"]


@pytest.mark.slow
def test_every_experiment_takes_every_sampler_of_its_group_or_names_the_conflict():
    """The same over all experiments × all options of their sampler group (~17 s of Hydra
    composition): the only conflicts are the NCSN presets on other models and the one above."""
    pairs = []
    for experiment in group("experiment"):
        g = get_class(compose_train([f"experiment={experiment}"]).model._target_).sampler_group
        pairs += [(experiment, option) for option in group(g)]
    conflicts = _sampler_conflicts(pairs)
    presets = {"annealed_langevin_ncsn", "annealed_langevin_ncsnv2"}
    expected = {("recovery_likelihood_toy", "mh")} | {
        (e, o) for e, o in pairs if o in presets and not e.startswith("ncsn_")
    }
    assert conflicts.keys() == expected


def test_num_grid_samples_zero_skips_the_final_samples(tmp_path, monkeypatch):
    """0 draws nothing at the end (notebooks that sample on their own); a negative count is
    an error before any training."""
    from genmcmc.models.ddpm import DDPM

    drawn = []
    monkeypatch.setattr(DDPM, "sample", lambda self, n, **kw: drawn.append(n))
    cfg = compose_train(TOY + ["trainer.max_epochs=1", "num_grid_samples=0"], tmp_path)
    final = train_script.train(cfg)
    assert drawn == [] and "mmd" not in final and (tmp_path / "metrics.json").is_file()
    assert not (tmp_path / "samples.png").exists()
    with pytest.raises(ValueError, match="num_grid_samples must be an int >= 0; got -1"):
        train_script.train(compose_train(TOY + ["num_grid_samples=-1"], tmp_path / "bad"))


def test_degenerate_samples_get_a_nan_metric_not_an_error(caplog):
    from genmcmc.data import ToyDataModule
    from genmcmc.runs import sample_quality

    with caplog.at_level(logging.WARNING, logger="genmcmc.runs"):
        out = sample_quality(torch.full((200, 2), math.nan), ToyDataModule("two_moons"))
    assert math.isnan(out["mmd"]) and "contains NaN or inf" in caplog.text


def test_setting_an_incompatible_sampler_is_an_error(tmp_path):
    cfg = compose_train(TOY, tmp_path)
    model = build_model(cfg, instantiate(cfg.data))
    valid = ", ".join(sorted(DIFFUSION_SAMPLERS))
    with pytest.raises(TypeError, match=f"Valid sampler configs for DDPM: {valid} ") as err:
        model.sampler = build("hmc")
    assert "DiffusionSampler" in str(err.value)
    assert isinstance(model.sampler, DDIM)


@pytest.mark.parametrize("optimizer", ["sgld", "psgld", "sghmc"])
def test_langevin_optimizers_train_on_unclipped_gradients(optimizer, tmp_path, no_fit, caplog):
    """Lightning would clip the mini-batch gradient before SGLD scales it by num_data."""
    cfg = compose_train(TOY + [f"optimizer={optimizer}"], tmp_path)
    assert cfg.trainer.gradient_clip_val == 1.0  # the trainer configs' default
    with caplog.at_level(logging.WARNING, logger="genmcmc.runs"), pytest.raises(_FitCalled):
        train_script.train(cfg)
    assert no_fit[0].gradient_clip_val is None
    assert "gradient clipping off (trainer.gradient_clip_val=1.0 -> null)" in caplog.text


def test_gradient_clipping_is_off_for_langevin_optimizers_only(tmp_path):
    for trainer in group("trainer"):
        for optimizer in group("optimizer"):
            cfg = compose_train([f"trainer={trainer}", f"optimizer={optimizer}"], tmp_path)
            langevin = "num_data" in cfg.optimizer
            assert trainer_overrides(cfg) == ({"gradient_clip_val": None} if langevin else {})
    cfg = compose_train(["optimizer=sgld", "trainer.gradient_clip_val=null"], tmp_path)
    assert trainer_overrides(cfg) == {}


def test_posterior_sampling_callbacks_have_no_ema(tmp_path):
    callbacks = instantiate_group(
        compose_train(["callbacks=posterior_sampling"], tmp_path).callbacks
    )
    kinds = (PosteriorSampling, ModelCheckpoint, OnExceptionCheckpoint)
    assert all(any(isinstance(c, kind) for c in callbacks) for kind in kinds)
    assert not any(isinstance(c, WeightAveraging) for c in callbacks)
    default = instantiate_group(compose_train([], tmp_path).callbacks)
    assert any(isinstance(c, WeightAveraging) for c in default)  # control: the default has EMA


def test_posterior_sampling_run_keeps_the_chain_weights(tmp_path):
    """SGLD + callbacks=posterior_sampling through train.py: the final weights are the chain's
    last state (its last snapshot), not an exponential average of the chain."""
    overrides = [
        "optimizer=sgld",
        "model.lr=1e-6",
        "callbacks=posterior_sampling",
        "callbacks.posterior_sampling.burn_in_steps=0",
        "callbacks.posterior_sampling.thin=1",
        "callbacks.posterior_sampling.max_samples=2",
        "trainer.max_epochs=1",
        "validate_at_end=false",
    ]
    train_script.train(compose_train(TOY + overrides, tmp_path))
    ckpt = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=False)
    (state,) = [v for k, v in ckpt["callbacks"].items() if "PosteriorSampling" in k]
    last = state["samples"][-1]
    assert state["steps"][-1] == ckpt["global_step"] == 4 and "current_model_state" not in ckpt
    for key, value in ckpt["state_dict"].items():
        torch.testing.assert_close(value, last[key], rtol=0, atol=0, msg=key)


# --------------------------------------------------------------------------- training
@pytest.mark.parametrize("experiment", group("experiment"))
def test_every_experiment_runs_fast_dev_run(experiment, tmp_path):
    cfg = compose_train(
        [
            f"experiment={experiment}",
            "trainer.fast_dev_run=1",
            "num_grid_samples=4",
            "trainer.enable_progress_bar=false",
            "logger=none",
        ]
        + _few_diffusion_steps(experiment),
        tmp_path,
    )
    metrics = train_script.train(cfg)
    assert (tmp_path / "samples.png").is_file() and (tmp_path / "metrics.json").is_file()
    assert all(v == v for v in metrics.values())  # no NaN


def _few_diffusion_steps(experiment: str) -> list[str]:
    """A diffusion experiment's final grid in 4 steps of its own sampler, or of DDIM where the
    sampler has no step count (ancestral); the samplers have their own tests."""
    cfg = compose_train([f"experiment={experiment}"])
    if get_class(cfg.model._target_).sampler_group != "diffusion_sampler":
        return []
    if cfg.diffusion_sampler is not None and "num_steps" in cfg.diffusion_sampler:
        return ["diffusion_sampler.num_steps=4"]
    return ["diffusion_sampler=ddim", "diffusion_sampler.num_steps=4"]


def _state(path: Path) -> dict:
    ckpt = torch.load(path, weights_only=False)
    return {
        **ckpt["state_dict"],
        **{f"current.{k}": v for k, v in ckpt.get("current_model_state", {}).items()},
    }


def test_resumed_run_equals_uninterrupted_run(tmp_path):
    """Validation every second epoch, so both runs end between validations: ``last.ckpt``
    must still be the end of the fit, with the EMA and the current weights."""
    every2 = TOY + ["trainer.check_val_every_n_epoch=2"]
    full, first, resumed = tmp_path / "full", tmp_path / "first", tmp_path / "resumed"
    train_script.train(compose_train(every2 + ["trainer.max_epochs=3"], full))
    train_script.train(compose_train(every2 + ["trainer.max_epochs=1"], first))
    last = first / "checkpoints" / "last.ckpt"
    train_script.train(
        compose_train(every2 + ["trainer.max_epochs=3", f"ckpt_path={last}"], resumed)
    )
    a, b = _state(full / "checkpoints" / "last.ckpt"), _state(resumed / "checkpoints" / "last.ckpt")
    assert a.keys() == b.keys() and any(k.startswith("current.") for k in a)  # EMA + weights
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)
    # negative control: a different seed gives different weights
    other = tmp_path / "other"
    train_script.train(compose_train(every2 + ["trainer.max_epochs=3", "seed=1"], other))
    c = _state(other / "checkpoints" / "last.ckpt")
    assert any(not torch.equal(a[k], c[k]) for k in a)


@pytest.mark.parametrize(
    "stop, steps",
    [(["trainer.max_epochs=3"], 12), (["trainer.max_epochs=null", "trainer.max_steps=6"], 6)],
    ids=["max_epochs", "max_steps_mid_epoch"],
)
def test_last_checkpoint_is_the_end_of_fit(stop, steps, tmp_path):
    """512 points in batches of 128: 4 steps an epoch, validation after epoch 2 only."""
    cfg = compose_train(TOY + ["trainer.check_val_every_n_epoch=2", *stop], tmp_path)
    train_script.train(cfg)
    ckpt = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == steps
    average, current = ckpt["state_dict"], ckpt["current_model_state"]  # saved before EMA's
    assert any(not torch.equal(average[k], current[k]) for k in average)  # on_train_end


def test_non_finite_loss_stops_with_a_clear_error(tmp_path):
    cfg = compose_train(
        TOY + ["trainer.max_epochs=1", "model.lr=1e30", "trainer.gradient_clip_val=null"], tmp_path
    )
    with pytest.raises(FloatingPointError, match="non-finite training loss"):
        train_script.train(cfg)


def test_sigterm_leaves_a_usable_checkpoint(tmp_path):
    """SIGTERM mid-training: Lightning stops after the batch, OnExceptionCheckpoint writes
    interrupted.ckpt (atomically); the checkpoint loads and resumes."""
    cmd = [sys.executable, "train.py", *TOY, "trainer.max_epochs=1000", f"hydra.run.dir={tmp_path}"]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    metrics_csv = tmp_path / "csv" / "version_0" / "metrics.csv"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:  # wait until training has started
        if metrics_csv.is_file() and (tmp_path / "checkpoints" / "last.ckpt").is_file():
            break
        time.sleep(0.5)
    assert proc.poll() is None, proc.stdout.read()[-3000:]
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, out[-3000:]
    interrupted = tmp_path / "checkpoints" / "interrupted.ckpt"
    assert interrupted.is_file(), out[-3000:]
    model = load_checkpoint(interrupted)
    assert model.sample(4, generator=torch.Generator().manual_seed(0)).shape == (4, 2)
    resumed = tmp_path / "resumed"
    train_script.train(
        compose_train(
            TOY + [f"ckpt_path={interrupted}", f"trainer.max_epochs={_epoch(interrupted) + 2}"],
            resumed,
        )
    )
    assert (resumed / "checkpoints" / "last.ckpt").is_file()


def _epoch(path: Path) -> int:
    return int(torch.load(path, weights_only=False)["epoch"])


def run_script(script: str, *overrides: str) -> subprocess.CompletedProcess:
    """``python <script> <overrides>`` from the repository root; asserts exit status 0."""
    run = subprocess.run(
        [sys.executable, script, *overrides],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    return run


@pytest.fixture(scope="module")
def toy_checkpoint(tmp_path_factory) -> Path:
    """``last.ckpt`` of one epoch of the toy DDPM."""
    out = tmp_path_factory.mktemp("toy_run")
    train_script.train(compose_train(TOY + ["trainer.max_epochs=1"], out))
    return out / "checkpoints" / "last.ckpt"


def test_sample_cli_on_a_trained_checkpoint(toy_checkpoint, tmp_path):
    """The documented command line ``python sample.py ckpt_path=...`` on the checkpoint a
    training run wrote (``python train.py`` itself runs in the SIGTERM test)."""
    out = tmp_path / "sample"
    run = run_script(
        "sample.py",
        f"ckpt_path={toy_checkpoint}",
        "num_samples=50",
        "batch_size=20",
        "progress=false",
        "diffusion_sampler=ancestral",  # not the training sampler (ddim)
        f"hydra.run.dir={out}",
    )
    assert torch.load(out / "samples.pt").shape == (50, 2)
    assert "with Ancestral" in run.stderr + run.stdout
    assert {"samples.png", "metrics.json"} <= {p.name for p in out.iterdir()}


def test_sample_from_checkpoint_is_reproducible_and_batch_size_free(tmp_path):
    train_script.train(compose_train(TOY + ["trainer.max_epochs=1"], tmp_path / "train"))
    ckpt = tmp_path / "train" / "checkpoints" / "last.ckpt"

    def draw(batch_size, out):
        cfg = _compose_sample(
            [
                f"ckpt_path={ckpt}",
                "num_samples=30",
                f"batch_size={batch_size}",
                "progress=false",
                f"output_dir={out}",
            ]
        )
        return sample_script.run(cfg, out)["samples"]

    a, b = draw(30, tmp_path / "a"), draw(30, tmp_path / "b")
    assert torch.equal(a, b)
    assert draw(7, tmp_path / "c").shape == a.shape


def test_loading_a_checkpoint_leaves_the_global_rng_alone(toy_checkpoint):
    """Only a resumed fit restores the RNG state a checkpoint carries: loading a model (to
    sample) draws from torch's global RNG exactly what building the model draws."""
    ckpt = torch.load(toy_checkpoint, weights_only=False)
    config = ckpt["genmcmc"]
    model_cls = get_class(config["model"]["_target_"])
    kwargs = {**instantiate(config["model"], _partial_=True).keywords, **config["data_info"]}
    torch.manual_seed(123)
    model_cls(**kwargs)  # weight initialisation draws from the global RNG
    after_building = torch.get_rng_state()
    assert not torch.equal(after_building, ckpt["rng_state"]["torch"])
    torch.manual_seed(123)
    model = model_cls.load_from_checkpoint(toy_checkpoint, **kwargs)
    assert torch.equal(torch.get_rng_state(), after_building)
    before = torch.get_rng_state()
    model.on_load_checkpoint(ckpt)
    assert torch.equal(torch.get_rng_state(), before)


def test_sample_py_rejects_an_incompatible_sampler(toy_checkpoint, tmp_path):
    cfg = _compose_sample(
        [f"ckpt_path={toy_checkpoint}", "sampler=hmc", "progress=false", f"output_dir={tmp_path}"]
    )
    with pytest.raises(
        ValueError, match="DDPM takes its sampler from the config group diffusion_sampler"
    ):
        sample_script.run(cfg, tmp_path)


def _compose_sample(overrides):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="sample", overrides=overrides)


def test_load_checkpoint_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.ckpt"):
        load_checkpoint(tmp_path / "nope.ckpt")
    torch.save({"state_dict": {}}, tmp_path / "plain.ckpt")
    with pytest.raises(ValueError, match="train.py"):
        load_checkpoint(tmp_path / "plain.ckpt")
