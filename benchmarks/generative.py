"""Generative models on the CPU: DDPM training throughput, the diffusion samplers' speed and
sample quality, and bits/dim of the VAE, HVAE, DDPM and VDM on the 8×8 digits; issue 11's
EBMs and score models on two 2-D toys and on the digits.

    python benchmarks/generative.py                 # all blocks (~30 + ~13 + ~45 min, 2 free cores)
    python benchmarks/generative.py --only toys2    # one block: generative | toys2 | digits2
    python benchmarks/generative.py --quick         # smoke run (~2 min per block), prints only
    python benchmarks/generative.py --skip-train    # reuse the checkpoints in --work-dir
    python benchmarks/generative.py --output other.md --work-dir /tmp/elsewhere

Every model is trained by ``train.train(cfg)`` of ``train.py`` on a config composed from
``configs/train.yaml`` with Hydra overrides, ``output_dir`` under ``--work-dir``
(default ``/tmp/genmcmc_bench``):

1. the default run (``python train.py`` = ``experiment=ddpm_digits``): images/s over the
   ``fit`` and its wall time, the final ``val/bpd``;
2. from its ``last.ckpt`` (EMA weights, ``genmcmc.models.load_checkpoint``): wall time and
   digits Fréchet distance (N = 1437, the size of the train split, so it compares with the
   data floor "train vs test") of ancestral (1000 steps), DDIM 50 and 100 (eta 0) and
   predictor–corrector (``configs/diffusion_sampler/pc.yaml``: 200 levels, ULA, snr 0.16); with
   ``--pc-mala`` also PC with MALA. The issue's goal "DDIM-50 within 10% of ancestral-1000's
   Fréchet distance" is reported, never asserted;
3. test-split bits/dim: VAE (IWAE k = 1000, and the ELBO) and HVAE (ELBO) with a Gaussian
   decoder on dequantised digits, DDPM's variational bound, and the VDM
   (``experiment=vdm_digits`` with its epochs capped);
4. MMD of 2000 samples against 2000 fresh data on two 2-D toys (``experiment=ddpm_two_moons``
   and the same with ``data=eight_gaussians``) for ancestral, DDIM-50 and PC, and the
   data-vs-data floor.

5. ``--only toys2`` (block ``toys2``): on eight gaussians and checkerboard, every model
   trained for the same ``--toys2-steps`` (1000) steps: EBMs (``experiment=ebm_toy``) with
   ULA, MALA and HMC negatives at equal gradient evaluations per step (``EBM_NEGATIVES``),
   recovery likelihood, NCSN with ``parametrization=energy``, and TorchEBM's PCD on the same
   net when it is installed. Exact test NLL and KL(data ‖ model) of each model's density
   (``metrics.exact_2d``), MMD of 2000 samples, the eight-gaussians mode coverage, training
   and sampling wall time, net evaluations per training step and per sample.
6. ``--only digits2`` (block ``digits2``): every family on the digits trained for the default
   run's 1500 steps: DDPM (the default run), VDM, VAE, HVAE, NCSN (``ncsn_digits``), the VE
   score SDE (``sde_digits``) and the EBM (``ebm_digits``); test bits/dim of those with a
   bound, the digits Fréchet distance (N = 1437, 3 seeds where a sampler is cheap) and the
   time and network evaluations per image of each one's samplers (``digits2_samplers``).

Sample grids go to ``docs/img/ddpm_digits_samplers.png`` and ``docs/img/ddpm_toys.png``
(``--quick``: into the work dir), the toys2 scatter plots to ``docs/img/ebm_score_toys.png``
(none with ``--quick``), the digits2 grids to ``docs/img/score_ebm_digits.png``. Only the
report file's blocks between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` (name:
generative, toys2, digits2) are written (the markers are appended if absent); the rest of
the file belongs to the other benchmarks.

Threads: ``torch.set_num_threads(2)``. Unless ``OMP_WAIT_POLICY`` is already set, it is set
to ``PASSIVE`` before torch is imported: with OpenMP's default spinning, two torch threads on
two cores of which another process holds one ran this UNet 10-15x slower than one thread;
on free cores passive waiting cost at most ~4% (a UNet call on 1024 digits: 0.27-0.29 s
against 0.27-0.28 s). Every timed section records the load average at its start and end and
the CPU time other processes used during it (from ``/proc/stat``), and is flagged as
disturbed when the latter exceeds ``DISTURBED_CORES``. ``--report-only`` renders the blocks
again from ``--work-dir/results.json``, ``toys2/results.json`` and ``digits2/results.json``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch (libgomp reads it at load)

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import lightning as L  # noqa: E402
import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from torch import Tensor, nn  # noqa: E402

from genmcmc import metrics  # noqa: E402
from genmcmc.data import load_digits, toy2d  # noqa: E402
from genmcmc.models import load_checkpoint  # noqa: E402
from genmcmc.models.ebm import EBM  # noqa: E402
from genmcmc.models.recovery_likelihood import RecoveryLikelihood  # noqa: E402
from genmcmc.models.score import NCSN  # noqa: E402
from genmcmc.runs import to_unit_range  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from report import (  # noqa: E402
    DISTURBED_CORES,
    Section,
    git_revision,
    load_cell,
    loadavg,
    machine,
    save_figure,
    write_block,
)

import train as train_script  # noqa: E402

THREADS = 2
SEED = 0  # the generator seed of every sampler (same start noise for all of them)
COMMON = ["trainer.enable_progress_bar=false", "+trainer.enable_model_summary=false"]
SETTINGS = {  # name: (full run, --quick)
    "num_fd_samples": (1437, 64),  # digits samples per sampler (1437 = the train split)
    "ddim_extra_seeds": ((1, 2), (1,)),  # more DDIM-50 seeds, for the seed-to-seed spread
    "iwae_k": (1000, 50),
    "elbo_repeats": (100, 5),  # one-sample ELBOs averaged per test datum
    "bound_repeats": (4, 2),  # independent DDPM bound estimates on the test split
    "bound_timesteps": (32, 4),  # importance-sampled t per datum of each estimate
    "vdm_repeats": (32, 2),  # one-sample VDM bounds averaged over the test split
    "num_toy_samples": (2000, 500),
    "toy_repeats": (5, 2),  # independent sample / fresh-data sets per MMD
}
QUICK_DIGITS = ["trainer.max_epochs=2", "trainer.check_val_every_n_epoch=1"]
QUICK_TOY = QUICK_DIGITS + ["data.num_train=1024", "data.num_val=256", "num_grid_samples=256"]
QUICK_T = ["model.schedule.num_timesteps=100"]  # DDPM only (the VDM has no schedule node)
PICTURED = ("ancestral", "ddim50", "pc_ula", "pc_mala")  # digits grids in the picture
VDM_EPOCHS = 50  # experiment=vdm_digits trains 100 epochs; capped (option --vdm-epochs)


def log(message: str) -> None:
    stamp = time.strftime("%H:%M:%S")
    print(f"[generative bench {stamp}] {message}", file=sys.stderr, flush=True)


# --- training through train.py ----------------------------------------------------------------


class FitClock(L.Callback):
    """Wall time of ``trainer.fit``, of its validation loops, and the images trained on.
    Instantiated by Hydra from ``+callbacks.fit_clock._target_``; the last record is kept in
    ``FitClock.last``."""

    last: dict | None = None

    def on_fit_start(self, trainer, pl_module) -> None:
        self.inside, self.images, self.steps, self.val_s = True, 0, 0, 0.0
        self.t0 = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.images += len(batch)
        self.steps += 1

    def on_validation_start(self, trainer, pl_module) -> None:
        self.val_t0 = time.perf_counter()

    def on_validation_end(self, trainer, pl_module) -> None:
        if getattr(self, "inside", False):
            self.val_s += time.perf_counter() - self.val_t0

    def on_fit_end(self, trainer, pl_module) -> None:
        self.inside = False
        FitClock.last = {
            "fit_s": time.perf_counter() - self.t0,
            "val_s": self.val_s,
            "images": self.images,
            "steps": self.steps,
            "epochs": trainer.current_epoch,
        }


def compose_train(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def run_dir(cfg, name: str) -> Path:
    return Path(cfg.work_dir) / name


def train_run(cfg, name: str, overrides: list[str]) -> dict:
    """``train.train`` on ``configs/train.yaml`` + ``overrides`` in ``work_dir/name`` (cleared
    first: Lightning would resume from a last.ckpt left there); returns the fit record with
    the final metrics, also saved as ``bench.json``. ``--skip-train`` reads that file."""
    out = run_dir(cfg, name)
    saved = out / "bench.json"
    if cfg.skip_train:
        if not (saved.is_file() and (out / "checkpoints" / "last.ckpt").is_file()):
            raise FileNotFoundError(
                f"--skip-train: no {saved} / checkpoints/last.ckpt; train first"
            )
        record = json.loads(saved.read_text())
        log(f"{name}: reusing {out} (trained {record['date']})")
        return record
    shutil.rmtree(out, ignore_errors=True)
    full = [
        *overrides,
        *COMMON,
        f"output_dir={out}",
        f"+callbacks.fit_clock._target_={__name__}.FitClock",
    ]
    log(f"{name}: training, python train.py {' '.join(overrides)}")
    FitClock.last = None
    with Section(name) as section:
        final = train_script.train(compose_train(full))
    record = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "overrides": overrides,
        "metrics": final,
        "train_call_s": section.wall,
        **(FitClock.last or {}),
        **{k: v for k, v in section.record().items() if k != "wall_s"},
    }
    saved.write_text(json.dumps(record, indent=2) + "\n")
    log(
        f"{name}: fit {record.get('fit_s', float('nan')):.1f} s, {record.get('steps')} steps; "
        f"load {section.load_start} -> {section.load_end}"
    )
    return record


def checkpoint(cfg, name: str):
    return load_checkpoint(run_dir(cfg, name) / "checkpoints" / "last.ckpt")


def test_split(overrides: list[str]) -> Tensor:
    """The test split of the data of a composed run config, as one tensor."""
    datamodule = instantiate(compose_train([*overrides, "output_dir=/unused"]).data)
    datamodule.setup("test")
    return torch.cat(list(datamodule.test_dataloader()))


def sampler_from_config(overrides: list[str], group: str = "diffusion_sampler"):
    return instantiate(compose_train([*overrides, "output_dir=/unused"])[group])


# --- 1 and 2: DDPM on digits ----------------------------------------------------------------


def digits_samplers(cfg) -> dict[str, tuple[str, list[str]]]:
    """name: (description, overrides of configs/diffusion_sampler)."""
    pc_quick = ["diffusion_sampler.num_steps=20"] if cfg.quick else []
    out = {
        "ancestral": ("`Ancestral()`, every step", ["diffusion_sampler=ancestral"]),
        "ddim50": (
            "`DDIM(50, eta=0)`",
            ["diffusion_sampler=ddim", "diffusion_sampler.num_steps=50"],
        ),
        "ddim100": (
            "`DDIM(100, eta=0)`",
            ["diffusion_sampler=ddim", "diffusion_sampler.num_steps=100"],
        ),
        "pc_ula": (
            "PC, `configs/diffusion_sampler/pc.yaml` (ULA)",
            ["diffusion_sampler=pc", *pc_quick],
        ),
    }
    if cfg.pc_mala:
        mala = [
            "diffusion_sampler=pc",
            "diffusion_sampler.corrector._target_=genmcmc.samplers.MALA",
            *pc_quick,
        ]
        out["pc_mala"] = ("PC with MALA, otherwise `pc.yaml`", mala)
    return out


class NetCounter:
    """Counts the rows (data points) passed through ``module`` by a forward hook."""

    def __init__(self, module: torch.nn.Module):
        self.rows = 0
        self.handle = module.register_forward_hook(self.hook)

    def hook(self, module, args, output) -> None:
        self.rows += len(args[0])


def draw(model, sampler, num: int, seed: int) -> tuple[Tensor, dict]:
    model.sampler = sampler
    counter = NetCounter(model.net if hasattr(model, "net") else model.decoder)
    generator = torch.Generator().manual_seed(seed)
    with Section("sample") as section:
        x = model.sample(num, generator=generator)
    counter.handle.remove()
    return x, {**section.record(), "net_rows_per_sample": counter.rows / num}


def ddpm_digits(cfg, overrides: list[str]) -> dict:
    model = checkpoint(cfg, "ddpm_digits")
    data_range = model.run_config["data_info"]["data_range"]
    n = cfg.num_fd_samples
    train_images = load_digits("train")[0].float() / 16
    floor = metrics.digits_frechet_distance(train_images[:n])
    log(f"digits FD data floor (train vs test, N = {n}): {floor:.2f}")
    results, grids = {}, {"data (train split)": train_images[:64]}
    for name, (label, sampler_overrides) in digits_samplers(cfg).items():
        sampler = sampler_from_config([*overrides, *sampler_overrides])
        log(f"digits: {n} samples with {name} ({sampler})")
        try:
            x, rec = draw(model, sampler, n, SEED)
        except FloatingPointError as error:  # PC-ULA raises on a non-finite state
            log(f"digits: {name} failed: {error}")
            results[name] = {"label": label, "error": str(error)}
            continue
        unit = to_unit_range(x, data_range)
        rec["fd"] = metrics.digits_frechet_distance(unit)
        rec["fd_requantised"] = metrics.digits_frechet_distance((unit * 16).round() / 16)
        results[name] = {"label": label, **rec}
        if name in PICTURED:
            grids[name] = unit[:64]
        log(f"digits: {name}: {rec['wall_s']:.1f} s, FD {rec['fd']:.2f}; load {rec['load_end']}")
    extra = []
    ddim = sampler_from_config(
        [*overrides, "diffusion_sampler=ddim", "diffusion_sampler.num_steps=50"]
    )
    for seed in cfg.ddim_extra_seeds:
        x, rec = draw(model, ddim, n, seed)
        extra.append(metrics.digits_frechet_distance(to_unit_range(x, data_range)))
        log(f"digits: ddim50 seed {seed}: FD {extra[-1]:.2f}")
    ancestral_extra = []
    ancestral = sampler_from_config([*overrides, "diffusion_sampler=ancestral"])
    for seed in range(SEED + 1, SEED + cfg.ancestral_seeds):
        log(f"digits: ancestral seed {seed}")
        x, rec = draw(model, ancestral, n, seed)
        ancestral_extra.append(metrics.digits_frechet_distance(to_unit_range(x, data_range)))
        log(f"digits: ancestral seed {seed}: FD {ancestral_extra[-1]:.2f}, {rec['wall_s']:.0f} s")
    return {
        "floor": floor,
        "samplers": results,
        "ddim50_seed_fds": extra,
        "ancestral_seed_fds": ancestral_extra,
        "grids": grids,
    }


def ddpm_test_bound(cfg, overrides: list[str], name: str = "ddpm_digits") -> dict:
    """Test-split bits/dim of DDPM's variational bound: ``bound_repeats`` independent
    estimates with ``bound_timesteps`` importance-sampled steps per datum."""
    model = checkpoint(cfg, name)
    x = test_split(overrides)
    values = []
    with Section("ddpm bound") as section:
        for r in range(cfg.bound_repeats):
            torch.manual_seed(1000 + r)
            bound = model.variational_bound(x, num_timesteps=cfg.bound_timesteps)
            values.append(float(bound.mean()) / (x[0].numel() * math.log(2)))
    return {**mean_se(values), **section.record()}


def mean_se(values: list[float]) -> dict:
    t = torch.tensor(values, dtype=torch.float64)
    se = float(t.std() / math.sqrt(len(t))) if len(t) > 1 else float("nan")
    return {"mean": float(t.mean()), "se": se, "n": len(t)}


# --- 3: latent-variable models and the VDM ------------------------------------------------------


def latent_bpd(cfg, name: str, overrides: list[str]) -> dict:
    """Test-split bits/dim of a VAE/HVAE with a Gaussian decoder on dequantised digits: the
    ELBO (``elbo_repeats`` one-sample ELBOs averaged per datum) and the IWAE bound."""
    model = checkpoint(cfg, name)
    x = test_split(overrides)
    info = model.run_config["data_info"]

    def bpd(log_px: Tensor) -> float:
        value = metrics.bits_per_dim(
            log_px,
            data_shape=tuple(info["data_shape"]),
            num_levels=info["num_levels"],
            data_range=tuple(info["data_range"]),
        )
        return float(value.mean())

    with Section(name) as section, torch.no_grad():
        torch.manual_seed(2000)
        elbo = torch.stack([model.elbo(x) for _ in range(cfg.elbo_repeats)]).mean(0)
        torch.manual_seed(3000)
        iwae = model.iwae_bound(x, num_samples=cfg.iwae_k)
    return {"elbo_bpd": bpd(elbo), "iwae_bpd": bpd(iwae), **section.record()}


def vdm_bpd(cfg, overrides: list[str], name: str = "vdm_digits") -> dict:
    model = checkpoint(cfg, name)
    x = test_split(overrides)
    values = []
    with Section("vdm bound") as section, torch.no_grad():
        for r in range(cfg.vdm_repeats):
            torch.manual_seed(4000 + r)
            values.append(float(model.loss(x)["bpd"]))
    return {**mean_se(values), **section.record()}


# --- 4: 2-D toys -----------------------------------------------------------------------------


def toy_samplers(cfg) -> dict[str, list[str]]:
    pc_quick = ["diffusion_sampler.num_steps=20"] if cfg.quick else []
    out = {
        "ancestral": ["diffusion_sampler=ancestral"],
        "ddim50": ["diffusion_sampler=ddim", "diffusion_sampler.num_steps=50"],
        "pc_ula": ["diffusion_sampler=pc", *pc_quick],
    }
    if cfg.pc_mala:  # 2200 net rows per sample: ~45 s per 2000 toy samples
        mala = [
            "diffusion_sampler=pc",
            "diffusion_sampler.corrector._target_=genmcmc.samplers.MALA",
            *pc_quick,
        ]
        out["pc_mala"] = mala
    return out


def toy_mmd(cfg, name: str, overrides: list[str]) -> dict:
    """MMD of ``num_toy_samples`` samples against as many fresh data, ``toy_repeats`` times
    (sampler seeds SEED, SEED+1, ...; fresh data seeds 100, 101, ...), with bandwidths fixed
    from a separate fresh draw: median distance × ``BANDWIDTH_SCALES``."""
    model = checkpoint(cfg, name)
    datamodule = instantiate(compose_train([*overrides, "output_dir=/unused"]).data)
    n = cfg.num_toy_samples
    reference = datamodule.sample(n, torch.Generator().manual_seed(99))
    h = (metrics.median_distance(reference) * torch.tensor(metrics.BANDWIDTH_SCALES)).tolist()

    def fresh(r: int) -> Tensor:
        return datamodule.sample(n, torch.Generator().manual_seed(100 + r))

    floor = [
        float(
            metrics.mmd(fresh(r), datamodule.sample(n, torch.Generator().manual_seed(200 + r)), h)
        )
        for r in range(cfg.toy_repeats)
    ]
    out = {"floor": mean_se(floor), "samplers": {}, "scatter": {"data": reference}}
    for sampler_name, sampler_overrides in toy_samplers(cfg).items():
        sampler = sampler_from_config([*overrides, *sampler_overrides])
        values, walls, recs = [], [], []
        for r in range(cfg.toy_repeats):
            try:
                x, rec = draw(model, sampler, n, SEED + r)
            except FloatingPointError as error:
                log(f"{name}: {sampler_name} failed: {error}")
                break
            values.append(float(metrics.mmd(x, fresh(r), h)))
            walls.append(rec["wall_s"])
            recs.append(rec)
            if r == 0:
                out["scatter"][sampler_name] = x
        if not values:
            out["samplers"][sampler_name] = {"error": "non-finite"}
            continue
        out["samplers"][sampler_name] = {
            **mean_se(values),
            "wall_s": min(walls),
            "net_rows_per_sample": recs[0]["net_rows_per_sample"],
            "disturbed": any(rec["disturbed"] for rec in recs),
        }
        stats = out["samplers"][sampler_name]
        log(f"{name}: {sampler_name}: MMD {stats['mean']:.2e} ± {stats['se']:.1e}")
    return out


# --- pictures ---------------------------------------------------------------------------------


def digits_picture(
    grids: dict[str, Tensor],
    fds: dict[str, float],
    path: Path,
    title: str = "DDPM on the 8×8 digits: the first 64 samples of each sampler (seed 0)",
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from torchvision.utils import make_grid

    cols = min(len(grids), 6)
    rows = -(-len(grids) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.6 * rows + 0.4), squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for ax, (name, images) in zip(axes.flat, grids.items(), strict=False):  # spare axes stay off
        grid = make_grid(images, nrow=8, padding=1, pad_value=1.0)[0]
        ax.imshow(grid.numpy(), cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        ax.set_title(name if name not in fds else f"{name}\nFD {fds[name]:.1f}", fontsize=10)
    fig.suptitle(title)
    return save_figure(fig, path)


def toys_picture(toys: dict[str, dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(toys)
    columns = list(toys[names[0]]["scatter"])
    fig, axes = plt.subplots(
        len(names), len(columns), figsize=(2.8 * len(columns), 2.8 * len(names)), squeeze=False
    )
    for row, name in zip(axes, names, strict=True):
        scatter = toys[name]["scatter"]
        ref = scatter["data"]
        lo, hi = ref.min(0).values, ref.max(0).values
        pad = 0.15 * (hi - lo)
        for ax, column in zip(row, columns, strict=True):
            ax.set_xlim(float(lo[0] - pad[0]), float(hi[0] + pad[0]))
            ax.set_ylim(float(lo[1] - pad[1]), float(hi[1] + pad[1]))
            ax.set_xticks([])
            ax.set_yticks([])
            if column not in scatter:
                continue
            xy = scatter[column].detach().cpu()
            ax.scatter(xy[:, 0], xy[:, 1], s=1, alpha=0.5, lw=0)
            stats = toys[name]["samplers"].get(column)
            title = column if stats is None else f"{column}\nMMD {stats['mean']:.1e}"
            ax.set_title(f"{name.removeprefix('ddpm_')}: {title}", fontsize=9)
    return save_figure(fig, path)


# --- report -----------------------------------------------------------------------------------


def fmt(value: float | None, digits: int = 2) -> str:
    return (
        "-"
        if value is None or (isinstance(value, float) and math.isnan(value))
        else (f"{value:.{digits}f}")
    )


REPORT_KEYS = (
    "quick",
    "skip_train",
    "work_dir",
    "vdm_epochs",
    "pc_mala",
    "ancestral_seeds",
    *SETTINGS,
)


def run_meta(cfg, command: str, began: float, load: str) -> dict:
    """What the report says about the run, kept in results.json for ``--report-only``."""
    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": command,
        "machine": machine(),
        "versions": f"torch {torch.__version__}, lightning {L.__version__}, Python "
        f"{platform.python_version()}, git {git_revision()} (working tree not checked)",
        "load_start": load,
        "load_end": loadavg(),
        "total_s": time.perf_counter() - began,
        "digits_png": str(_rel(cfg.digits_png)),
        "toys_png": str(_rel(cfg.toys_png)),
        **{k: getattr(cfg, k) for k in REPORT_KEYS},
    }


def report(meta: dict, res: dict, rendered_again: bool = False) -> str:
    cfg = SimpleNamespace(**meta)
    lines = [
        "## Generative models: DDPM training and samplers, bits/dim, toy MMD",
        "",
        f"- date: {cfg.date}",
        f"- command: `{cfg.command}`",
        f"- machine: {cfg.machine}; device `cpu`",
        f"- {cfg.versions}",
        f"- load average (1, 5, 15 min) at start: {cfg.load_start}; other processes may share "
        "this machine",
        f"- work dir `{cfg.work_dir}`"
        + (
            " (**--skip-train**: training rows from an earlier run of this script)"
            if cfg.skip_train
            else ""
        ),
        "",
    ]
    if rendered_again:
        lines[-1:-1] = [
            "- report rendered again from that run's `results.json` by "
            "`python benchmarks/generative.py --report-only` (same numbers, current wording)"
        ]
    if cfg.quick:
        lines += ["**Quick smoke run: tiny settings, not for comparison.**", ""]
    sections = [r for r in _all_records(res) if r.get("disturbed")]
    if sections:
        lines += [
            f"**Disturbed run: in {len(sections)} timed section(s) other processes used more "
            f"than {DISTURBED_CORES} cores on average (marked below); their times are "
            "inflated, the quality numbers are not affected.**",
            "",
        ]
    lines += [
        "Columns *load* give the 1-minute load average at the start → end of the section "
        "(this benchmark's own 2 threads count in it) and *others* the mean number of cores "
        f"other processes kept busy (from `/proc/stat`; > {DISTURBED_CORES}: **disturbed**).",
        "",
    ]
    lines += _training_section(res)
    lines += _sampler_section(cfg, res)
    lines += _bpd_section(cfg, res)
    lines += _toy_section(cfg, res)
    lines += [f"Total {cfg.total_s:.0f} s; load average at the end: {cfg.load_end}."]
    return "\n".join(lines)


def _all_records(res: dict) -> list[dict]:
    out = [res["train"][k] for k in res["train"]]
    out += [v for v in res["digits"]["samplers"].values() if "wall_s" in v]
    out += [res["ddpm_bound"], res["vae"], res["hvae"]] + ([res["vdm"]] if res.get("vdm") else [])
    out += [s for toy in res["toys"].values() for s in toy["samplers"].values()]
    return out


def _training_section(res: dict) -> list[str]:
    rec = res["train"]["ddpm_digits"]
    fit, val, images = rec["fit_s"], rec["val_s"], rec["images"]
    lines = [
        "### 1. Training the default DDPM (`python train.py` = `experiment=ddpm_digits`)",
        "",
        "`train.train(cfg)` on `configs/train.yaml` with `trainer.enable_progress_bar=false`: "
        "UNet 564 k parameters, batch 128, Adam 1e-3, EMA 0.995, validation every 10 epochs "
        "(val/bpd: the variational bound with 8 importance-sampled steps per datum, on the EMA "
        "weights). *images/s* = training images / `fit` wall time (validation included); "
        "*train-only* leaves out the validation loops.",
        "",
        "| run | epochs | steps | fit s | of it validation s | images/s | train-only images/s "
        "| s/step | final val/bpd | whole `train()` s | load | others |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    bpd = rec["metrics"].get("val/bpd")
    lines.append(
        f"| ddpm_digits | {rec['epochs']} | {rec['steps']} | {fit:.1f} | {val:.1f} | "
        f"{images / fit:.0f} | {images / (fit - val):.0f} | {(fit - val) / rec['steps']:.3f} | "
        f"{fmt(bpd, 3)} | {rec['train_call_s']:.1f} | {load_cell(rec)} |"
    )
    lines.append("")
    return lines


def _sampler_section(cfg, res: dict) -> list[str]:
    digits = res["digits"]
    n = cfg.num_fd_samples
    lines = [
        "### 2. Diffusion samplers on the trained DDPM (EMA weights of `last.ckpt`)",
        "",
        f"N = {n} samples per sampler (`sample_batch_size` 1024: batches of "
        f"{min(n, 1024)}{f' and {n - 1024}' if n > 1024 else ''}), generator seed {SEED} for "
        "every sampler (the same start noise), samplers built from `configs/sampler`. "
        "*FD*: `genmcmc.metrics.digits_frechet_distance` of `to_unit_range(samples)` against "
        f"the test split; *requantised*: the same after rounding to the 17 grey levels. "
        f"Data floor (the first {n} train images against the test split): "
        f"**{digits['floor']:.2f}**. *net rows/sample*: UNet evaluations per sample.",
        "",
        "| sampler | wall s | ms/sample | net rows/sample | FD | FD requantised | FD / floor "
        "| load | others |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    samplers = digits["samplers"]
    for name, rec in samplers.items():
        if "error" in rec:
            lines.append(f"| {name}: {rec['label']} | failed: {rec['error']} |||||||")
            continue
        lines.append(
            f"| {name}: {rec['label']} | {rec['wall_s']:.1f} | {1e3 * rec['wall_s'] / n:.1f} | "
            f"{rec['net_rows_per_sample']:.0f} | {rec['fd']:.2f} | {rec['fd_requantised']:.2f} "
            f"| {rec['fd'] / digits['floor']:.2f} | {load_cell(rec)} |"
        )
    lines.append("")
    anc, ddim = samplers.get("ancestral", {}), samplers.get("ddim50", {})
    if "fd" in anc and "fd" in ddim:
        ddim_fds = [ddim["fd"], *digits["ddim50_seed_fds"]]
        anc_fds = [anc["fd"], *digits.get("ancestral_seed_fds", [])]
        lines += [_goal(anc, ddim, ddim_fds, anc_fds), ""]
    lines += [
        f"Sample grids: `{cfg.digits_png}`.",
        "",
    ]
    return lines


def _goal(anc: dict, ddim: dict, ddim_fds: list[float], anc_fds: list[float]) -> str:
    """The issue's goal as the ratio of the mean FDs over the seeds run, with a ±2 standard
    error band from the seed-to-seed spread (delta method). With one ancestral seed, its
    spread is assumed equal to DDIM-50's (``--ancestral-seeds`` measures it)."""
    d, a = torch.tensor(ddim_fds).double(), torch.tensor(anc_fds).double()
    ratio = float(d.mean() / a.mean())

    def seeds(v: Tensor) -> str:
        return f"seed {SEED}" if len(v) == 1 else f"seeds {SEED}..{SEED + len(v) - 1}"

    text = (
        f"**Goal: FD(DDIM-50) within 10% of FD(ancestral-1000). Measured: mean FD(DDIM-50) / "
        f"mean FD(ancestral) = {ratio:.2f}"
    )
    if len(d) < 2 and len(a) < 2:
        verdict = "met" if ratio <= 1.1 else f"missed by {100 * (ratio - 1.1):.0f} points"
        return f"{text} ({verdict}; seed-to-seed noise not measured).**"
    sd_d = float(d.std()) if len(d) > 1 else float(a.std())
    sd_a = float(a.std()) if len(a) > 1 else sd_d
    rel = math.hypot(
        sd_d / math.sqrt(len(d)) / float(d.mean()), sd_a / math.sqrt(len(a)) / float(a.mean())
    )
    band = 2 * ratio * rel
    if ratio + band <= 1.1:
        verdict = "met, beyond the seed noise"
    elif ratio - band > 1.1:
        verdict = f"missed by {100 * (ratio - 1.1):.0f} points, beyond the seed noise"
    else:
        verdict = (
            "not resolved within the seed noise (point estimate "
            + ("within" if ratio <= 1.1 else f"{100 * (ratio - 1.1):.0f} points over")
            + " the goal)"
        )
    assumed = "" if len(a) > 1 else "; the ancestral seed-to-seed sd is assumed equal to DDIM-50's"
    return (
        f"{text} ± {band:.2f} (2 se) — {verdict}.** DDIM-50 is "
        f"{anc['wall_s'] / ddim['wall_s']:.1f}x faster. FD over {seeds(d)}: DDIM-50 "
        f"{', '.join(f'{v:.2f}' for v in d.tolist())} (sd {sd_d:.2f}); ancestral over "
        f"{seeds(a)}: {', '.join(f'{v:.2f}' for v in a.tolist())}"
        + (f" (sd {float(a.std()):.2f})" if len(a) > 1 else "")
        + f"{assumed}. One ancestral seed took {anc['wall_s'] / 60:.0f} min in this run "
        "(`--ancestral-seeds K` runs K)."
    )


def _bpd_section(cfg, res: dict) -> list[str]:
    vae, hvae, bound, vdm = res["vae"], res["hvae"], res["ddpm_bound"], res.get("vdm")
    tr = res["train"]
    vdm_text = (
        f"VDM: `experiment=vdm_digits` capped at {cfg.vdm_epochs} epochs (the experiment trains "
        f"100), the continuous-time bound with the discrete decoder, {cfg.vdm_repeats} "
        "one-sample bounds averaged."
        if vdm is not None
        else "VDM: skipped (`--vdm-epochs 0`)."
    )
    lines = [
        "### 3. Bits/dim on the digits test split (180 images)",
        "",
        "VAE and HVAE: `experiment=vae_digits` / `hvae_digits` with `model.likelihood=gaussian "
        "data.dequantize=true` (a density on y = (k+u)/17, converted by "
        "`genmcmc.metrics.bits_per_dim`; in expectation over u an upper bound on the bits/dim "
        f"of the discrete grey levels). ELBO: {cfg.elbo_repeats} one-sample ELBOs averaged per "
        f"datum; IWAE: `model.iwae_bound(x, {cfg.iwae_k})`. DDPM: `variational_bound` with the "
        "discretized decoder on the non-dequantised levels (also an upper bound on the discrete "
        f"bits/dim), {cfg.bound_repeats} estimates with {cfg.bound_timesteps} importance-sampled "
        f"steps per datum. {vdm_text} ± is the standard error over repeats. The last val "
        "column is the training run's own final validation value (val split).",
        "",
        "| model | bound | test bpd | val bpd at the end of training | fit s | steps | load | "
        "others |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def row(model: str, bound_name: str, value: str, val: float | None, key: str) -> str:
        rec = tr[key]
        return (
            f"| {model} | {bound_name} | {value} | {fmt(val, 3)} | {rec['fit_s']:.1f} | "
            f"{rec['steps']} | {load_cell(rec)} |"
        )

    vm, hm = tr["vae_digits"]["metrics"], tr["hvae_digits"]["metrics"]
    lines.append(
        row(
            "VAE (z 16)",
            f"IWAE k={cfg.iwae_k}",
            fmt(vae["iwae_bpd"], 3),
            vm.get("val/iwae_bpd"),
            "vae_digits",
        )
    )
    lines.append(
        row("VAE (z 16)", "ELBO", fmt(vae["elbo_bpd"], 3), vm.get("val/elbo_bpd"), "vae_digits")
    )
    lines.append(
        row(
            "HVAE (z 16, 8)",
            "ELBO",
            fmt(hvae["elbo_bpd"], 3),
            hm.get("val/elbo_bpd"),
            "hvae_digits",
        )
    )
    lines.append(
        row(
            "HVAE (z 16, 8)",
            f"IWAE k={cfg.iwae_k}",
            fmt(hvae["iwae_bpd"], 3),
            hm.get("val/iwae_bpd"),
            "hvae_digits",
        )
    )
    lines.append(
        row(
            "DDPM (default run)",
            "variational bound (discrete decoder)",
            f"{bound['mean']:.3f} ± {bound['se']:.3f}",
            tr["ddpm_digits"]["metrics"].get("val/bpd"),
            "ddpm_digits",
        )
    )
    if vdm is not None:
        lines.append(
            row(
                f"VDM ({cfg.vdm_epochs} epochs)",
                "continuous-time bound (discrete decoder)",
                f"{vdm['mean']:.3f} ± {vdm['se']:.3f}",
                tr["vdm_digits"]["metrics"].get("val/bpd"),
                "vdm_digits",
            )
        )
    lines += [
        "",
        f"Uniform over the 17 levels: log2 17 = {math.log2(17):.3f} bits/dim.",
        "",
    ]
    return lines


def _toy_section(cfg, res: dict) -> list[str]:
    n, r = cfg.num_toy_samples, cfg.toy_repeats
    lines = [
        "### 4. MMD on 2-D toys",
        "",
        f"`experiment=ddpm_two_moons` (residual MLP, 3000 steps) and the same with "
        f"`data=eight_gaussians`. Unbiased MMD² (`genmcmc.metrics.mmd`) of {n} samples against "
        f"{n} fresh data (`datamodule.sample`), bandwidths fixed per toy (median distance of a "
        f"separate fresh draw × (0.25, 0.5, 1, 2, 4)); mean ± standard error over {r} repeats "
        "(sampler seeds 0.., fresh data seeds 100..); the floor is data against data. "
        "*wall s*: the fastest of the repeats.",
        "",
        "| toy | sampler | MMD² (×1e-3) | MMD² / sd of the floor | wall s | net rows/sample "
        "| fit s |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, toy in res["toys"].items():
        floor = toy["floor"]
        floor_sd = floor["se"] * math.sqrt(floor["n"])
        fit = res["train"][name]["fit_s"]
        lines.append(
            f"| {name} | data vs data (floor) | {1e3 * floor['mean']:.3f} ± "
            f"{1e3 * floor['se']:.3f} | - | - | - | {fit:.1f} |"
        )
        for sampler, s in toy["samplers"].items():
            if "error" in s:
                lines.append(f"| {name} | {sampler} | failed ({s['error']}) | | | | |")
                continue
            flag = " **disturbed**" if s["disturbed"] else ""
            lines.append(
                f"| {name} | {sampler} | {1e3 * s['mean']:.3f} ± {1e3 * s['se']:.3f} | "
                f"{s['mean'] / floor_sd:.0f} | {s['wall_s']:.2f}{flag} | "
                f"{s['net_rows_per_sample']:.0f} | |"
            )
    lines += ["", f"Scatter plots: `{cfg.toys_png}`.", ""]
    return lines


def _rel(path: Path) -> Path:
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


# --- toys2: issue 11's EBMs and score models on two 2-D toys -----------------------------------

TOYS2 = ("eight_gaussians", "checkerboard")
TOYS2_STEPS = (1000, 30)  # training steps of every model (full run, --quick); option --toys2-steps
TOYS2_SAMPLES = (2000, 500)  # samples per model for the MMD and the mode coverage
TOYS2_BOX = (-5.0, 5.0)  # exact_2d normalises every density on this square (the data: [-4.2, 4.2])
TOYS2_GRID = 200  # cells per axis of exact_2d (0.05 wide: 1/7 of an eight-gaussians sd)
# A sample "is on" a mode within 2 sds of its centre: 86.5% of a 2-D Gaussian, about 65% of a
# ring through the centres (neighbouring centres are 6.1 sds apart, so 3-sd discs would touch)
MODE_RADIUS = 2.0
MODE_FRACTION = 0.05  # a mode counts as covered with at least 5% of the samples (uniform: 12.5%)
LANGEVIN_STEP = 0.01  # ε of every Langevin chain (experiment=ebm_toy; T = 1)
LEAPFROG_STEP = math.sqrt(2 * LANGEVIN_STEP)  # MALA with ε is one-step HMC with this step
# EBM negatives at equal gradient evaluations per training step (20) and per sample (500):
# name -> (configs/sampler overrides, sampler steps per CD iteration, sampler steps of sample())
EBM_NEGATIVES = {
    "ula": (["sampler=ula"], 20, 500),
    "mala": (["sampler=mala"], 20, 500),  # step_size 0.01, not adapted (num_warmup 0)
    "hmc": (  # 4 × 5 leapfrog steps
        ["sampler=hmc", "sampler.num_steps=5", f"sampler.step_size={LEAPFROG_STEP:.4f}"],
        4,
        100,
    ),
}


def toys2_runs(cfg, toy: str) -> dict[str, tuple[str, list[str]]]:
    """name -> (description, overrides of configs/train.yaml) of the train.py runs on ``toy``."""
    common = [
        f"data={toy}",
        "trainer.max_epochs=100000",
        f"trainer.max_steps={cfg.toys2_steps}",
        "num_grid_samples=64",  # train()'s own end-of-fit sample; the bench draws its own
    ]
    if cfg.quick:
        common += ["data.num_train=1024", "data.num_val=256"]
    out = {}
    for name, (overrides, k, m) in EBM_NEGATIVES.items():
        leapfrog = ", 5 leapfrog each" if name == "hmc" else ""
        label = f"EBM, PCD with `{name}` negatives ({k} steps{leapfrog})"
        out[f"ebm_{name}"] = (
            label,
            [
                "experiment=ebm_toy",
                *overrides,
                f"model.num_steps={k}",
                f"model.num_sample_steps={m}",
                *common,
            ],
        )
    out["recovery_likelihood"] = (
        "recovery likelihood (6 levels × 30 ULA steps)",
        ["experiment=recovery_likelihood_toy", *common],
    )
    out["ncsn_energy"] = (
        "NCSN, `parametrization=energy`, annealed Langevin 20 × 100",
        ["experiment=ncsn_toy", "model.parametrization=energy", *common],
    )
    return out


def model_log_density(model) -> tuple[Callable[[Tensor], Tensor] | None, str]:
    """The model's unnormalised log density ``[N, 2] -> [N]`` (or None) and what it is."""
    if isinstance(model, EBM):
        return lambda x: -model.energy(x) / model.temperature, "−E(x)/T"
    if isinstance(model, RecoveryLikelihood):
        a1 = float(model.y_scale[0])  # level 0 is an EBM of y_0 = a_1 x_0 (Jacobian a_1² const)

        def level0(x: Tensor) -> Tensor:
            return model.log_density(a1 * x, torch.zeros(len(x), dtype=torch.long))

        return level0, f"f_θ(a₁x, 0), a₁ = {a1:.4f}"
    if isinstance(model, NCSN) and model.parametrization == "energy":
        return (
            lambda x: -model.energy(x, torch.full((len(x),), model.sigma_min)),
            f"−E(x, σ_min = {model.sigma_min})",
        )
    return None, "no density (score parametrisation)"


def mode_coverage(x: Tensor) -> dict:
    """Eight gaussians: samples within ``MODE_RADIUS`` sds of their nearest centre, per mode;
    the modes with at least ``MODE_FRACTION`` of all samples, and the on-mode fraction."""
    centres = toy2d._eight_centers(x.device, x.dtype)
    distance, nearest = torch.cdist(x, centres).min(1)
    on = distance < MODE_RADIUS * toy2d.EIGHT_GAUSSIANS_STD
    counts = torch.bincount(nearest[on], minlength=8)
    return {
        "modes": int((counts >= MODE_FRACTION * len(x)).sum()),
        "on_mode": float(on.float().mean()),
        "per_mode": counts.tolist(),
    }


def toys2_evaluate(
    cfg,
    density: tuple[Callable[[Tensor], Tensor] | None, str],
    net: nn.Module,
    sample: Callable[[int, torch.Generator], Tensor],
    data: dict,
) -> dict:
    """Exact NLL and KL(data ‖ model) on the test split (``density``: log density, label), MMD
    of ``toys2_samples`` samples against fresh data, their wall time and net rows per sample,
    and the mode coverage (eight gaussians)."""
    log_density, label = density
    out: dict = {"density": label}
    if log_density is not None:
        exact = metrics.exact_2d(
            log_density,
            TOYS2_BOX,
            TOYS2_GRID,
            test_points=data["test"],
            data_log_prob=data["log_prob"],
        )
        out |= {"nll": float(exact["nll"]), "kl": float(exact["kl"])}
    counter = NetCounter(net)
    with Section("sample") as section:
        x = sample(cfg.toys2_samples, torch.Generator().manual_seed(SEED)).detach()
    counter.handle.remove()
    out |= section.record() | {"net_rows_per_sample": counter.rows / cfg.toys2_samples}
    out["finite"] = bool(torch.isfinite(x).all())
    if out["finite"]:
        out["mmd"] = float(metrics.mmd(x, data["fresh"], data["bandwidths"]))
        if data["toy"] == "eight_gaussians":
            out["coverage"] = mode_coverage(x)
    out["scatter"] = x[:1000]
    return out


def toys2_data(cfg, toy: str, overrides: list[str]) -> dict:
    """The test split, fresh data, MMD bandwidths (as :func:`toy_mmd`) and the data floors."""
    datamodule = instantiate(compose_train([*overrides, "output_dir=/unused"]).data)
    datamodule.setup("test")
    n = cfg.toys2_samples
    test = torch.cat(list(datamodule.test_dataloader()))
    reference = datamodule.sample(n, torch.Generator().manual_seed(99))
    h = (metrics.median_distance(reference) * torch.tensor(metrics.BANDWIDTH_SCALES)).tolist()
    fresh = datamodule.sample(n, torch.Generator().manual_seed(100))
    floors = [
        float(metrics.mmd(datamodule.sample(n, torch.Generator().manual_seed(200 + r)), fresh, h))
        for r in range(5)
    ]
    data = {
        "toy": toy,
        "test": test,
        "fresh": fresh,
        "bandwidths": h,
        "log_prob": datamodule.log_prob,
        "floor": {
            "nll": float(-datamodule.log_prob(test).mean()),
            "mmd": mean_se(floors),
            "data": reference[:1000],
        },
    }
    if toy == "eight_gaussians":
        data["floor"]["coverage"] = mode_coverage(reference)
    return data


# TorchEBM (https://github.com/soran-ghaderi/torchebm), the closest torch peer: the same
# EnergyMLP, toy, batches, Adam, clipping, energy_l2 and matched Langevin; its own PCD.


def torchebm_run(cfg, toy: str, overrides: list[str], data: dict) -> dict:
    """PCD-20 by ``torchebm.losses.ContrastiveDivergence(persistent=True)`` with
    ``LangevinDynamics(step_size=0.01, noise_scale=1)`` (x − 0.01∇E + √0.02 ξ: the package's
    ULA at T = 1); buffer of 10 000 states filled uniformly on the noise box (TorchEBM's own
    fill is N(0, 0.01²)), no re-initialisation (TorchEBM's ``new_sample_ratio`` jitters 5% of
    the starts by 0.01 instead). Sampling: 500 Langevin steps from uniform noise on the box."""
    try:
        import torchebm
        from torchebm.core import BaseModel
        from torchebm.losses import ContrastiveDivergence
        from torchebm.samplers import LangevinDynamics
    except ImportError as error:
        return {"error": f"not installed ({error})"}
    run = compose_train([*overrides, "output_dir=/unused"])
    datamodule = instantiate(run.data)
    datamodule.setup("fit")
    box = tuple(run.model.noise_range)

    class Energy(BaseModel):
        def __init__(self):
            super().__init__()
            self.net = instantiate(run.model.net)(data_shape=(2,))

        def forward(self, x: Tensor) -> Tensor:
            return self.net(x)

    torch.manual_seed(SEED)
    energy = Energy()
    langevin = LangevinDynamics(energy, step_size=LANGEVIN_STEP, noise_scale=1.0)
    cd = ContrastiveDivergence(
        energy,
        langevin,
        k_steps=run.model.num_steps,
        persistent=True,
        buffer_size=run.model.buffer_size,
        energy_reg_weight=run.model.energy_l2,
    )
    generator = torch.Generator().manual_seed(SEED)
    cd.initialize_buffer((2,), generator=generator)
    cd.replay_buffer.uniform_(*box, generator=generator)
    optimizer = torch.optim.Adam(energy.parameters(), lr=run.model.lr)
    steps = 0
    with Section("torchebm fit") as section:
        while steps < cfg.toys2_steps:
            for batch in datamodule.train_dataloader():
                loss, _ = cd(batch, generator=generator)
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(energy.parameters(), run.trainer.gradient_clip_val)
                optimizer.step()
                steps += 1
                if steps == cfg.toys2_steps:
                    break
    energy.eval()

    def sample(n: int, gen: torch.Generator) -> Tensor:
        x0 = torch.empty(n, 2).uniform_(*box, generator=gen)
        return langevin.sample(x=x0, n_steps=run.model.num_sample_steps, generator=gen)

    counter = NetCounter(energy.net)
    cd(next(iter(datamodule.train_dataloader())), generator=generator)
    counter.handle.remove()
    rows = counter.rows / run.data.batch_size
    out = toys2_evaluate(cfg, (lambda x: -energy(x), "−E(x)"), energy.net, sample, data)
    return {
        "version": torchebm.__version__,
        "fit_s": section.wall,
        "steps": steps,
        "net_rows_per_datum_step": rows,
        "train": {k: v for k, v in section.record().items() if k != "wall_s"},
        **out,
    }


def training_rows(model, net: nn.Module, batch: Tensor) -> float:
    """Net rows per datum of one ``model.loss(batch)`` (the chains' gradient evaluations plus
    the loss's own energies)."""
    counter = NetCounter(net)
    torch.manual_seed(SEED)
    model.loss(batch)
    counter.handle.remove()
    return counter.rows / len(batch)


def toys2_model(cfg, name: str, data: dict, batch: Tensor) -> dict:
    """Load ``work_dir/name``'s final weights and evaluate them (:func:`toys2_evaluate`)."""
    model = checkpoint(cfg, name)
    model.eval()
    net = model.energy if isinstance(model, RecoveryLikelihood) else model.net

    def sample(n: int, generator: torch.Generator) -> Tensor:
        return model.sample(n, generator=generator)

    out = toys2_evaluate(cfg, model_log_density(model), net, sample, data)
    out["net_rows_per_datum_step"] = training_rows(model, net, batch)
    return out


def toys2(cfg) -> dict:
    """Train every model of :func:`toys2_runs` (and TorchEBM) on both toys; evaluate them."""
    res: dict = {}
    for toy in TOYS2:
        plan = toys2_runs(cfg, toy)
        data = toys2_data(cfg, toy, plan["ebm_ula"][1])
        batch = data["test"][:256]
        models: dict = {}
        for name, (label, overrides) in plan.items():
            run = f"toys2_{toy}_{name}"
            record = train_run(cfg, run, overrides)
            models[name] = {"label": label, "fit": record, **toys2_model(cfg, run, data, batch)}
            log(f"{toy}: {name}: {_toys2_summary(models[name])}")
        log(f"{toy}: TorchEBM")
        models["torchebm"] = {
            "label": "TorchEBM PCD-20, `LangevinDynamics` (same net, toy, optimizer)",
            **torchebm_run(cfg, toy, plan["ebm_ula"][1], data),
        }
        log(f"{toy}: torchebm: {_toys2_summary(models['torchebm'])}")
        res[toy] = {"floor": data["floor"], "models": models}
    return res


def _toys2_summary(rec: dict) -> str:
    if "error" in rec:
        return rec["error"]
    parts = [f"{k} {rec[k]:.3g}" for k in ("nll", "kl", "mmd") if k in rec]
    if "coverage" in rec:
        parts.append(f"modes {rec['coverage']['modes']}/8")
    return ", ".join(parts + [f"sample {rec['wall_s']:.1f} s"])


def toys2_picture(res: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = ["data", *res[TOYS2[0]]["models"]]
    fig, axes = plt.subplots(
        len(res), len(columns), figsize=(2.4 * len(columns), 2.5 * len(res)), squeeze=False
    )
    for row, (toy, toy_res) in zip(axes, res.items(), strict=True):
        for ax, column in zip(row, columns, strict=True):
            rec = toy_res["floor"] if column == "data" else toy_res["models"][column]
            ax.set_xlim(*TOYS2_BOX)
            ax.set_ylim(*TOYS2_BOX)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{toy.replace('_', ' ')}\n{column}", fontsize=8)
            xy = rec.get("data" if column == "data" else "scatter")
            if xy is not None and bool(torch.isfinite(xy).all()):
                ax.scatter(xy[:, 0], xy[:, 1], s=1, alpha=0.5, lw=0)
    return save_figure(fig, path, dpi=90)


def toys2_report(meta: dict, res: dict, rendered_again: bool = False) -> str:
    cfg = SimpleNamespace(**meta)
    lines = [
        "## Issue 11: EBMs and score models on two 2-D toys (exact NLL, KL, MMD, modes)",
        "",
        f"- date: {cfg.date}",
        f"- command: `{cfg.command}`",
        f"- machine: {cfg.machine}; device `cpu`",
        f"- {cfg.versions}; TorchEBM {cfg.torchebm}",
        f"- load average (1, 5, 15 min) at start: {cfg.load_start}; at the end: {cfg.load_end}; "
        "other processes may share this machine",
        f"- work dir `{cfg.work_dir}`"
        + (" (**--skip-train**: models trained by an earlier run)" if cfg.skip_train else ""),
        "",
    ]
    if rendered_again:
        lines.insert(-1, "- rendered again from that run's `toys2/results.json` (`--report-only`)")
    if cfg.quick:
        lines += ["**Quick smoke run: tiny settings, not for comparison.**", ""]
    lines += [
        f"Every model: **{cfg.toys2_steps} training steps** (batch 256, Adam, gradient clip 1; "
        "`train.train` on the experiment config with `data=<toy> trainer.max_steps="
        f"{cfg.toys2_steps}`), then evaluated with its weights at the end of training (EMA "
        "weights where the experiment has the EMA: recovery likelihood, NCSN). EBMs: "
        "`experiment=ebm_toy` "
        "(MLP energy 3×128, PCD with a 10 000-state buffer, T = 1, ε = 0.01) with negatives at "
        "equal gradient evaluations: ULA 20 steps, MALA 20 steps (ε = 0.01, not adapted), HMC "
        "4 iterations × 5 leapfrog steps (step √(2ε) = 0.141, unit mass: MALA with ε is "
        "one-step HMC with that step; neither adapted); `sample()`: 500 ULA/MALA steps "
        "or 100 HMC iterations (500 gradients) from uniform noise on [-4, 4]². Recovery "
        "likelihood: `experiment=recovery_likelihood_toy`. NCSN: `experiment=ncsn_toy "
        "model.parametrization=energy` (an energy, so it has a density).",
        "",
        f"*NLL*: exact test NLL (nats, the 2000-point test split) of the model's unnormalised "
        f"log density normalised on a {TOYS2_GRID}² grid of [{TOYS2_BOX[0]:g}, "
        f"{TOYS2_BOX[1]:g}]² (`genmcmc.metrics.exact_2d`); *KL*: KL(data ‖ model) by quadrature "
        "on the same grid with the toy's exact log density; the floor row is the data's own "
        "NLL (its entropy estimate) and KL 0. Densities: EBM and TorchEBM −E/T; NCSN −E(x, "
        "σ_min); recovery likelihood its level-0 EBM f_θ(a₁x, 0) — Gao et al.'s marginal "
        "model of y₀ = a₁x₀, trained only through the conditionals p(y₀ | x₁), so a rougher "
        "density than the samples it produces. "
        f"*MMD²*: unbiased, {cfg.toys2_samples} samples (generator seed {SEED}) against "
        f"{cfg.toys2_samples} fresh data, bandwidths as section 4; floor: 5 fresh data sets "
        f"against the same fresh data (mean ± se). *modes*: eight-gaussians modes holding ≥ "
        f"{MODE_FRACTION:.0%} of the samples within {MODE_RADIUS:g} sd of their centre "
        "(*on-mode*: the fraction of all samples within that distance of a centre). *grads/"
        "step*: net rows per datum of one training loss (EBMs: the chain's gradients + 2 for "
        "the loss's energies; recovery likelihood the same with 30 steps; NCSN one "
        "double-backward DSM evaluation). *accept*: the MH acceptance of the last training "
        "step's chains. *grads/sample*: net rows per sample of `sample()`.",
        "",
        "| toy | model | fit s | s/step | grads/step | accept | NLL | KL | MMD² (×1e-3) | modes "
        "| on-mode | sample s (per 2000) | grads/sample | load | others |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    per = 2000 / cfg.toys2_samples
    for toy, toy_res in res.items():
        floor = toy_res["floor"]
        cov = floor.get("coverage")
        lines.append(
            f"| {toy} | data (floor) | - | - | - | - | {floor['nll']:.3f} | 0 | "
            f"{1e3 * floor['mmd']['mean']:.3f} ± {1e3 * floor['mmd']['se']:.3f} | "
            + (f"{cov['modes']}/8 | {cov['on_mode']:.3f}" if cov else "- | -")
            + " | - | - | | |"
        )
        for name, rec in toy_res["models"].items():
            if "error" in rec:
                lines.append(f"| {toy} | {name}: TorchEBM {rec['error']} |" + " |" * 13)
                continue
            fit = rec["fit"] if "fit" in rec else {**rec, **rec["train"]}
            cov = rec.get("coverage")
            accept = rec.get("fit", {}).get("metrics", {}).get("train/accept_rate")
            mmd = rec.get("mmd", math.nan)
            mmd = f"{1e3 * mmd:.3f}" if math.isfinite(mmd) else "non-finite (samples diverged)"
            lines.append(
                f"| {toy} | {name}: {rec['label']} | {fit['fit_s']:.1f} | "
                f"{fit['fit_s'] / fit['steps']:.3f} | {rec['net_rows_per_datum_step']:.0f} | "
                f"{fmt(accept, 3)} | {fmt(rec.get('nll'), 3)} | {fmt(rec.get('kl'), 3)} | {mmd} | "
                + (f"{cov['modes']}/8 | {cov['on_mode']:.3f}" if cov else "- | -")
                + f" | {per * rec['wall_s']:.2f} | {rec['net_rows_per_sample']:.0f} | "
                f"{load_cell(rec)} |"
            )
    lines += [
        "",
        "*fit s*: `trainer.fit` wall time (validation every 5 epochs included; TorchEBM: its "
        "bare loop); *load*/*others* of the sampling section as above. "
        + (f"Scatter plots: `{cfg.toys2_png}`. " if cfg.toys2_png else "")
        + f"Section total {cfg.total_s:.0f} s.",
    ]
    return "\n".join(lines)


# --- digits2: issue 11's score models and EBM on the digits, against DDPM at the same budget ---

DIGITS2_STEPS = 1500  # training steps of every model: the default run's 125 epochs × 12 batches
LATENT = ["model.likelihood=gaussian", "data.dequantize=true"]  # a density: bits/dim
DIGITS2_RUNS = {  # name: (label, overrides of configs/train.yaml)
    "ddpm": ("DDPM (`python train.py`)", []),
    "vdm": ("VDM (`experiment=vdm_digits`)", ["experiment=vdm_digits"]),
    "vae": ("VAE (`experiment=vae_digits`, Gaussian decoder)", ["experiment=vae_digits", *LATENT]),
    "hvae": (
        "HVAE (`experiment=hvae_digits`, Gaussian decoder)",
        ["experiment=hvae_digits", *LATENT],
    ),
    "ncsn": ("NCSN (`experiment=ncsn_digits`)", ["experiment=ncsn_digits"]),
    "sde": ("score SDE, VE (`experiment=sde_digits`)", ["experiment=sde_digits"]),
    "ebm": ("EBM (`experiment=ebm_digits`)", ["experiment=ebm_digits"]),
}


def digits2_samplers(cfg) -> list[tuple[str, str, str, list[str] | None, int]]:
    """(run, name, label, sampler overrides or None for the checkpoint's own, seeds)."""
    seeds = 1 if cfg.quick else 3
    pc = ["diffusion_sampler.num_steps=20"] if cfg.quick else []
    return [
        ("ddpm", "ddim50", "`DDIM(50, eta=0)`", ["diffusion_sampler=ddim"], seeds),
        (
            "vdm",
            "ddim100",
            "`DDIM(100, eta=0)`",
            ["diffusion_sampler=ddim", "diffusion_sampler.num_steps=100"],
            seeds,
        ),
        ("vae", "prior", "decoder mean at z ~ N(0, I)", None, seeds),
        ("hvae", "prior", "decoder mean at z ~ p(z)", None, seeds),
        (
            "ncsn",
            "al_T5",
            "annealed Langevin, 24 levels × 5 steps, step 1.2e-5",
            ["sampler.steps_per_level=5", "sampler.step_size=1.2e-5"],
            seeds,
        ),
        (  # explicit: checkpoints trained before T = 20 became the default carry T = 5
            "ncsn",
            "al_T20",
            "annealed Langevin, 24 levels × 20 steps, step 5e-6 (the experiment's)",
            ["sampler.steps_per_level=20", "sampler.step_size=5e-6"],
            1,
        ),
        ("sde", "pc", "PC: reverse diffusion + 1 ULA step, 200 levels, snr 0.16", pc or None, 1),
        (
            "sde",
            "ode_heun50",
            "probability-flow ODE, Heun, 50 steps",
            ["diffusion_sampler=ode"],
            seeds,
        ),
        ("ebm", "noise200", "200 ULA steps from noise (the experiment's `sample()`)", None, 1),
        ("ebm", "buffer200", "200 ULA steps from the replay buffer", None, 1),
    ]


def digits2(cfg) -> dict:
    """Train every run for ``DIGITS2_STEPS`` steps; test bits/dim where a model has a bound,
    FD and time per image of each sampler."""
    budget = [f"trainer.max_epochs={2 if cfg.quick else DIGITS2_STEPS // 12}"]
    budget += ["trainer.check_val_every_n_epoch=1"] if cfg.quick else []
    plan = {k: [*over, *budget] for k, (_, over) in DIGITS2_RUNS.items()}
    res: dict = {"train": {k: train_run(cfg, f"digits2_{k}", v) for k, v in plan.items()}}
    res["bpd"] = {
        "ddpm": ddpm_test_bound(cfg, plan["ddpm"], "digits2_ddpm"),
        "vdm": vdm_bpd(cfg, plan["vdm"], "digits2_vdm"),
        **{k: latent_bpd(cfg, f"digits2_{k}", plan[k]) for k in ("vae", "hvae")},
    }
    n = cfg.num_fd_samples
    train_images = load_digits("train")[0].float() / 16
    res["floor"] = metrics.digits_frechet_distance(train_images[:n])
    res["samplers"], grids = {}, {"data (train split)": train_images[:64]}
    for run, name, label, overrides, num_seeds in digits2_samplers(cfg):
        model = checkpoint(cfg, f"digits2_{run}")
        if overrides is None:
            sampler = model.sampler
        else:
            sampler = sampler_from_config([*plan[run], *overrides], model.sampler_group)
        if name == "buffer200":
            model.sample_init = "buffer"
        data_range = model.run_config["data_info"]["data_range"]
        fds, first = [], None
        for seed in range(SEED, SEED + num_seeds):
            log(f"digits2: {n} samples, {run} {name}, seed {seed}")
            x, rec = draw(model, sampler, n, seed)
            unit = to_unit_range(x, data_range)
            fds.append(metrics.digits_frechet_distance(unit))
            if first is None:
                first = {
                    **rec,
                    "fd_requantised": metrics.digits_frechet_distance((unit * 16).round() / 16),
                }
                grids[f"{run} {name}"] = unit[:64]
        res["samplers"][f"{run}/{name}"] = {
            "label": label,
            "run": run,
            "fds": fds,
            "fd": mean_se(fds),
            **first,
        }
        log(f"digits2: {run} {name}: FD {fds}, {first['wall_s']:.1f} s for seed {SEED}")
    res["grids"] = grids
    return res


def digits2_report(meta: dict, res: dict, rendered_again: bool = False) -> str:
    cfg = SimpleNamespace(**meta)
    lines = [
        "## Every model family on the digits at the default run's budget (issues 11 and 12)",
        "",
        f"- date: {cfg.date}",
        f"- command: `{cfg.command}`",
        f"- machine: {cfg.machine}; device `cpu`",
        f"- {cfg.versions}",
        f"- load average (1, 5, 15 min) at start: {cfg.load_start}; at the end: {cfg.load_end}; "
        "other processes may share this machine",
        f"- work dir `{cfg.work_dir}`"
        + (" (**--skip-train**: models trained by an earlier run)" if cfg.skip_train else ""),
        "",
    ]
    if rendered_again:
        lines.insert(
            -1, "- rendered again from that run's `digits2/results.json` (`--report-only`)"
        )
    if cfg.quick:
        lines += ["**Quick smoke run: tiny settings, not for comparison.**", ""]
    lines += [
        "Every model is trained by `train.train` for the same number of Adam steps (batch 128, "
        "125 epochs of 12 batches = 1500 steps: the default run's budget; the experiments' "
        "own epochs are overridden), with its experiment's EMA (0.995; VAE and HVAE 0.99; "
        "none for the EBM), then sampled from its `last.ckpt`. One training step costs "
        "different work: DDPM, VDM, NCSN and the score SDE one network evaluation per datum "
        "(plus its backward), the VAEs one encoder and decoder pass, the EBM 40 ULA steps of "
        "its conv energy plus the loss. *test bpd*: bits/dim on the test split of a bound on "
        "the 17 grey levels' −log₂ P — DDPM's variational bound with the discretized decoder, "
        "the VDM's continuous-time bound with its discrete decoder, the VAEs' IWAE (k = "
        f"{cfg.iwae_k}) and ELBO bounds of a Gaussian decoder on dequantised digits, as in "
        "the generative block; uniform levels: log₂ 17 = 4.087.",
        "",
        "| model | fit s | s/step | final val/loss | test bpd |",
        "|---|---|---|---|---|",
    ]
    for run, (label, _) in DIGITS2_RUNS.items():
        rec, bpd = res["train"][run], res.get("bpd", {}).get(run)
        val = rec.get("metrics", {}).get("val/loss")
        if bpd is None:
            bpd_cell = "—"
        elif "iwae_bpd" in bpd:
            bpd_cell = f"{bpd['iwae_bpd']:.3f} (IWAE), {bpd['elbo_bpd']:.3f} (ELBO)"
        else:
            bpd_cell = f"{bpd['mean']:.3f} ± {bpd['se']:.3f}"
        flag = " **disturbed**" if rec.get("disturbed") else ""
        lines.append(
            f"| {label} | {rec['fit_s']:.1f}{flag} | {rec['fit_s'] / rec['steps']:.3f} | "
            f"{fmt(val, 4)} | {bpd_cell} |"
        )
    lines += [
        "",
        f"N = {cfg.num_fd_samples} samples per sampler and seed (generator seeds {SEED}, "
        f"{SEED + 1}, …); *FD*: `genmcmc.metrics.digits_frechet_distance` against the test "
        f"split, mean ± se over the seeds run (*seeds*); data floor (the first "
        f"{cfg.num_fd_samples} train images against the test split): **{res['floor']:.2f}**. "
        "*requantised*: seed 0's FD after rounding to the 17 grey levels. *net rows/image*: "
        "network evaluations per image (the EBM's each with a backward for ∇E); *ms/image*: "
        "wall time of seed 0 per image.",
        "",
        "| model | sampler | net rows/image | ms/image | FD | seeds | FD requantised "
        "| FD / floor | load | others |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for rec in res["samplers"].values():
        fd = rec["fd"]
        spread = f" ± {fd['se']:.2f}" if fd["n"] > 1 else ""
        lines.append(
            f"| {DIGITS2_RUNS[rec['run']][0]} | {rec['label']} | {rec['net_rows_per_sample']:.0f} "
            f"| {1e3 * rec['wall_s'] / cfg.num_fd_samples:.1f} | {fd['mean']:.2f}{spread} | "
            f"{', '.join(f'{v:.2f}' for v in rec['fds'])} | {rec['fd_requantised']:.2f} | "
            f"{fd['mean'] / res['floor']:.2f} | {load_cell(rec)} |"
        )
    lines += [
        "",
        (f"Sample grids: `{cfg.digits2_png}`. " if cfg.digits2_png else "")
        + f"Section total {cfg.total_s:.0f} s.",
    ]
    return "\n".join(lines)


def run_digits2(cfg, command: str, output: str | None) -> None:
    """The ``digits2`` block (issue 11), its results in ``work_dir/digits2/results.json``."""
    began, load = time.perf_counter(), loadavg()
    log(f"digits2: start; load average {load}")
    metrics.digits_classifier()  # trained once and cached (outside every timed section)
    res = digits2(cfg)
    fds = {k.replace("/", " "): v["fd"]["mean"] for k, v in res["samplers"].items()}
    title = "The 8×8 digits after 1500 training steps: the first 64 samples (seed 0)"
    log(f"wrote {digits_picture(res.pop('grids'), fds, cfg.digits2_png, title)}")
    meta = {
        **run_meta(cfg, command, began, load),
        "digits2_png": None if cfg.quick else str(_rel(cfg.digits2_png)),
    }
    meta = json.loads(json.dumps(meta, default=str))
    path = cfg.work_dir / RESULT_FILES["digits2"][0]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"meta": meta, **res}, indent=2, default=str) + "\n")
    block = digits2_report(meta, res)
    print(block)
    if output:
        write_block(Path(output), "digits2", block)
        log(f"wrote the digits2 block of {output}")


# --- main -------------------------------------------------------------------------------------


def runs(cfg) -> dict[str, list[str]]:
    """The training runs: name -> overrides of configs/train.yaml."""
    quick = QUICK_DIGITS if cfg.quick else []
    latent = ["model.likelihood=gaussian", "data.dequantize=true"]
    latent_quick = [*quick, "model.eval_iwae_samples=10"] if cfg.quick else []
    toy_quick = [*QUICK_TOY, *QUICK_T] if cfg.quick else []
    out = {
        "ddpm_digits": [*quick, *(QUICK_T if cfg.quick else [])],  # python train.py defaults
        "vae_digits": ["experiment=vae_digits", *latent, *latent_quick],
        "hvae_digits": ["experiment=hvae_digits", *latent, *latent_quick],
        "ddpm_two_moons": ["experiment=ddpm_two_moons", *toy_quick],
        "ddpm_eight_gaussians": ["experiment=ddpm_two_moons", "data=eight_gaussians", *toy_quick],
    }
    if cfg.vdm_epochs > 0:
        out["vdm_digits"] = [
            "experiment=vdm_digits",
            f"trainer.max_epochs={cfg.vdm_epochs}",
            *(["trainer.check_val_every_n_epoch=1"] if cfg.quick else []),
        ]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="smoke run (tiny settings)")
    parser.add_argument(
        "--only",
        choices=SECTIONS,
        help="run one block: generative (sections 1-4), toys2 or digits2 (issue 11); default all",
    )
    parser.add_argument(
        "--output", help="report file (default benchmarks/RESULTS.md; --quick: none)"
    )
    parser.add_argument(
        "--work-dir", default="/tmp/genmcmc_bench", help="run folders (default %(default)s)"
    )
    parser.add_argument(
        "--skip-train", action="store_true", help="reuse the checkpoints in --work-dir"
    )
    parser.add_argument(
        "--vdm-epochs",
        type=int,
        help=f"epochs of the VDM run (default {VDM_EPOCHS}, --quick 1; 0 skips the VDM)",
    )
    parser.add_argument(
        "--pc-mala", action="store_true", help="also PC with MALA (digits: ~2x ancestral's time)"
    )
    parser.add_argument(
        "--ancestral-seeds",
        type=int,
        default=1,
        help="ancestral seeds on digits for the DDIM-50 goal (default 1; ~8 min each)",
    )
    parser.add_argument(
        "--toys2-steps",
        type=int,
        help=f"training steps of every toys2 model (default {TOYS2_STEPS[0]}, --quick "
        f"{TOYS2_STEPS[1]})",
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="render the report again from --work-dir/results.json (no training or sampling)",
    )
    args = parser.parse_args(argv)
    output = args.output or (None if args.quick else str(ROOT / "benchmarks" / "RESULTS.md"))
    sections = SECTIONS if args.only is None else (args.only,)
    settings = {k: v[1 if args.quick else 0] for k, v in SETTINGS.items()}
    work_dir = Path(args.work_dir).resolve()
    pictures = work_dir if args.quick else ROOT / "docs" / "img"
    cfg = SimpleNamespace(
        quick=args.quick,
        skip_train=args.skip_train,
        work_dir=work_dir,
        vdm_epochs=args.vdm_epochs
        if args.vdm_epochs is not None
        else (1 if args.quick else VDM_EPOCHS),
        pc_mala=args.pc_mala,
        ancestral_seeds=args.ancestral_seeds,
        digits_png=pictures / "ddpm_digits_samplers.png",
        toys_png=pictures / "ddpm_toys.png",
        toys2_png=pictures / "ebm_score_toys.png",
        digits2_png=pictures / "score_ebm_digits.png",
        toys2_steps=args.toys2_steps or TOYS2_STEPS[1 if args.quick else 0],
        toys2_samples=TOYS2_SAMPLES[1 if args.quick else 0],
        **settings,
    )
    if args.report_only:
        for section, (results, render) in RESULT_FILES.items():
            if section not in sections:
                continue
            saved = json.loads((work_dir / results).read_text())
            block = render(saved.pop("meta"), saved, rendered_again=True)
            print(block)
            if output:
                write_block(Path(output), section, block)
                log(f"wrote the {section} block of {output}")
        return 0
    torch.set_num_threads(THREADS)
    torch.set_default_dtype(torch.float32)
    work_dir.mkdir(parents=True, exist_ok=True)
    command = " ".join(
        ["python benchmarks/generative.py", *(sys.argv[1:] if argv is None else argv)]
    )
    if "generative" in sections:
        generative(cfg, command, output)
    if "toys2" in sections:
        run_toys2(cfg, command, output)
    if "digits2" in sections:
        run_digits2(cfg, command, output)
    return 0


def generative(cfg, command: str, output: str | None) -> None:
    """Sections 1-4: the ``generative`` block."""
    began, load = time.perf_counter(), loadavg()
    log(f"start; load average {load}; work dir {cfg.work_dir}")
    metrics.digits_classifier()  # trained once and cached (outside every timed section)

    plan = runs(cfg)
    res: dict = {"train": {}}
    for name, overrides in plan.items():
        res["train"][name] = train_run(cfg, name, overrides)

    res["digits"] = ddpm_digits(cfg, plan["ddpm_digits"])
    fds = {k: v["fd"] for k, v in res["digits"]["samplers"].items() if "fd" in v}
    log(f"wrote {digits_picture(res['digits'].pop('grids'), fds, cfg.digits_png)}")
    res["ddpm_bound"] = ddpm_test_bound(cfg, plan["ddpm_digits"])
    log(f"DDPM test bpd {res['ddpm_bound']['mean']:.3f} ± {res['ddpm_bound']['se']:.3f}")
    res["vae"] = latent_bpd(cfg, "vae_digits", plan["vae_digits"])
    res["hvae"] = latent_bpd(cfg, "hvae_digits", plan["hvae_digits"])
    log(f"VAE test bpd {res['vae']}; HVAE {res['hvae']}")
    if "vdm_digits" in plan:
        res["vdm"] = vdm_bpd(cfg, plan["vdm_digits"])
        log(f"VDM test bpd {res['vdm']['mean']:.3f} ± {res['vdm']['se']:.3f}")
    res["toys"] = {
        name: toy_mmd(cfg, name, plan[name]) for name in ("ddpm_two_moons", "ddpm_eight_gaussians")
    }
    log(f"wrote {toys_picture(res['toys'], cfg.toys_png)}")
    for toy in res["toys"].values():
        toy.pop("scatter")
    meta = run_meta(cfg, command, began, load)
    saved = {"meta": meta, **res}
    (cfg.work_dir / "results.json").write_text(json.dumps(saved, indent=2, default=str) + "\n")

    block = report(json.loads(json.dumps(meta, default=str)), res)
    print(block)
    if output:
        write_block(Path(output), "generative", block)
        log(f"wrote the generative block of {output}")


def run_toys2(cfg, command: str, output: str | None) -> None:
    """The ``toys2`` block (issue 11), its results in ``work_dir/toys2/results.json``."""
    began, load = time.perf_counter(), loadavg()
    log(f"toys2: start; load average {load}; {cfg.toys2_steps} steps per model")
    res = toys2(cfg)
    if not cfg.quick:
        log(f"wrote {toys2_picture(res, cfg.toys2_png)}")
    for toy in res.values():
        toy["floor"].pop("data")
        for rec in toy["models"].values():
            rec.pop("scatter", None)
    try:
        import torchebm

        peer = torchebm.__version__
    except ImportError as error:
        peer = f"not installed ({error})"
    meta = {
        **run_meta(cfg, command, began, load),
        "torchebm": peer,
        "toys2_steps": cfg.toys2_steps,
        "toys2_samples": cfg.toys2_samples,
        "toys2_png": None if cfg.quick else str(_rel(cfg.toys2_png)),
    }
    meta = json.loads(json.dumps(meta, default=str))
    path = cfg.work_dir / RESULT_FILES["toys2"][0]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"meta": meta, **res}, indent=2, default=str) + "\n")
    block = toys2_report(meta, res)
    print(block)
    if output:
        write_block(Path(output), "toys2", block)
        log(f"wrote the toys2 block of {output}")


SECTIONS = ("generative", "toys2", "digits2")
RESULT_FILES = {  # block -> (results file under --work-dir, its renderer)
    "generative": ("results.json", report),
    "toys2": ("toys2/results.json", toys2_report),
    "digits2": ("digits2/results.json", digits2_report),
}


if __name__ == "__main__":
    sys.exit(main())
