"""The loops around one network (issue 12): the package's DDPM samplers against diffusers'
schedulers, and its Lightning training against a bare PyTorch loop, on the CPU.

    python benchmarks/loops.py                  # both parts (~30 min on 2 free cores)
    python benchmarks/loops.py --lightning-run /tmp/genmcmc_bench/digits2_ddpm  # reuse it
    python benchmarks/loops.py --only sampling --ckpt .../last.ckpt  # keeps the training part
    python benchmarks/loops.py --quick          # smoke run (~2 min), prints only

1. ``training``: the default run (``python train.py``: DDPM on the digits, 1500 Adam steps,
   EMA, validation every 10 epochs; the progress bar and model summary off, as in every
   benchmark run) through ``genmcmc.runs.train`` (or the record of the same run made by
   ``generative.py --only digits2``, ``--lightning-run``), against a bare loop with
   the identical network, data loader, batch size, optimizer, gradient clipping and EMA
   (``torch.optim.swa_utils.AveragedModel``, as Lightning's ``EMAWeightAveraging``), trained
   for the same wall time as the whole default run. Training images/s of both (validation
   excluded; the goal is a ratio >= 0.9x), the cost of each part of one step measured alone,
   and the digits Fréchet distance (DDIM-50, N = 1437, 3 seeds) of both EMA models.
2. ``sampling``: from the default run's checkpoint, ``Ancestral()`` (1000 steps) and
   ``DDIM(50)`` against diffusers' ``DDPMScheduler`` / ``DDIMScheduler`` loops driving the
   same ``model.predict_eps``, from the same generator: best-of-repeats wall time, the two
   interleaved (goal: diffusers' time / ours >= 1.0), and the largest difference between the
   two samples (the correctness cross-check). diffusers' DDIM takes its previous step as
   ``t - T // steps``, so both DDIMs run on its ``timestep_spacing="trailing"`` steps 999,
   979, …, 19 (the package's own default spacing, diffusers' ``"linspace"``, is not what
   diffusers' DDIM step assumes). The same two loops are timed again with the network
   replaced by zeros: what each loop adds around the network.

Threads: ``torch.set_num_threads(2)``, ``OMP_WAIT_POLICY=PASSIVE`` (see generative.py).
Only the block between ``<!-- BEGIN loops -->`` and ``<!-- END loops -->`` of the report file
is written.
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
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402

import lightning as L  # noqa: E402
import torch  # noqa: E402
from generative import COMMON, FitClock, compose_train  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from report import ROOT, Section, git_revision, load_cell, loadavg, machine, write_block  # noqa: E402
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn  # noqa: E402

from genmcmc import metrics, runs  # noqa: E402
from genmcmc.models import load_checkpoint  # noqa: E402
from genmcmc.models.diffusion_samplers import DDIM, Ancestral  # noqa: E402
from genmcmc.runs import to_unit_range  # noqa: E402

SEED = 0
DEFAULT_EPOCHS = 125  # configs/trainer/cpu.yaml: the default run's 1500 steps
FD_SEEDS = (0, 1, 2)
SETTINGS = {  # name: (full run, --quick)
    "max_epochs": (None, 2),  # None: the default run's own 125 epochs
    "num_fd_samples": (1437, 64),
    "batch_sizes": ((64, 1024), (16,)),
    "repeats": (4, 1),  # interleaved: diffusers, package, package, diffusers
    "ancestral_steps": (None, 20),  # None: all 1000; --quick samples a 20-step process
    "ddim_steps": (50, 10),
    "part_steps": (30, 5),
    "loop_repeats": (10, 2),  # the loops alone (network replaced by zeros): ms per call
}


def log(message: str) -> None:
    print(f"[loops bench {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


# --- 1. training: Lightning against a bare loop ---------------------------------------------


def default_run(cfg) -> tuple[dict, object]:
    """``python train.py`` in-process (``runs.train`` is what it calls) with a ``FitClock``,
    or the record (``bench.json``) of a run ``generative.py`` made (``--lightning-run``)."""
    if cfg.lightning_run is not None:
        record = json.loads((cfg.lightning_run / "bench.json").read_text())
        if record["overrides"] not in ([], [f"trainer.max_epochs={DEFAULT_EPOCHS}"]):
            raise ValueError(f"{cfg.lightning_run} is not the default run: {record['overrides']}")
        run_cfg = compose_train([*COMMON, f"output_dir={cfg.lightning_run}"])
        rec = {**record, "wall_s": record["train_call_s"], "reused": str(cfg.lightning_run)}
        rec["images_per_s"] = rec["images"] / (rec["fit_s"] - rec["val_s"])
        log(f"training: reusing the default run in {cfg.lightning_run} ({record['date']})")
        return rec, run_cfg
    out = Path(cfg.work_dir) / "default_run"
    shutil.rmtree(out, ignore_errors=True)
    overrides = [*COMMON, f"output_dir={out}", "+callbacks.fit_clock._target_=generative.FitClock"]
    if cfg.max_epochs is not None:
        overrides += [f"trainer.max_epochs={cfg.max_epochs}", "trainer.check_val_every_n_epoch=1"]
    run_cfg = compose_train(overrides)
    log("training: the default run")
    with Section("default run") as section:
        final = runs.train(run_cfg)
    clock = FitClock.last
    rec = {
        "metrics": final,
        **clock,
        "images_per_s": clock["images"] / (clock["fit_s"] - clock["val_s"]),
        **section.record(),
    }
    log(f"default run: {section.wall:.1f} s, {rec['images_per_s']:.0f} images/s")
    return rec, run_cfg


def bare_setup(run_cfg):
    """The default run's network, loader, optimizer and EMA, built from its config."""
    L.seed_everything(run_cfg.seed, workers=True)
    datamodule = instantiate(run_cfg.data)
    model = runs.build_model(run_cfg, datamodule)
    datamodule.setup("fit")
    optimizer = model.configure_optimizers()
    decay = run_cfg.callbacks.ema.decay
    ema = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)
    return model, datamodule.train_dataloader(), optimizer, ema


def bare_loop(run_cfg, wall_s: float) -> tuple[dict, object]:
    """Train for ``wall_s`` seconds: forward, backward, the trainer's norm clipping, Adam and
    the EMA update; nothing else. Returns its record and the EMA model."""
    model, loader, optimizer, ema = bare_setup(run_cfg)
    clip = run_cfg.trainer.gradient_clip_val
    model.train()
    images = steps = 0
    log(f"training: the bare loop for {wall_s:.0f} s")
    with Section("bare loop") as section:
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < wall_s:
            for x in loader:
                loss = model.loss(x)["loss"]
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
                optimizer.step()
                ema.update_parameters(model)
                images, steps = images + len(x), steps + 1
        train_s = time.perf_counter() - t0
    rec = {"images": images, "steps": steps, "train_s": train_s, **section.record()}
    rec["images_per_s"] = images / train_s
    log(f"bare loop: {steps} steps, {rec['images_per_s']:.0f} images/s")
    return rec, ema.module.eval()


def step_parts(run_cfg, num_steps: int) -> dict:
    """Mean ms of each part of a training step, each timed alone over ``num_steps`` batches."""
    model, loader, optimizer, ema = bare_setup(run_cfg)
    x = next(iter(loader))
    clip = run_cfg.trainer.gradient_clip_val

    def forward_backward():
        optimizer.zero_grad(set_to_none=True)
        model.loss(x)["loss"].backward()

    parts = {
        "data loader (one batch)": lambda: next(iter(loader)),
        "forward + backward": forward_backward,
        "gradient clipping (norm)": lambda: torch.nn.utils.clip_grad_norm_(
            model.parameters(), clip
        ),
        "Adam step": optimizer.step,
        "EMA update (AveragedModel)": lambda: ema.update_parameters(model),
    }
    forward_backward()
    out = {}
    for name, fn in parts.items():
        fn()
        t0 = time.perf_counter()
        for _ in range(num_steps):
            fn()
        out[name] = 1e3 * (time.perf_counter() - t0) / num_steps
    return out


def frechet(model, cfg) -> list[float]:
    sampler = DDIM(num_steps=50)
    fds = []
    for seed in FD_SEEDS[: 1 if cfg.quick else len(FD_SEEDS)]:
        gen = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            x = sampler.sample(model, cfg.num_fd_samples, generator=gen)
        unit = to_unit_range(x, model.run_config["data_info"]["data_range"])
        fds.append(float(metrics.digits_frechet_distance(unit)))
    return fds


def training(cfg) -> tuple[dict, Path]:
    res: dict = {}
    res["lightning"], run_cfg = default_run(cfg)
    ckpt = Path(run_cfg.output_dir) / "checkpoints" / "last.ckpt"
    res["bare"], bare_ema = bare_loop(run_cfg, res["lightning"]["wall_s"])
    res["parts_ms"] = step_parts(run_cfg, cfg.part_steps)
    log("training: Fréchet distances")
    res["fd_lightning"] = frechet(load_checkpoint(ckpt), cfg)
    res["fd_bare"] = frechet(bare_ema, cfg)
    return res, ckpt


# --- 2. sampling: the package's loops against diffusers' -------------------------------------


def diffusers_schedulers(model):
    from diffusers import DDIMScheduler, DDPMScheduler

    common = {
        "num_train_timesteps": model.num_timesteps,
        "trained_betas": model.schedule.betas.double().tolist(),
        "clip_sample": model.clip_range is not None,
        "clip_sample_range": 1.0 if model.clip_range is None else float(model.clip_range[1]),
        "prediction_type": "epsilon",
    }
    ddpm = DDPMScheduler(variance_type="fixed_small", **common)
    ddim = DDIMScheduler(set_alpha_to_one=True, timestep_spacing="trailing", **common)
    return ddpm, ddim


def diffusers_loop(model, scheduler, num_steps: int, num: int, seed: int, eta=None):
    """diffusers' loop: ``for t in scheduler.timesteps`` around the same network call."""
    gen = torch.Generator().manual_seed(seed)
    scheduler.set_timesteps(num_steps)
    alpha, sigma = model.alpha_sigma(scheduler.timesteps[:1].float())
    x = (alpha**2 + sigma**2).sqrt() * torch.randn((num, *model.data_shape), generator=gen)
    # DDIM: ε̂ recomputed from the clipped x̂₀ in the direction term, as the package does
    extra = {} if eta is None else {"eta": eta, "use_clipped_model_output": True}
    with torch.no_grad():
        for t in scheduler.timesteps:
            eps = model.predict_eps(x, t.expand(num))
            x = scheduler.step(eps, t, x, generator=gen, **extra).prev_sample
    return x


def zero_eps(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """A network that costs nothing: what is left of a sampler's time is its loop."""
    return torch.zeros_like(x)


def package_loop(model, sampler, num: int, seed: int):
    return sampler.sample(model, num, generator=torch.Generator().manual_seed(seed))


def timed_pair(repeats: int, first, second) -> tuple[tuple[float, object], tuple[float, object]]:
    """Best wall time and last result of ``repeats`` calls of each of two thunks, interleaved
    (ABBA…) so that a slow spell of a shared machine weighs on both alike."""
    best, out = [math.inf, math.inf], [None, None]
    for r in range(repeats):
        for i in (0, 1) if r % 2 == 0 else (1, 0):
            t0 = time.perf_counter()
            out[i] = (first, second)[i]()
            best[i] = min(best[i], time.perf_counter() - t0)
    return (best[0], out[0]), (best[1], out[1])


def sampling(cfg, ckpt: Path) -> dict:
    model = load_checkpoint(ckpt)
    num_steps = cfg.ancestral_steps or model.num_timesteps
    if num_steps != model.num_timesteps:  # --quick: a short sub-process of the same kind
        model.schedule = type(model.schedule)(kind="linear", num_timesteps=num_steps)
    ddpm_sched, ddim_sched = diffusers_schedulers(model)
    ddim_sched.set_timesteps(cfg.ddim_steps)
    trailing = torch.cat([ddim_sched.timesteps.float(), torch.tensor([-1.0])])
    runs_ = {
        "ancestral": (Ancestral(), ddpm_sched, num_steps, None, cfg.batch_sizes[:1]),
        "ddim": (DDIM(num_steps=cfg.ddim_steps), ddim_sched, cfg.ddim_steps, 0.0, cfg.batch_sizes),
    }
    res = {}
    for name, (ours, theirs, steps, eta, batches) in runs_.items():
        if name == "ddim":  # both DDIMs on diffusers' trailing steps
            model.sampling_times = lambda n: trailing
        for num in batches:
            log(f"sampling: {name}, batch {num}")
            loops_ = (
                partial(diffusers_loop, model, theirs, steps, num, SEED, eta),
                partial(package_loop, model, ours, num, SEED),
            )
            with Section(name) as section:
                (t_theirs, x_theirs), (t_ours, x_ours) = timed_pair(cfg.repeats, *loops_)
                model.predict_eps = zero_eps  # the loops alone, without the network
                (l_theirs, _), (l_ours, _) = timed_pair(cfg.loop_repeats, *loops_)
                del model.predict_eps
            diff = (x_ours - x_theirs).abs()
            res[f"{name}_b{num}"] = {
                "sampler": name,
                "batch": num,
                "steps": steps,
                "ours_s": t_ours,
                "diffusers_s": t_theirs,
                "ratio": t_theirs / t_ours,
                "ours_loop_s": l_ours,
                "diffusers_loop_s": l_theirs,
                "max_abs_diff": float(diff.max()),
                "frac_off_level": float((diff > 1 / 16).float().mean()),
                **section.record(),
            }
            log(f"{name} b{num}: ours {t_ours:.2f} s, diffusers {t_theirs:.2f} s")
    return res


# --- report -----------------------------------------------------------------------------------


def report(meta: dict, res: dict) -> str:
    lines = [
        "## Loops around one network: Lightning vs a bare loop, the DDPM samplers vs diffusers",
        "",
        f"`{meta['command']}` — {meta['date']}, {meta['machine']}; torch {meta['torch']}, "
        f"lightning {meta['lightning']}, diffusers {meta['diffusers']}, Python "
        f"{meta['python']}, commit {meta['commit']}; {meta['wall_s']:.0f} s in all. *load*: "
        "load average at the start → end of the section; *others*: the mean number of cores "
        "other processes used during it."
        + (f" The {meta['kept']} (`--only` keeps it)." if meta.get("kept") else ""),
        "",
    ]
    if "training" in res:
        tr = res["training"]
        lit, bare = tr["lightning"], tr["bare"]
        reused = f", run of {lit['date'][:16]} reused" if "reused" in lit else ""
        ratio = lit["images_per_s"] / bare["images_per_s"]
        fd = {k: torch.tensor(tr[f"fd_{k}"]) for k in ("lightning", "bare")}

        def fd_cell(v: torch.Tensor) -> str:
            sd = f" ± {float(v.std()):.2f} (sd)" if len(v) > 1 else ""
            return f"{float(v.mean()):.2f}{sd}"

        lines += [
            "### Training: `python train.py` against a bare PyTorch loop",
            "",
            "The bare loop: the same UNet, data loader, batch size (128), Adam (lr 1e-3), norm "
            "clipping at 1.0 and EMA (decay 0.995, `AveragedModel`), nothing else, trained for "
            "the whole default run's wall time (validation, checkpoints and the final grid "
            "included). FD: digits Fréchet distance of the EMA model's DDIM-50 samples "
            f"(N = {meta['num_fd_samples']}, seeds {list(FD_SEEDS)}).",
            "",
            "| loop | wall s | training s | steps | images/s | FD | load | others |",
            "|---|---|---|---|---|---|---|---|",
            f"| Lightning (`python train.py`{reused}) | {lit['wall_s']:.1f} | "
            f"{lit['fit_s'] - lit['val_s']:.1f} | {lit['steps']} | {lit['images_per_s']:.0f} | "
            f"{fd_cell(fd['lightning'])} | {load_cell(lit)} |",
            f"| bare loop, same wall time | {bare['wall_s']:.1f} | {bare['train_s']:.1f} | "
            f"{bare['steps']} | {bare['images_per_s']:.0f} | {fd_cell(fd['bare'])} | "
            f"{load_cell(bare)} |",
            "",
            f"**Goal: Lightning's images/s ≥ 0.9× the bare loop's. Measured: {ratio:.2f}×.** "
            f"The default run's fit took {lit['fit_s']:.1f} s, of which {lit['val_s']:.1f} s "
            f"validation; `runs.train` took {lit['wall_s']:.1f} s in all.",
            "",
            "One training step's parts, each timed alone (ms, mean over "
            f"{meta['part_steps']} calls):",
            "",
            "| part | ms |",
            "|---|---|",
            *(f"| {k} | {v:.2f} |" for k, v in tr["parts_ms"].items()),
            "",
        ]
    if "sampling" in res:
        lines += [
            "### Sampling: the package's `Ancestral` / `DDIM` against diffusers' schedulers",
            "",
            "Same network call (`model.predict_eps`), same generator and seed; best of "
            f"{meta['repeats']} runs of each, interleaved. *ratio*: diffusers' time / the "
            "package's (goal ≥ 1.0). "
            "*max |Δx|*: the largest difference between the two samples; *off a level*: the "
            "fraction of pixels that differ by more than 1/16 (one grey level in [-1, 1] is "
            "1/8). Both DDIMs run on diffusers' `trailing` steps. *loop only*: the same two "
            "loops with the network replaced by zeros (`zero_eps`), best of "
            f"{meta['loop_repeats']}: the time each loop adds around the network.",
            "",
            "| sampler | batch | steps | package s | diffusers s | ratio | loop only: package "
            "ms | diffusers ms | ratio | max abs Δx | off a level | load | others |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in res["sampling"].values():
            lines.append(
                f"| {r['sampler']} | {r['batch']} | {r['steps']} | {r['ours_s']:.3f} | "
                f"{r['diffusers_s']:.3f} | {r['ratio']:.2f} | {1e3 * r['ours_loop_s']:.1f} | "
                f"{1e3 * r['diffusers_loop_s']:.1f} | "
                f"{r['diffusers_loop_s'] / r['ours_loop_s']:.2f} | {r['max_abs_diff']:.2e} | "
                f"{r['frac_off_level']:.4f} | {load_cell(r)} |"
            )
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="smoke run; prints only")
    parser.add_argument("--only", choices=("training", "sampling"))
    parser.add_argument("--ckpt", type=Path, help="sampling only: a DDPM last.ckpt to sample")
    parser.add_argument(
        "--lightning-run",
        type=Path,
        help="reuse this default run of generative.py (e.g. WORK/digits2_ddpm) instead of "
        "training one",
    )
    parser.add_argument("--work-dir", type=Path, default=Path("/tmp/genmcmc_bench/loops"))
    parser.add_argument("--output", type=Path, default=ROOT / "benchmarks" / "RESULTS.md")
    args = parser.parse_args()
    if args.quick and args.lightning_run is not None:
        parser.error("--quick trains its own 2-epoch run; --lightning-run reuses a full one")
    torch.set_num_threads(2)
    cfg = argparse.Namespace(
        quick=args.quick,
        work_dir=args.work_dir,
        lightning_run=args.lightning_run,
        **{k: v[1] if args.quick else v[0] for k, v in SETTINGS.items()},
    )
    began, command = time.perf_counter(), "python benchmarks/loops.py " + " ".join(sys.argv[1:])
    import diffusers

    res: dict = {}
    ckpt = args.ckpt
    earlier = args.work_dir / "results.json"
    kept = None
    if args.only is not None and not args.quick and earlier.is_file():
        other = {"training": "sampling", "sampling": "training"}[args.only]
        previous = json.loads(earlier.read_text())
        if other in previous:  # the part not run now stays in the report, with its origin
            res[other] = previous[other]
            kept = f"{other} from `{previous['meta']['command']}` of {previous['meta']['date']}"
    if args.only in (None, "training"):
        res["training"], ckpt = training(cfg)
    if args.only in (None, "sampling"):
        if ckpt is None:
            parser.error("--only sampling needs --ckpt (a DDPM last.ckpt)")
        res["sampling"] = sampling(cfg, ckpt)
    meta = {
        "command": command.strip(),
        "date": datetime.date.today().isoformat(),
        "machine": machine(),
        "torch": torch.__version__,
        "lightning": L.__version__,
        "diffusers": diffusers.__version__,
        "python": platform.python_version(),
        "commit": git_revision(),
        "wall_s": time.perf_counter() - began,
        "load_end": loadavg(),
        "kept": kept,
        **{k: getattr(cfg, k) for k in ("num_fd_samples", "repeats", "part_steps", "loop_repeats")},
    }
    args.work_dir.mkdir(parents=True, exist_ok=True)
    (args.work_dir / "results.json").write_text(json.dumps({"meta": meta, **res}, indent=2))
    text = report(meta, res)
    print(text)
    if not args.quick:
        write_block(args.output, "loops", text)


if __name__ == "__main__":
    main()
