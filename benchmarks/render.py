"""The renderer on the CPU: path-tracer throughput, and path tracing against PSSMLT at equal
wall time on the caustic scene.

    python benchmarks/render.py                  # full run (~15 min on 2 free cores, of it
                                                 # ~5-10 min for the reference, once)
    python benchmarks/render.py --quick          # smoke run (< 1 min), prints only
    python benchmarks/render.py --seeds 3 --budgets 4 16 64
    python benchmarks/render.py --report-only    # the block again from --work-dir/results.json

1. Throughput: paths/s of ``render(scene, W, H, spp, method, max_depth=16, seed=0)`` for
   ``"pt"`` and ``"pt_mis"`` on ``smallpt`` and ``caustic`` (spp chosen from a warm-up so
   that the timed render takes ~1.5 s), and PSSMLT mutations/s
   (``render_pssmlt(...).num_mutations / wall_time``, **bootstrap included**) for both Ψ.
2. Reference: ``render(scene, W, H, ref_spp, "pt_mis", 16, seed=12345, return_stderr=True)``,
   cached in ``--cache-dir`` as ``reference_<scene>_<W>x<H>_d<depth>_spp<spp>_...npz`` (image,
   per-pixel standard error, parameters) and reused when present. ``--reference-chunks K``
   renders it as K independent chunks (seeds 12345 + k, each cached, so an interrupted
   reference resumes) pooled exactly into one image and standard error.
3. Equal time: for every budget (``--budgets``, seconds) and seed, PT, PT+MIS
   (``render(..., spp=1<<20, time_limit_s=budget, batch_paths=1<<14)``) and PSSMLT with either
   Ψ (``render_pssmlt(..., time_limit_s=budget).image``) are scored by

       relMSE = mean over pixels and channels of ((I − R)² − s_R²) / (R² + 0.01),

   R the reference, s_R its standard error. I and R are independent, so
   E[(I − R)²] = MSE(I) + Var(R): subtracting s_R² (unbiased for Var(R)) removes the
   reference's own variance and makes the numerator unbiased for the method's error. The
   weight 1/(R² + 0.01) uses the noisy R, though: it is large where R fell low, where s_R is
   often low too, so a noisy reference still inflates the estimate; the reference must be far
   less noisy than the methods. The subtracted mean s_R²/(R² + 0.01) is reported as the
   reference's noise floor.

Writes ``results.json`` (and the largest budget's images, ``equal_time_images.npz``) into
``--work-dir`` (default ``/tmp/genmcmc_bench_render``), the convergence plot
``docs/img/render_convergence.png`` (relMSE against wall time, log-log) and the side-by-side
``docs/img/render_equal_time.png`` (``--quick``: both into the work dir), and only the block
between ``<!-- BEGIN render -->`` and ``<!-- END render -->`` of ``--output`` (default
``benchmarks/RESULTS.md``; ``--quick``: none). The issue's goal "PSSMLT ≤ 0.5× PT's relMSE at
equal time" is reported, never asserted.

Threads: ``torch.set_num_threads(--threads)`` (default 2); ``OMP_WAIT_POLICY=PASSIVE`` unless
already set, before torch is imported (see ``benchmarks/generative.py``). Every timed run
records the load average at its start and end and the cores other processes kept busy
(``/proc/stat``); runs above ``DISTURBED_CORES`` are flagged.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch (libgomp reads it at load)

import argparse  # noqa: E402
import datetime  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import Tensor  # noqa: E402

from genmcmc.io import atomic_write  # noqa: E402
from genmcmc.render import get_scene, render, render_pssmlt, tonemap  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
from report import (  # noqa: E402
    DISTURBED_CORES,
    Section,
    git_revision,
    load_cell,
    loadavg,
    machine,
    write_block,
)

MAX_DEPTH = 16
REFERENCE_SEED = 12345
HUGE_SPP = 1 << 20  # "until the time limit"
PT_BATCH = 1 << 14  # paths per batch of the timed path tracers (the time limit's granularity)
EPS = 0.01  # relMSE's denominator R² + EPS
METHODS = ("PT", "PT+MIS", "PSSMLT (pt)", "PSSMLT (pt_mis)")
RATIOS = (("PSSMLT (pt)", "PT"), ("PSSMLT (pt_mis)", "PT"), ("PSSMLT (pt_mis)", "PT+MIS"))
DEFAULTS = {  # option: (full run, --quick)
    "width": (128, 32),
    "height": (96, 24),
    "reference_spp": (4096, 256),
    "budgets": ([4.0, 8.0, 16.0, 32.0, 64.0], [1.0, 2.0]),
    "num_chains": (None, 1024),  # None: render_pssmlt's default
    "num_bootstrap": (None, 1 << 14),
}
THROUGHPUT_S = (1.5, 0.3)  # seconds of each timed path-tracer render (full, --quick)
PSSMLT_THROUGHPUT_S = (5.0, 1.0)  # time limit of each PSSMLT throughput run


def log(message: str) -> None:
    stamp = time.strftime("%H:%M:%S")
    print(f"[render bench {stamp}] {message}", file=sys.stderr, flush=True)


# --- 1. throughput ----------------------------------------------------------------------------


def pt_throughput(scene_name: str, method: str, cfg: argparse.Namespace) -> dict:
    """paths/s of one render whose spp is chosen from warm-ups (spp doubled from 1 until a
    render takes a quarter of the target) to last ~``cfg.throughput_s``."""
    scene, w, h = get_scene(scene_name), cfg.width, cfg.height
    spp = 1
    while True:
        t0 = time.perf_counter()
        render(scene, w, h, spp, method=method, max_depth=MAX_DEPTH, seed=0)
        wall = time.perf_counter() - t0
        if wall >= cfg.throughput_s / 4:
            break
        spp *= 2
    spp = max(1, round(spp * cfg.throughput_s / wall))
    with Section() as section:
        render(scene, w, h, spp, method=method, max_depth=MAX_DEPTH, seed=0)
    rec = {"scene": scene_name, "method": method, "spp": spp, "paths": w * h * spp}
    rec |= section.record()
    rec["paths_per_s"] = rec["paths"] / rec["wall_s"]
    log(f"{scene_name} {method}: {rec['paths_per_s']:.4g} paths/s ({spp} spp)")
    return rec


def pssmlt_kwargs(cfg: argparse.Namespace) -> dict:
    out = {"num_chains": cfg.num_chains, "num_bootstrap": cfg.num_bootstrap}
    return {k: v for k, v in out.items() if v is not None}


def pssmlt_throughput(method: str, cfg: argparse.Namespace) -> dict:
    """Mutations/s of one time-limited PSSMLT render, bootstrap included."""
    scene = get_scene(cfg.scene)
    with Section() as section:
        res = render_pssmlt(
            scene,
            cfg.width,
            cfg.height,
            HUGE_SPP,
            method=method,
            max_depth=MAX_DEPTH,
            seed=0,
            time_limit_s=cfg.pssmlt_throughput_s,
            **pssmlt_kwargs(cfg),
        )
    rec = {"scene": cfg.scene, "method": method, "mutations": res.num_mutations}
    rec |= section.record()
    rec |= {
        "pssmlt_wall_s": res.wall_time,
        "mutations_per_s": res.num_mutations / res.wall_time,
        "acceptance": res.acceptance,
    }
    log(f"PSSMLT {method}: {rec['mutations_per_s']:.4g} mutations/s (bootstrap included)")
    return rec


# --- 2. reference -----------------------------------------------------------------------------


def _save_npz(path: Path, **arrays) -> None:
    atomic_write(path, lambda tmp: np.savez(tmp, **arrays))


def reference(cfg: argparse.Namespace) -> tuple[Tensor, Tensor, dict]:
    """The cached reference ``(image, stderr, info)``, rendered (in chunks) if absent."""
    k = cfg.reference_chunks
    stem = (
        f"reference_{cfg.scene}_{cfg.width}x{cfg.height}_d{MAX_DEPTH}_spp{cfg.reference_spp}"
        f"_pt_mis_seed{REFERENCE_SEED}" + (f"_chunks{k}" if k > 1 else "")
    )
    path = cfg.cache_dir / f"{stem}.npz"
    params = {
        "scene": cfg.scene,
        "width": cfg.width,
        "height": cfg.height,
        "max_depth": MAX_DEPTH,
        "spp": cfg.reference_spp,
        "method": "pt_mis",
        "seed": REFERENCE_SEED,
        "chunks": k,
    }
    if path.exists():
        with np.load(path) as z:
            info = json.loads(str(z["info"]))
            if {p: info.get(p) for p in params} == params:
                log(f"reference reused from {path}")
                info["reused"] = True
                return torch.from_numpy(z["image"]), torch.from_numpy(z["stderr"]), info
        log(f"{path} holds other parameters; rendering it again")
    if cfg.reference_spp % k or cfg.reference_spp // k < 2:
        raise SystemExit(
            f"--reference-spp {cfg.reference_spp} must be a multiple of --reference-chunks {k} "
            "with at least 2 spp per chunk"
        )
    spp = cfg.reference_spp // k
    sums = sumsq = None
    wall = 0.0
    for c in range(k):  # n paths per pixel: Σx = n·mean, Σx² = (n − 1)·n·se² + n·mean²
        chunk = path.with_name(f"{stem}.chunk{c}.npz")
        if chunk.exists():
            with np.load(chunk) as z:
                image, se, t = torch.from_numpy(z["image"]), torch.from_numpy(z["stderr"]), z["t"]
            log(f"reference chunk {c + 1}/{k} reused from {chunk}")
        else:
            t0 = time.perf_counter()
            image, se = render(
                get_scene(cfg.scene),
                cfg.width,
                cfg.height,
                spp,
                method="pt_mis",
                max_depth=MAX_DEPTH,
                seed=REFERENCE_SEED + c,
                return_stderr=True,
                progress=True,
            )
            t = time.perf_counter() - t0
            if k > 1:
                _save_npz(chunk, image=image.numpy(), stderr=se.numpy(), t=np.float64(t))
        wall += float(t)
        s, s2 = spp * image, (spp - 1) * spp * se.square() + spp * image.square()
        sums, sumsq = (s, s2) if sums is None else (sums + s, sumsq + s2)
    n = cfg.reference_spp
    image = sums / n
    stderr = ((sumsq - n * image.square()).clamp(min=0) / (n - 1) / n).sqrt()
    info = params | {
        "wall_s": wall,
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }
    _save_npz(path, image=image.numpy(), stderr=stderr.numpy(), info=np.array(json.dumps(info)))
    for c in range(k if k > 1 else 0):
        path.with_name(f"{stem}.chunk{c}.npz").unlink(missing_ok=True)
    log(f"reference rendered in {wall:.0f} s, cached at {path}")
    return image, stderr, info | {"reused": False}


# --- 3. equal time ----------------------------------------------------------------------------


def rel_mse(image: Tensor, ref: Tensor, ref_stderr: Tensor) -> float:
    """mean of ((I − R)² − s_R²) / (R² + EPS): the method's relMSE, the reference's noise
    removed."""
    err = (image.double() - ref).square() - ref_stderr.square()
    return float((err / (ref.square() + EPS)).mean())


def equal_time_run(method: str, budget: float, seed: int, cfg: argparse.Namespace) -> tuple:
    """One time-limited render: ``(image, record)``."""
    scene, w, h = get_scene(cfg.scene), cfg.width, cfg.height
    rec: dict = {"method": method, "budget_s": budget, "seed": seed}
    if method.startswith("PSSMLT"):
        psi = method.removeprefix("PSSMLT (").removesuffix(")")
        with Section() as section:
            res = render_pssmlt(
                scene,
                w,
                h,
                HUGE_SPP,
                method=psi,
                max_depth=MAX_DEPTH,
                seed=seed,
                time_limit_s=budget,
                **pssmlt_kwargs(cfg),
            )
        image = res.image
        rec |= {
            "acceptance": res.acceptance,
            "large_step_acceptance": res.large_step_acceptance,
            "mutations_per_pixel": res.mutations_per_pixel,
            "mutations": res.num_mutations,
            "normalization": float(res.normalization),
        }
    else:
        done = [0]
        with Section() as section:
            image = render(
                scene,
                w,
                h,
                HUGE_SPP,
                method={"PT": "pt", "PT+MIS": "pt_mis"}[method],
                max_depth=MAX_DEPTH,
                seed=seed,
                batch_paths=PT_BATCH,
                time_limit_s=budget,
                callback=lambda d, total: done.__setitem__(0, d),
            )
        rec |= {"paths": done[0], "paths_per_pixel": done[0] / (w * h)}
    rec |= section.record()
    return image, rec


def summarize(runs: list[dict]) -> dict:
    """Mean (and sd) of relMSE and wall time over the seeds of one (method, budget)."""
    values = [r["rel_mse"] for r in runs]
    out = {
        "rel_mse": statistics.fmean(values),
        "rel_mse_sd": statistics.stdev(values) if len(values) > 1 else None,
        "wall_s": statistics.fmean(r["wall_s"] for r in runs),
        "disturbed": any(r["disturbed"] for r in runs),
    }
    for key in ("paths_per_pixel", "mutations_per_pixel", "acceptance", "large_step_acceptance"):
        if key in runs[0]:
            out[key] = statistics.fmean(r[key] for r in runs)
    if "normalization" in runs[0]:
        out["normalization"] = statistics.fmean(r["normalization"] for r in runs)
    return out


# --- 4. pictures ------------------------------------------------------------------------------


def convergence_plot(res: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import ticker

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for method in METHODS:
        cells = [res["summary"][method][str(b)] for b in res["budgets"]]
        pts = [(c["wall_s"], c["rel_mse"], c["rel_mse_sd"] or 0.0) for c in cells]
        pts = [p for p in pts if p[1] > 0]  # log axis: a noisy estimate can fall to <= 0
        if pts:
            x, y, sd = zip(*pts, strict=True)
            ax.errorbar(x, y, yerr=sd if any(sd) else None, marker="o", capsize=3, label=method)
    floor = res["reference"]["noise_floor"]
    ax.axhline(floor, color="gray", ls="--", lw=1, label="reference noise floor (subtracted)")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(ticker.ScalarFormatter())
    ax.xaxis.set_minor_formatter(ticker.NullFormatter())
    ax.set_xticks(res["budgets"])
    ax.set_yscale("log")
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("relMSE (reference variance subtracted)")
    ax.set_title(
        f"{res['scene']} {res['width']}×{res['height']}, reference {res['reference']['spp']} spp"
        f", {res['threads']} thread(s)",
        fontsize=10,
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def side_by_side(images: dict[str, Tensor], titles: dict[str, str], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(images), figsize=(3.2 * len(images), 3.0))
    for ax, (name, image) in zip(axes, images.items(), strict=True):
        ax.imshow(tonemap(image).numpy(), interpolation="nearest")
        ax.set_title(titles[name], fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# --- report -----------------------------------------------------------------------------------


def _budget(b: float) -> str:
    return f"{b:g} s"


def report(res: dict, rendered_again: bool = False) -> str:
    meta, budgets = res["meta"], res["budgets"]
    summary, ref = res["summary"], res["reference"]
    lines = [
        "## Renderer: path-tracer throughput, PT vs PSSMLT at equal time",
        "",
        f"- date: {meta['date']}",
        f"- command: `{meta['command']}`",
        f"- machine: {meta['machine']}; device `cpu`; `torch.set_num_threads({res['threads']})`",
        f"- {meta['versions']}",
        f"- load average (1, 5, 15 min) at start: {meta['load_start']}, at the end: "
        f"{meta['load_end']}; other processes may share this machine",
        f"- work dir `{meta['work_dir']}`",
    ]
    if rendered_again:
        lines += [
            "- report rendered again from that run's `results.json` by "
            "`python benchmarks/render.py --report-only` (same numbers, current wording)"
        ]
    lines.append("")
    if meta["quick"]:
        lines += ["**Quick smoke run: tiny settings, not for comparison.**", ""]
    lines += [
        "Columns *load* give the 1-minute load average at the start → end of the run (this "
        f"benchmark's own {res['threads']} thread(s) count in it) and *others* the mean number "
        "of "
        f"cores other processes kept busy (from `/proc/stat`; > {DISTURBED_CORES}: "
        "**disturbed**).",
        "",
        "### 1. Throughput",
        "",
        f"`render(scene, {res['width']}, {res['height']}, spp, method, max_depth={MAX_DEPTH}, "
        "seed=0)` (float64, batches of 65536 paths); spp is extrapolated from untimed warm-up "
        "renders (spp doubled from 1 until one takes a quarter of the target) so that the timed "
        f"render takes about {meta['throughput_s']:g} s.",
        "",
        "| scene | method | spp | paths | wall s | paths/s | load | others |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in res["throughput"]["pt"]:
        lines.append(
            f"| {r['scene']} | `{r['method']}` | {r['spp']} | {r['paths']} | {r['wall_s']:.2f} | "
            f"{r['paths_per_s']:,.0f} | {load_cell(r)} |"
        )
    lines += [
        "",
        f"PSSMLT: `render_pssmlt(..., time_limit_s={meta['pssmlt_throughput_s']:g}, "
        f"{_chains(meta)})`; mutations/s = `num_mutations / wall_time`, **the bootstrap "
        "included** in the wall time.",
        "",
        "| scene | Ψ | mutations | wall s | mutations/s | acceptance | load | others |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in res["throughput"]["pssmlt"]:
        lines.append(
            f"| {r['scene']} | `{r['method']}` | {r['mutations']} | {r['pssmlt_wall_s']:.2f} | "
            f"{r['mutations_per_s']:,.0f} | {r['acceptance']:.3f} | {load_cell(r)} |"
        )
    seeds = res["seeds"]
    lines += [
        "",
        f"### 2. Equal-time relMSE on `{res['scene']}` ({res['width']}×{res['height']}, "
        f"max_depth {MAX_DEPTH})",
        "",
        f'Reference: `render(..., spp={ref["spp"]}, method="pt_mis", seed={REFERENCE_SEED}, '
        "return_stderr=True)`"
        + (f" in {ref['chunks']} chunks (seeds {REFERENCE_SEED} + k)" if ref["chunks"] > 1 else "")
        + f", rendered in {ref['wall_s']:.0f} s"
        + (" (cached, reused)" if ref["reused"] else "")
        + f"; mean luminance {ref['mean_luminance']:.4g}.",
        "",
        "relMSE = mean over pixels and channels of ((I − R)² − s_R²) / (R² + 0.01), R the "
        "reference and s_R its per-pixel standard error. The method's image and R are "
        "independent, so subtracting s_R² removes the reference's own variance: the numerator "
        "is unbiased for the method's squared error. The weight 1/(R² + 0.01) still uses the "
        "noisy R (large where R fell low, where s_R is often low too), so reference noise can "
        "still inflate values close to the floor. The subtracted noise floor, mean "
        f"s_R² / (R² + 0.01), is {ref['noise_floor']:.3g}.",
        "",
        'PT / PT+MIS: `render(..., spp=1<<20, method="pt" / "pt_mis", '
        f"batch_paths={PT_BATCH}, time_limit_s=budget)`; PSSMLT: `render_pssmlt(..., "
        f'method="pt" / "pt_mis", time_limit_s=budget, {_chains(meta)})` (bootstrap inside '
        f"the budget). "
        + (
            f"Mean ± sd over {seeds} seeds (0..{seeds - 1})."
            if seeds > 1
            else "One seed (0) per cell."
        )
        + " †: a disturbed run in the cell.",
        "",
        "| method | " + " | ".join(_budget(b) for b in budgets) + " |",
        "|---|" + "---|" * len(budgets),
    ]
    for m in METHODS:
        cells = []
        for b in budgets:
            c = summary[m][str(b)]
            sd = "" if c["rel_mse_sd"] is None else f" ± {c['rel_mse_sd']:.3g}"
            cells.append(f"{c['rel_mse']:.3g}{sd}" + (" †" if c["disturbed"] else ""))
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Ratios of the mean relMSE at equal time:",
        "",
        "| ratio | " + " | ".join(_budget(b) for b in budgets) + " |",
        "|---|" + "---|" * len(budgets),
    ]
    for a, b_ in RATIOS:
        row = [_ratio(summary, a, b_, b) for b in budgets]
        lines.append(f"| {a} / {b_} | " + " | ".join(f"{r:.3g}" for r in row) + " |")
    lines.append("")
    for variant in ("PSSMLT (pt_mis)", "PSSMLT (pt)"):
        parts = []
        for b in budgets:
            r = _ratio(summary, variant, "PT", b)
            parts.append(f"{_verdict(r)} at budget {_budget(b)} (ratio {r:.3g})")
        lines.append(
            f"- **Goal (issue): {variant} ≤ 0.5× PT's relMSE at equal time**: " + "; ".join(parts)
        )
    lines += [
        "",
        "Run details (mean over seeds): actual wall time, paths or mutations per pixel, PSSMLT's "
        "acceptance, large-step acceptance and normalisation b̂ / the reference's mean luminance.",
        "",
        "| method | budget | wall s | paths or mutations / pixel | acceptance | large-step "
        "acceptance | b̂ / reference |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in METHODS:
        for b in budgets:
            c = summary[m][str(b)]
            if "paths_per_pixel" in c:
                extra = f"{c['paths_per_pixel']:.1f} paths | - | - | -"
            else:
                extra = (
                    f"{c['mutations_per_pixel']:.1f} mutations | {c['acceptance']:.3f} | "
                    f"{c['large_step_acceptance']:.4f} | "
                    f"{c['normalization'] / ref['mean_luminance']:.4f}"
                )
            lines.append(f"| {m} | {_budget(b)} | {c['wall_s']:.2f} | {extra} |")
    lines += [
        "",
        f"Convergence plot (relMSE against wall time, log-log): `{meta['convergence_png']}`; "
        f"the images at {_budget(budgets[-1])} (seed 0) beside the reference: "
        f"`{meta['equal_time_png']}`.",
        "",
        f"Total {meta['total_s']:.0f} s.",
    ]
    return "\n".join(lines)


def _chains(meta: dict) -> str:
    defaults = inspect.signature(render_pssmlt).parameters
    return ", ".join(
        f"{key}={meta[key]}"
        if meta[key] is not None
        else f"{key}={defaults[key].default} (default)"
        for key in ("num_chains", "num_bootstrap")
    )


def _ratio(summary: dict, a: str, b: str, budget: float) -> float:
    den = summary[b][str(budget)]["rel_mse"]
    return summary[a][str(budget)]["rel_mse"] / den if den > 0 else math.nan


def _verdict(ratio: float) -> str:
    return (
        "undetermined (PT's relMSE <= 0)"
        if math.isnan(ratio)
        else ("met" if ratio <= 0.5 else "missed")
    )


def _rel(path: Path) -> Path:
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


# --- main -------------------------------------------------------------------------------------


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke run (tiny settings, < 1 min)")
    p.add_argument("--output", help="report file (default benchmarks/RESULTS.md; --quick: none)")
    p.add_argument(
        "--work-dir",
        default="/tmp/genmcmc_bench_render",
        help="results.json, --quick's pictures (default %(default)s)",
    )
    p.add_argument(
        "--cache-dir", help="reference cache (default benchmarks/cache; --quick: WORK_DIR/cache)"
    )
    p.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    p.add_argument("--scene", default="caustic", help="equal-time scene (default caustic)")
    p.add_argument("--width", type=int, help="image width (default 128, --quick 32)")
    p.add_argument("--height", type=int, help="image height (default 96, --quick 24)")
    p.add_argument(
        "--reference-spp", type=int, help="reference samples per pixel (default 4096, --quick 256)"
    )
    p.add_argument(
        "--reference-chunks",
        type=int,
        default=1,
        help="render the reference as K cached chunks, resumable (default 1)",
    )
    p.add_argument(
        "--budgets", type=float, nargs="+", help="seconds (default 4 8 16 32 64, --quick 1 2)"
    )
    p.add_argument("--seeds", type=int, default=1, help="seeds per equal-time run (default 1)")
    p.add_argument("--num-chains", type=int, help="PSSMLT chains (default render_pssmlt's)")
    p.add_argument(
        "--num-bootstrap", type=int, help="PSSMLT bootstrap paths (default render_pssmlt's)"
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="render the block again from --work-dir/results.json (no rendering)",
    )
    args = p.parse_args(argv)
    q = 1 if args.quick else 0
    for name, values in DEFAULTS.items():
        if getattr(args, name) is None:
            setattr(args, name, values[q])
    args.budgets = sorted(args.budgets)
    args.throughput_s, args.pssmlt_throughput_s = THROUGHPUT_S[q], PSSMLT_THROUGHPUT_S[q]
    args.work_dir = Path(args.work_dir).resolve()
    if args.cache_dir is None:
        args.cache_dir = args.work_dir / "cache" if args.quick else ROOT / "benchmarks" / "cache"
    args.cache_dir = Path(args.cache_dir).resolve()
    pictures = args.work_dir if args.quick else ROOT / "docs" / "img"
    args.convergence_png = pictures / "render_convergence.png"
    args.equal_time_png = pictures / "render_equal_time.png"
    if args.seeds < 1 or args.threads < 1 or min(args.budgets) <= 0:
        p.error("--seeds and --threads must be >= 1 and the budgets > 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    output = args.output or (None if args.quick else str(ROOT / "benchmarks" / "RESULTS.md"))
    if args.report_only:
        saved = json.loads((args.work_dir / "results.json").read_text())
        block = report(saved, rendered_again=True)
        print(block)
        if saved["meta"]["quick"] and not args.output:
            output = None  # a quick run's numbers never go to RESULTS.md by default
        if output:
            write_block(Path(output), "render", block)
            log(f"wrote the render block of {output}")
        return 0

    torch.set_num_threads(args.threads)
    args.work_dir.mkdir(parents=True, exist_ok=True)
    command = " ".join(["python benchmarks/render.py", *(sys.argv[1:] if argv is None else argv)])
    began, load = time.perf_counter(), loadavg()
    log(f"start; load average {load}; work dir {args.work_dir}")

    res: dict = {
        "scene": args.scene,
        "width": args.width,
        "height": args.height,
        "threads": args.threads,
        "seeds": args.seeds,
        "budgets": args.budgets,
    }
    res["throughput"] = {
        "pt": [pt_throughput(s, m, args) for s in ("smallpt", "caustic") for m in ("pt", "pt_mis")],
        "pssmlt": [pssmlt_throughput(m, args) for m in ("pt", "pt_mis")],
    }

    ref, ref_se, info = reference(args)
    floor = float((ref_se.square() / (ref.square() + EPS)).mean())
    lum = ref.double() @ torch.tensor([0.2126, 0.7152, 0.0722], dtype=torch.float64)
    res["reference"] = {
        "spp": args.reference_spp,
        "chunks": args.reference_chunks,
        "wall_s": info["wall_s"],
        "reused": info["reused"],
        "noise_floor": floor,
        "mean_luminance": float(lum.mean()),
    }

    runs: dict[str, dict[str, list[dict]]] = {
        m: {str(b): [] for b in args.budgets} for m in METHODS
    }
    last_images: dict[str, Tensor] = {}
    for b in args.budgets:
        for seed in range(args.seeds):
            for m in METHODS:  # interleaved, so that load drifts hit every method alike
                image, rec = equal_time_run(m, b, seed, args)
                rec["rel_mse"] = rel_mse(image, ref, ref_se)
                runs[m][str(b)].append(rec)
                log(
                    f"{b:g} s seed {seed} {m}: relMSE {rec['rel_mse']:.4g} in {rec['wall_s']:.2f} s"
                )
                if b == args.budgets[-1] and seed == 0:
                    last_images[m] = image
    res["runs"] = runs
    res["summary"] = {m: {k: summarize(v) for k, v in runs[m].items()} for m in METHODS}

    convergence_plot(res, args.convergence_png)
    titles = {"reference": f"reference ({args.reference_spp} spp PT+MIS)"}
    for m in METHODS:
        first = runs[m][str(args.budgets[-1])][0]["rel_mse"]
        titles[m] = f"{m}, {args.budgets[-1]:g} s\nrelMSE {first:.3g}"
    side_by_side({"reference": ref, **last_images}, titles, args.equal_time_png)
    np.savez(
        args.work_dir / "equal_time_images.npz",
        reference=ref.numpy(),
        **{m: im.numpy() for m, im in last_images.items()},
    )
    log(f"wrote {args.convergence_png} and {args.equal_time_png}")

    res["meta"] = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": command,
        "machine": machine(),
        "versions": f"torch {torch.__version__}, numpy {np.__version__}, Python "
        f"{platform.python_version()}, git {git_revision()} (working tree not checked)",
        "load_start": load,
        "load_end": loadavg(),
        "total_s": time.perf_counter() - began,
        "quick": args.quick,
        "work_dir": str(args.work_dir),
        "throughput_s": args.throughput_s,
        "pssmlt_throughput_s": args.pssmlt_throughput_s,
        "num_chains": args.num_chains,
        "num_bootstrap": args.num_bootstrap,
        "convergence_png": str(_rel(args.convergence_png)),
        "equal_time_png": str(_rel(args.equal_time_png)),
    }
    (args.work_dir / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    block = report(res)
    print(block)
    if output:
        write_block(Path(output), "render", block)
        log(f"wrote the render block of {output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
