# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Generative models: every family of the package, side by side
#
# The course's generative-AI part: latent-variable models (VAE, hierarchical VAE), diffusion
# models (DDPM with DDIM sampling, VDM), energy-based models trained by contrastive divergence,
# noise-conditional score networks (NCSN) sampled by annealed Langevin dynamics, and the score
# SDE sampled by its probability-flow ODE. Every model is trained through the package's own
# Hydra configs (`configs/experiment/*.yaml`, `configs/model/*.yaml`) with
# `genmcmc.runs.train`, reloaded with `genmcmc.models.load_checkpoint` and sampled with
# `model.sample`, exactly as `python train.py experiment=...` and `python sample.py` do.
#
# 1. **A 2-D toy** (eight Gaussians): the seven families for the same number of training
#    steps; one scatter grid; MMD against fresh data next to its data-vs-data floor; exact
#    NLL of the EBM (grid quadrature) next to the likelihood bounds the others report.
# 2. **The 8×8 digits** (scikit-learn's, built in): six families at one equal, short budget;
#    sample grids; the digits Fréchet distance next to its data floor, and bits/dim.
# 3. Which sampler of the package each family draws with.
#
# `make notebooks` regenerates and executes every notebook (this one trains 13 models: a few
# minutes on 2 cores); `python notebooks/05_generative.py` runs it as a plain script;
# `GENMCMC_QUICK=1` gives the smoke run of the slow test tier (a few steps per model, few
# samples: the numbers then mean nothing).

# %%
import logging
import math
import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from torchvision.utils import make_grid

from genmcmc.data import load_digits
from genmcmc.metrics import (
    BANDWIDTH_SCALES,
    digits_frechet_distance,
    exact_2d,
    median_distance,
    mmd,
)
from genmcmc.models import load_checkpoint
from genmcmc.runs import to_unit_range, train

QUICK = os.environ.get("GENMCMC_QUICK") == "1"  # smoke run (slow test tier): tiny sizes
FIGURES = Path(os.environ.get("GENMCMC_FIGURES", "figures"))  # make notebooks: docs/img
FIGURES.mkdir(parents=True, exist_ok=True)
plt.rcParams["figure.dpi"] = 80  # inline figures too: keeps the executed notebook small
# One thread: next to other busy processes, 2 spin-waiting OpenMP threads make a training
# step 10-15x slower on a shared 2-core machine (docs/training.md, "Shared machines").
torch.set_num_threads(1)
# Lightning's per-run banner ("GPU available", "Seed set") and a deprecation inside Lightning
logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
logging.getLogger("lightning.fabric").setLevel(logging.WARNING)
warnings.filterwarnings("ignore", r".*isinstance\(treespec, LeafSpec\)")
ROOT = next(p for p in (Path.cwd(), Path.cwd().parent) if (p / "configs" / "train.yaml").is_file())
CONFIGS = ROOT / "configs"  # the notebook runs in notebooks/, the script from the repository root
BEGAN = time.perf_counter()
print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), quick={QUICK}")


EMA_DECAY = 0.98  # weight EMA of short runs: a horizon of about 50 steps


def compose_run(overrides: list[str], steps: int):
    """The run config of ``python train.py <overrides>``, cut to ``steps`` optimizer steps:
    no validation during the fit (one at its end), no logger, and the config's weight EMA (if
    it has one) with decay ``EMA_DECAY``."""
    out_dir = tempfile.mkdtemp(prefix="nb05_")
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(
            "train",
            [
                *overrides,
                f"trainer.max_steps={steps}",
                "trainer.max_epochs=-1",
                "trainer.check_val_every_n_epoch=100000",
                "trainer.enable_progress_bar=false",
                "logger=none",
                "num_grid_samples=0",  # no end-of-fit draw in train(): we sample below
                f"output_dir={out_dir}",
            ],
        )
    if cfg.callbacks.get("ema") is not None:
        cfg.callbacks.ema.decay = EMA_DECAY
    return cfg


def fit(overrides: list[str], steps: int) -> dict:
    """Train one config with ``genmcmc.runs.train``; its final metrics, the reloaded model
    (weights at the end of the fit) and the wall time of the whole ``train`` call. The run
    folder goes once the model is in memory."""
    cfg = compose_run(overrides, steps)
    began = time.perf_counter()
    metrics = train(cfg)
    seconds = time.perf_counter() - began
    model = load_checkpoint(Path(cfg.output_dir) / "checkpoints" / "last.ckpt")
    shutil.rmtree(cfg.output_dir)
    return {"cfg": cfg, "metrics": metrics, "model": model, "train_s": seconds, "steps": steps}


def draw(model, num: int, seed: int = 0) -> tuple[torch.Tensor, float]:
    """``num`` samples with the model's own sampler, and their wall time."""
    began = time.perf_counter()
    x = model.sample(num, generator=torch.Generator().manual_seed(seed))
    return x.detach().float(), time.perf_counter() - began


# %% [markdown]
# ## 1. Seven families on a 2-D toy
#
# The data: `eight_gaussians`, an equal mixture of eight Gaussians (sd $0.5/\sqrt2$) on a
# circle of radius $2\sqrt2$; 10 000 training points. What each model learns and how it draws:
#
# | family | trained on | draws by |
# | --- | --- | --- |
# | VAE ([Kingma & Welling 2014](https://arxiv.org/abs/1312.6114)) | ELBO $\mathbb E_{q(z\mid x)}\log p(x\mid z) - \mathrm{KL}(q(z\mid x)\,\Vert\, \mathcal N(0, I))$ | $z \sim \mathcal N(0, I)$, decoder mean |
# | HVAE ([Luo 2022](https://arxiv.org/abs/2208.11970)) | the ELBO of a Markov chain $x \to z_1 \to z_2$ | $z_2 \to z_1 \to x$ |
# | DDPM ([Ho et al. 2020](https://arxiv.org/abs/2006.11239)) | $\Vert\varepsilon - \varepsilon_\theta(\sqrt{\bar\alpha_t}x + \sqrt{1-\bar\alpha_t}\,\varepsilon, t)\Vert^2$ | DDIM, 50 deterministic steps ([Song et al. 2021](https://arxiv.org/abs/2010.02502)) |
# | VDM ([Kingma et al. 2021](https://arxiv.org/abs/2107.00630)) | the continuous-time variational bound in the log-SNR $\gamma(t)$ | ancestral, 100 steps (see below) |
# | EBM ([Du & Mordatch 2019](https://arxiv.org/abs/1903.08689)) | $\mathbb E_{\rm data}E_\theta - \mathbb E_{x^-}E_\theta + \alpha\,\mathbb E[E_\theta^2]$, $x^-$: 20 ULA steps from a replay buffer | 500 ULA steps from noise |
# | NCSN ([Song & Ermon 2019](https://arxiv.org/abs/1907.05600)) | $\mathbb E\,\Vert\sigma s_\theta(x + \sigma z, \sigma) + z\Vert^2$ over 20 levels $\sigma$ | annealed Langevin, 20 levels × 100 steps |
# | score SDE, VE ([Song et al. 2021](https://arxiv.org/abs/2011.13456)) | the same score matching in continuous time | probability-flow ODE $\dot x = -\tfrac12 \tfrac{d\sigma^2}{dt}\nabla_x\log p_t(x)$, Heun, 50 levels |
#
# The configs: `experiment=ddpm_two_moons`, `ebm_toy`, `ncsn_toy`, `sde_toy` (each with
# `data=eight_gaussians` where it names another toy), and `model=vae`, `hvae`, `vdm_mlp` with
# `data=eight_gaussians` (these have no toy experiment). One sampler setting changes: VDM's
# ancestral sampler takes 100 steps (`model.num_timesteps=100`) instead of its config's 1000,
# ten times fewer network evaluations per sample; VDM is a continuous-time model, so the time
# grid is the sampler's choice (both parts use 100). **The VAE and HVAE configs do not run
# on 2-D data as they are**: their Bernoulli decoder needs a data range (the toys have none), a
# `ValueError` from the model that says so; `model.likelihood=gaussian` (a Gaussian decoder
# with a learned scale) makes them run. Every model gets the same number of Adam steps, batch
# 256, and its config's learning rate and sampler. The weight EMA of the configs (decay
# 0.99–0.995; the EBM configs have none) gets decay 0.98 in runs this short: at 0.995 a
# weight $0.995^n$ would still sit on the first step's weights after $n$ steps (printed
# below).
#
# Scores. MMD² (unbiased, [Gretton et al. 2012](https://jmlr.org/papers/v13/gretton12a.html))
# of the samples against as many fresh data, with one fixed set of RBF bandwidths (median
# distance of a reference draw × 0.25…4), so all models are ranked on the same kernel; the
# floor is fresh data against fresh data (mean ± sd over 5 draws; *z* is a model's excess
# over the floor in floor sds). The EBM has an unnormalised density $e^{-E_\theta/T}$, so its
# NLL is exact by quadrature (`genmcmc.metrics.exact_2d`, a 200² grid on $[-5, 5]^2$), and so
# is KL(data ‖ model); VAE, HVAE, DDPM and VDM report upper bounds on the NLL (IWAE with 100
# samples; the variational bounds), NCSN and the score SDE no likelihood. All NLLs are in nats
# per point on the 2000-point validation split; the data's own NLL (its exact log density) is
# the floor of every model's.

# %%
TOY_STEPS = 5 if QUICK else 300
TOY_SAMPLES = 200 if QUICK else 1000
QUICK_DATA = ["data.num_train=512", "data.num_val=128", "data.num_test=128"] if QUICK else []
EIGHT = "data=eight_gaussians"
VDM_STEPS = 20 if QUICK else 100  # ancestral steps of VDM (its config: 1000)
TOY_RUNS = {  # name: overrides of configs/train.yaml
    "VAE": ["model=vae", EIGHT, "sampler=hmc", "model.likelihood=gaussian"],
    "HVAE": ["model=hvae", EIGHT, "sampler=hmc", "model.likelihood=gaussian"],
    "DDPM (DDIM-50)": ["experiment=ddpm_two_moons", EIGHT],
    "VDM": [
        "model=vdm_mlp",
        EIGHT,
        "diffusion_sampler=ancestral",
        f"model.num_timesteps={VDM_STEPS}",
    ],
    "EBM (ULA)": ["experiment=ebm_toy"],
    "NCSN": ["experiment=ncsn_toy"],
    "score SDE (ODE)": ["experiment=sde_toy", EIGHT],
}
if QUICK:  # smoke run: shorter chains too
    TOY_RUNS["EBM (ULA)"].append("model.num_sample_steps=20")
    TOY_RUNS["NCSN"].append("sampler.steps_per_level=2")

# the Bernoulli decoder of configs/model/vae.yaml on 2-D data: the error, measured
bernoulli = compose_run(["model=vae", EIGHT, "sampler=hmc", *QUICK_DATA], 1)
try:
    train(bernoulli)
    print("model=vae data=eight_gaussians (Bernoulli decoder) trains")
except ValueError as error:
    print(f"model=vae data=eight_gaussians (Bernoulli decoder): ValueError: {error}")
shutil.rmtree(bernoulli.output_dir)

print(
    f"EMA weight left on the first step after {TOY_STEPS} steps: {0.995**TOY_STEPS:.2f} at "
    f"decay 0.995, {EMA_DECAY**TOY_STEPS:.1e} at {EMA_DECAY}"
)
toys = {}
for name, overrides in TOY_RUNS.items():
    toys[name] = fit([*overrides, *QUICK_DATA], TOY_STEPS)
    print(f"{name:16s} {TOY_STEPS} steps in {toys[name]['train_s']:5.1f} s")

# %% [markdown]
# Samples, MMD and likelihoods. The data module of the runs gives the validation split (the
# points the bounds were computed on), fresh draws and the data's exact log density.

# %%
datamodule = instantiate(toys["NCSN"]["cfg"].data)
datamodule.setup("fit")
val_points = torch.cat(list(datamodule.val_dataloader()))
fresh = datamodule.sample(TOY_SAMPLES, torch.Generator().manual_seed(100))
reference = datamodule.sample(2000, torch.Generator().manual_seed(99))
bandwidths = (median_distance(reference) * torch.tensor(BANDWIDTH_SCALES)).tolist()
floor = []  # data against data: 5 independent fresh draws
for k in range(5):
    other = datamodule.sample(TOY_SAMPLES, torch.Generator().manual_seed(200 + k))
    floor.append(mmd(other, fresh, bandwidths))
floor = torch.stack(floor)
data_nll = -datamodule.log_prob(val_points).mean().item()


def nll_bound(name: str, metrics: dict) -> float:
    """The upper bound on −log p(x) (nats per point, validation split) a model reports."""
    if name in ("VAE", "HVAE"):
        return -metrics["val/iwae"]
    if name.startswith("DDPM"):
        return metrics["val/nll"]
    if name == "VDM":
        return 2 * metrics["val/loss"]  # Gaussian decoder: nats per dimension, D = 2
    return math.nan


for name, run in toys.items():
    run["x"], run["sample_s"] = draw(run["model"], TOY_SAMPLES)
    run["mmd"] = mmd(run["x"], fresh, bandwidths).item()
    run["bound"] = nll_bound(name, run["metrics"])
    run["nll"] = run["kl"] = math.nan
    if name.startswith("EBM"):
        model = run["model"]
        exact = exact_2d(
            lambda x, model=model: -model.energy(x) / model.temperature,
            (-5.0, 5.0),
            200,
            test_points=val_points,
            data_log_prob=datamodule.log_prob,
        )
        run["nll"], run["kl"] = exact["nll"].item(), exact["kl"].item()


def cell(value: float, width: int, digits: int = 3) -> str:
    """``value`` in a column of ``width``; a dash where the model has no such number."""
    return f"{'—':>{width}s}" if math.isnan(value) else f"{value:{width}.{digits}f}"


print(f"eight gaussians: {TOY_SAMPLES} samples per model against {TOY_SAMPLES} fresh data")
print(
    f"{'model':16s} {'steps':>5s} {'train s':>7s} {'sample s':>8s} {'MMD² ×1e3':>11s} "
    f"{'z':>5s} {'exact NLL':>9s} {'KL':>6s} {'NLL bound':>9s}"
)
print(
    f"{'data (floor)':16s} {'':>5s} {'':>7s} {'':>8s} "
    f"{1e3 * floor.mean():6.2f}±{1e3 * floor.std():4.2f} {'':>5s} {data_nll:9.3f} {0:6.3f}"
)
for name, run in toys.items():
    print(
        f"{name:16s} {run['steps']:5d} {run['train_s']:7.1f} {run['sample_s']:8.2f} "
        f"{1e3 * run['mmd']:11.2f} {(run['mmd'] - floor.mean()) / floor.std():5.0f} "
        f"{cell(run['nll'], 9)} {cell(run['kl'], 6)} "
        f"{cell(run['bound'], 9)}"
    )
print("MMD² floor: mean ± sd over 5 fresh draws; NLL in nats per point on the val split")

# %%
fig, axes = plt.subplots(2, 4, figsize=(13, 6.6), sharex=True, sharey=True)
panels = [("data", fresh, floor.mean().item())] + [
    (name, run["x"], run["mmd"]) for name, run in toys.items()
]
for ax, (name, x, value) in zip(axes.flat, panels, strict=True):
    x = x[:1000]
    ax.scatter(x[:, 0], x[:, 1], s=1.5, alpha=0.5, color="k" if name == "data" else "C0")
    ax.set_title(f"{name}\nMMD² = {1e3 * value:.2f}e-3", fontsize=10)
    ax.set(xlim=(-4.5, 4.5), ylim=(-4.5, 4.5), aspect="equal")
fig.suptitle(f"Eight Gaussians: {TOY_STEPS} training steps per model, {TOY_SAMPLES} samples")
fig.tight_layout()
fig.savefig(FIGURES / "nb05_toys.png", dpi=80, bbox_inches="tight")
plt.show()

# %% [markdown]
# Reading the table: an MMD² within a few floor sds of the floor means the samples cannot be
# told from data with this kernel and this many points; the exact NLL of the EBM is to be
# compared with the data's own (its entropy estimate, the floor of any model's NLL) and the
# bounds of the likelihood models sit above their true NLL. The VAEs' samples are decoder
# means, without the decoder's noise, as `model.sample` returns them. Longer runs of these
# toys (1000–3000 steps, several samplers, several seeds) are in
# [`benchmarks/RESULTS.md`](../benchmarks/RESULTS.md) (sections 4 and *toys2*).

# %% [markdown]
# ## 2. Six families on the 8×8 digits
#
# scikit-learn's digits: 1437 / 180 / 180 images of 8×8 pixels with 17 grey levels. The
# runs: `experiment=ddpm_digits` (UNet, DDIM-50), `vae_digits` and `hvae_digits` (MLP
# encoder and decoder, Bernoulli decoder on $[0, 1]$), `vdm_digits` (UNet, ancestral),
# `ebm_digits` (conv energy, persistent CD with 40 ULA steps at JEM's temperature, 200 steps
# to sample) and `ncsn_digits` (UNet, annealed Langevin on 24 levels × 20 steps). **These are
# short runs**: every model gets the same small number of Adam steps (batch 128; an epoch is
# 12 steps), a tenth to a twentieth of the experiments' own 1200–2400; the long runs are in
# [`benchmarks/RESULTS.md`](../benchmarks/RESULTS.md). VDM samples with 100 ancestral steps,
# as in part 1; the EMA decay is 0.98, as in part 1.
#
# Scores. The digits Fréchet distance (`genmcmc.metrics.digits_frechet_distance`: the FID
# formula on the 64 features of a small digits classifier) of the samples mapped to
# $[0, 1]$ (`genmcmc.runs.to_unit_range`), against the test split. It is biased upwards at
# small N, so the floor is the first N training images against the same test split, at the
# same N. Bits/dim (`val/bpd`) where the model reports one: DDPM's and VDM's variational
# bounds with a discrete decoder on the 17 levels (uniform: $\log_2 17 = 4.09$). The VAEs'
# Bernoulli bits/dim is no likelihood on grey levels (docs/vae.md), so it is left out.

# %%
DIGIT_STEPS = 4 if QUICK else 120
DIGIT_SAMPLES = 16 if QUICK else 256
DIGIT_RUNS = {
    "DDPM (DDIM-50)": ["experiment=ddpm_digits"],
    "VAE": ["experiment=vae_digits"],
    "HVAE": ["experiment=hvae_digits"],
    "VDM": ["experiment=vdm_digits", f"model.num_timesteps={VDM_STEPS}"],
    "EBM (ULA)": ["experiment=ebm_digits"],
    "NCSN": ["experiment=ncsn_digits"],
}
if QUICK:
    DIGIT_RUNS["DDPM (DDIM-50)"].append("diffusion_sampler.num_steps=10")
    DIGIT_RUNS["EBM (ULA)"].append("model.num_sample_steps=20")
    DIGIT_RUNS["NCSN"].append("sampler.steps_per_level=1")

digits = {}
for name, overrides in DIGIT_RUNS.items():
    digits[name] = fit(overrides, DIGIT_STEPS)
    print(f"{name:16s} {DIGIT_STEPS} steps in {digits[name]['train_s']:5.1f} s")

# %%
train_images = load_digits("train")[0].float() / 16  # [1437, 1, 8, 8], k/16 in [0, 1]
digits_floor = digits_frechet_distance(train_images[:DIGIT_SAMPLES])
for run in digits.values():
    x, run["sample_s"] = draw(run["model"], DIGIT_SAMPLES)
    run["x"] = to_unit_range(x, run["model"].run_config["data_info"]["data_range"])
    run["fd"] = digits_frechet_distance(run["x"])
    run["bpd"] = run["metrics"].get("val/bpd", math.nan)

print(f"digits: {DIGIT_SAMPLES} samples per model; Fréchet distance against the test split")
print(
    f"{'model':16s} {'steps':>5s} {'train s':>7s} {'sample s':>8s} {'FD':>7s} {'÷ floor':>7s} "
    f"{'val bpd':>7s}"
)
print(f"{'data (floor)':16s} {'':>5s} {'':>7s} {'':>8s} {digits_floor:7.2f} {1:7.2f}")
for name, run in digits.items():
    print(
        f"{name:16s} {run['steps']:5d} {run['train_s']:7.1f} {run['sample_s']:8.2f} "
        f"{run['fd']:7.2f} {run['fd'] / digits_floor:7.2f} {cell(run['bpd'], 7)}"
    )
print(f"floor: the first {DIGIT_SAMPLES} train images; uniform levels: {math.log2(17):.3f} bpd")

# %%
fig, axes = plt.subplots(2, 4, figsize=(12, 7), layout="constrained")
panels = [("data (train)", train_images, digits_floor)] + [
    (name, run["x"], run["fd"]) for name, run in digits.items()
]
for ax in axes.flat:
    ax.axis("off")
for ax, (name, x, fd) in zip(axes.flat, panels, strict=False):  # 7 panels, 8 axes
    grid = make_grid(x[:64], nrow=8, padding=1, pad_value=1.0)[0]
    ax.imshow(grid, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    ax.set_title(f"{name}\nFD = {fd:.1f}", fontsize=11)
fig.suptitle(
    f"8×8 digits after {DIGIT_STEPS} training steps per model ({DIGIT_SAMPLES} samples each)"
)
fig.savefig(FIGURES / "nb05_digits.png", dpi=80, bbox_inches="tight")
plt.show()
print(f"notebook wall time: {time.perf_counter() - BEGAN:.0f} s")

# %% [markdown]
# Equal steps are not equal cost (the *train s* and *sample s* columns): an EBM step runs its
# 40-step Langevin chain through the energy before the update, and per image NCSN's sampler
# evaluates the UNet 24 × 20 = 480 times, VDM's 100 times, DDIM 50 times, the VAEs' decoder
# once. The Fréchet distance is read against its floor at the same N (*÷ floor*).

# %% [markdown]
# ## 3. Each family and the package's samplers
#
# - **VAE, HVAE**: generation is ancestral (no Markov chain). The registry enters when data
#   are partly observed: `model.complete` runs a registry sampler (`hmc` in the configs) on
#   the latent posterior $p(z \mid x_{\rm obs})$ (`sample.py mode=inpaint`).
# - **DDPM, VDM, score SDE**: a *diffusion sampler* (`configs/diffusion_sampler/`): DDIM
#   (deterministic, here DDPM's), ancestral (Ho et al.'s Algorithm 2, here VDM's), the
#   probability-flow ODE (here the score SDE's), or predictor–corrector, whose corrector is a
#   registry sampler (ULA, or MALA with a line-integral log density).
# - **EBM**: a registry sampler on the energy target $\log p = -E_\theta/T$, both for the
#   negatives of contrastive divergence and for `sample()`: `ula` here, or any of `mala`,
#   `hmc`, `nuts`, `mh`, `annealed_langevin` (`sampler=...`).
# - **NCSN**: the registry's `annealed_langevin` in noise-conditional mode on the model's own
#   levels (Song & Ermon's Algorithm 1; NCSNv2's recipe for the digits); `ula`, `mala` or
#   `hmc` run at $\sigma_{\min}$ instead.
