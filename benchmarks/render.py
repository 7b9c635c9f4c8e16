"""The renderer on the CPU (issue 13, "Renderer v2"): path-tracer throughput, eager and
compiled, against smallpt's C++; and path tracing against PSSMLT (Kelemen, MALA and HMC
mutations) at equal wall time on several scenes, scored over the whole image and over the
caustic of the glass ball.

    python benchmarks/render.py                  # full run, ~35 min on 2 cores (below)
    python benchmarks/render.py --quick          # smoke run (~1.5 min), prints only
    python benchmarks/render.py --methods PT PT+MIS PSSMLT PSSMLT-MALA PSSMLT-HMC
    python benchmarks/render.py --scenes caustic --budgets 4 16 64 --seeds 2
    python benchmarks/render.py --report-only    # the block again from --work-dir/results.json

Expected durations of the full run on the 2 cores: throughput ~4 min (compilation included);
the references ~10 min, once (cached); equal time ~20 min: 2 scenes × 4 methods × (8 + 32) s
× 3 seeds = 16 min of budgets, plus the warm-ups and the gradient mutations' warm-up steps
(``render_pssmlt``'s ``num_warmup``, which can overrun a short budget); ~4 min more with
PSSMLT-HMC. With cached references, ~25 min.

1. Throughput (``--width × --height``, default 128×96, max_depth 16, float64): paths/s of
   ``render(scene, W, H, spp, method, 16, seed=0, compile=...)`` for ``"pt"`` and
   ``"pt_mis"`` on ``smallpt`` and ``caustic``, and of ``render_smallpt(smallpt, W, H, spp,
   seed=0, compile=...)`` (max_depth 64, spp a multiple of 4), each with ``compile=False`` and
   ``compile=True`` back to back. The first call (spp 1, or 4) is timed as "compile + first
   render"; spp is then doubled until a render takes a quarter of ``--throughput-s``
   (default 3 s) and extrapolated to it, and the timed render is repeated ``REPEATS`` = 3
   times, the two flags alternating, the median kept (the machine's speed drifts by ±20 %).
   "× smallpt C++" divides by 880 000 paths/s, smallpt's own C++ (``g++ -O3 -fopenmp``, 2
   threads, 256×192, 256 spp in 14.3 s) measured on a 2-core machine of this kind as stated
   in issue 13 — not in this run. The goal "``render`` pt and ``render_smallpt`` ≥ 0.5×
   smallpt's paths/s" is reported per row. PSSMLT: mutations/s
   (``render_pssmlt(...).num_mutations / wall_time``, **bootstrap included**) on ``caustic``
   with ``compile=True`` for every PSSMLT variant of ``--methods``, after an untimed warm-up
   call, median of 3 time-limited runs.
2. References, per scene of ``--scenes`` (default ``caustic smallpt``): ``render(scene, W, H,
   --reference-spp, "pt_mis", 16, seed=12345, return_stderr=True, compile=True)`` (default
   4096 spp), cached in ``--cache-dir`` as ``reference_<scene>_<W>x<H>_d16_spp<spp>_pt_mis_
   seed12345[_chunksK].npz`` (the compiled and the eager tracer give statistically the same
   reference, so ``compile`` is recorded in its metadata, not in the name).
   ``--reference-chunks K`` renders it as K cached, resumable chunks. The floor area in
   front of the glass ball (``CAUSTIC_BOX``: rows [0.85H, 0.95H), columns [0.62W, 0.85W) in
   both scenes, whose glass balls and caustics are at the same place) gets ``--box-spp``
   (default 4096) more paths per pixel (u[:, :2] stratified inside each pixel of the box,
   ``PathTracer(scene, W, H, "pt_mis", 16, compile=True)``, seed 54321, cached as
   ``box_...npz``), pooled with the reference per pixel (sums of f and f²). The caustic
   region is the box's pixels whose pooled reference luminance exceeds 4× the box's median
   (if none: the box's brightest pixel), as in ``notebooks/03_rendering.py``; the rest is
   every other pixel. ``<work-dir>/reference_<scene>_mask.png`` shows the reference with
   the box (yellow) and the region (red) outlined.
3. Equal time: every method of ``--methods`` (default ``PT PT+MIS PSSMLT PSSMLT-MALA``;
   ``PSSMLT-HMC`` on request) with ``compile=True``: PT / PT+MIS ``render(..., spp=1<<20,
   "pt" / "pt_mis", batch_paths=1<<14, time_limit_s=budget)``, PSSMLT ``render_pssmlt(...,
   method="pt_mis", time_limit_s=budget, mutation=...)`` ("kelemen", "mala", "hmc"). Before
   anything is timed, every method renders every scene once for ``WARMUP_S`` (untimed), so
   no compilation falls inside a budget. For every budget (``--budgets``, default 8 32 s) and
   seed (``--seeds``, default 3) the scenes and methods are interleaved, so that load drifts
   hit every method alike. Each image is scored, over the whole image, the caustic region
   and the rest, by

       relMSE = mean over pixels and channels of ((I − R)² − s_R²) / (R² + 0.01),

   R the pooled reference, s_R its standard error. I and R are independent, so
   E[(I − R)²] = MSE(I) + Var(R): subtracting s_R² (unbiased for Var(R)) removes the
   reference's own variance; the weight uses the noisy R, so the reference must be far less
   noisy than the methods. The subtracted mean s_R²/(R² + 0.01), the reference's noise
   floor, is reported per region. Goals (issue 13), reported, never asserted: "PSSMLT-MALA ≤
   0.7× PSSMLT's relMSE on caustic (whole image)", "best PSSMLT variant ≤ 0.5× PT+MIS's
   relMSE in the caustic region" and "best PSSMLT variant no worse than PT+MIS over the whole
   image", from the means over seeds (medians and per-seed wins beside them).

Writes ``results.json`` (and the largest budget's seed-0 images,
``equal_time_images_<scene>.npz``) into ``--work-dir`` (default
``/tmp/genmcmc_bench_render``), the convergence plot ``docs/img/render_convergence.png``
(relMSE against wall time, log-log; a column per scene, rows whole image and caustic region)
and the side-by-side ``docs/img/render_equal_time_<scene>.png`` (reference and every method
at the largest budget, seed 0) — with ``--quick`` both into the work dir — and only the block
between ``<!-- BEGIN render -->`` and ``<!-- END render -->`` of ``--output`` (default
``benchmarks/RESULTS.md``; ``--quick``: none).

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
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import Tensor  # noqa: E402

from genmcmc.io import atomic_write  # noqa: E402
from genmcmc.render import (  # noqa: E402
    SCENES,
    PathTracer,
    get_scene,
    luminance,
    render,
    render_pssmlt,
    render_smallpt,
    tonemap,
)
from genmcmc.render.pssmlt import GRADIENT_WARMUP  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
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

MAX_DEPTH = 16
SMALLPT_DEPTH = 64  # render_smallpt's default (smallpt itself has no depth limit)
REFERENCE_SEED = 12345
BOX_SEED = 54321
HUGE_SPP = 1 << 20  # "until the time limit"
PT_BATCH = 1 << 14  # paths per batch of the timed path tracers (the time limit's granularity)
EPS = 0.01  # relMSE's denominator R² + EPS
REPEATS = 3  # timed throughput renders per row (median kept)
WARMUP_S = 0.5  # time limit of the untimed warm-up call of every method on every scene
OVER_BUDGET = 1.25  # an equal-time run whose wall time exceeds this × its budget is flagged
PSSMLT_THROUGHPUT_SCENE = "caustic"
# smallpt's C++ (g++ -O3 -fopenmp, 2 threads) renders 256×192 at 256 spp in 14.3 s on a
# 2-core machine of this kind (issue 13): 256·192·256 / 14.3 = 879 852 paths/s.
SMALLPT_CPP_PATHS_PER_S = 880_000
SPEED_GOAL = 0.5  # render pt and render_smallpt >= 0.5x smallpt's paths/s
MALA_GOAL = 0.7  # PSSMLT-MALA <= 0.7x PSSMLT's relMSE on caustic (whole image)
CAUSTIC_GOAL = 0.5  # best PSSMLT variant <= 0.5x PT+MIS's relMSE in the caustic region
IMAGE_GOAL = 1.0  # best PSSMLT variant no worse than PT+MIS over the whole image
# The floor area in front of the glass ball, (row0, row1, col0, col1) as fractions of H, W.
# Both rooms have the glass ball at (73, 16.5, 78); its caustic falls in this box under the
# caustic scene's small light and under smallpt's ceiling light alike (checked on 128×96
# renders: the bright spot spans rows ~82-86, columns ~82-96 in both).
CAUSTIC_BOX = {"caustic": (0.85, 0.95, 0.62, 0.85), "smallpt": (0.85, 0.95, 0.62, 0.85)}
MASK_FACTOR = 4.0  # caustic region: pooled luminance > MASK_FACTOR × the box's median
REGIONS = {"image": "whole image", "caustic": "caustic region", "rest": "rest"}
# method -> (Ψ, PSSMLT mutation or None for path tracing)
METHOD_SPECS = {
    "PT": ("pt", None),
    "PT+MIS": ("pt_mis", None),
    "PSSMLT": ("pt_mis", "kelemen"),
    "PSSMLT-MALA": ("pt_mis", "mala"),
    "PSSMLT-HMC": ("pt_mis", "hmc"),
}
DEFAULT_METHODS = ["PT", "PT+MIS", "PSSMLT", "PSSMLT-MALA"]
DEFAULTS = {  # option: (full run, --quick)
    "width": (128, 32),
    "height": (96, 24),
    "reference_spp": (4096, 256),
    "box_spp": (4096, 512),
    "budgets": ([8.0, 32.0], [1.0]),
    "seeds": (3, 1),
    "throughput_s": (3.0, 0.3),
    "pssmlt_throughput_s": (3.0, 1.0),
    "num_chains": (None, 256),  # None: render_pssmlt's default
    "num_bootstrap": (None, 1 << 13),
    "num_warmup": (None, 8),  # of the gradient mutations
}


def log(message: str) -> None:
    stamp = time.strftime("%H:%M:%S")
    print(f"[render bench {stamp}] {message}", file=sys.stderr, flush=True)


def is_pssmlt(method: str) -> bool:
    return METHOD_SPECS[method][1] is not None


# --- 1. throughput ----------------------------------------------------------------------------


def _calibrate(call: Callable[[int], object], target_s: float, first: int, step: int) -> tuple:
    """``(spp, first_call_s)``: one call at ``first`` spp (compiles, if it will), then spp
    doubled from ``first`` until a call takes a quarter of ``target_s``, timed once more (the
    faster of the two: a call that compiled a new graph variant would understate the speed)
    and extrapolated to ``target_s`` (a multiple of ``step``)."""
    t0 = time.perf_counter()
    call(first)
    first_call = time.perf_counter() - t0
    spp = first
    while True:
        t0 = time.perf_counter()
        call(spp)
        wall = time.perf_counter() - t0
        if wall >= target_s / 4:
            t0 = time.perf_counter()
            call(spp)
            wall = min(wall, time.perf_counter() - t0)
            break
        spp *= 2
    return max(first, step * round(spp * target_s / wall / step)), first_call


def _merge_sections(records: list[dict]) -> dict:
    """One row's load record from its repeats: load at the first start and the last end, the
    most cores other processes kept busy in any repeat, disturbed if any was."""
    others = [r["others"] for r in records if r["others"] is not None]
    return {
        "load_start": records[0]["load_start"],
        "load_end": records[-1]["load_end"],
        "others": max(others) if others else None,
        "disturbed": any(r["disturbed"] for r in records),
    }


def throughput_pair(function: str, scene_name: str, method: str, cfg: argparse.Namespace):
    """The rows ``compile=False`` and ``compile=True`` of one (function, scene, method),
    timed back to back: calibrated one after the other, then ``REPEATS`` timed renders each,
    the flags alternating; the median wall time is kept."""
    scene, w, h = get_scene(scene_name), cfg.width, cfg.height

    def call(flag: bool) -> Callable[[int], object]:
        if function == "render_smallpt":
            return lambda spp: render_smallpt(scene, w, h, spp, seed=0, compile=flag)
        return lambda spp: render(
            scene, w, h, spp, method=method, max_depth=MAX_DEPTH, seed=0, compile=flag
        )

    first, step = (4, 4) if function == "render_smallpt" else (1, 1)
    plan = {flag: _calibrate(call(flag), cfg.throughput_s, first, step) for flag in (False, True)}
    sections: dict[bool, list[dict]] = {False: [], True: []}
    for _ in range(REPEATS):
        for flag in (False, True):
            with Section() as section:
                call(flag)(plan[flag][0])
            sections[flag].append(section.record())
    rows = []
    for flag in (False, True):
        spp, first_call = plan[flag]
        walls = [s["wall_s"] for s in sections[flag]]
        paths = w * h * spp
        rec = {
            "function": function,
            "scene": scene_name,
            "method": method,
            "max_depth": SMALLPT_DEPTH if function == "render_smallpt" else MAX_DEPTH,
            "compile": flag,
            "spp": spp,
            "paths": paths,
            "first_call_s": first_call,
            "first_call_spp": first,
            "walls_s": walls,
            "wall_s": statistics.median(walls),
        }
        rec |= _merge_sections(sections[flag])
        rec["paths_per_s"] = paths / rec["wall_s"]
        rec["x_smallpt_cpp"] = rec["paths_per_s"] / SMALLPT_CPP_PATHS_PER_S
        rec["goal"] = method == "pt"  # render pt and render_smallpt (whose method is pt)
        rows.append(rec)
        log(
            f"{function} {scene_name} {method} compile={flag}: {rec['paths_per_s']:.4g} "
            f"paths/s ({spp} spp, walls {', '.join(f'{t:.2f}' for t in walls)} s; first call "
            f"{first_call:.1f} s)"
        )
    rows[1]["speedup"] = rows[1]["paths_per_s"] / rows[0]["paths_per_s"]
    return rows


def pssmlt_kwargs(cfg: argparse.Namespace, mutation: str) -> dict:
    """``render_pssmlt``'s options for one mutation (``--num-warmup`` only for the gradient
    mutations; ``None``: render_pssmlt's default)."""
    out = {"mutation": mutation, "num_chains": cfg.num_chains, "num_bootstrap": cfg.num_bootstrap}
    if mutation != "kelemen":
        out["num_warmup"] = cfg.num_warmup
    return {k: v for k, v in out.items() if v is not None}


def run_pssmlt(scene_name: str, mutation: str, seed: int, budget: float, cfg: argparse.Namespace):
    """One time-limited ``render_pssmlt`` over ``pt_mis`` with ``compile=True``."""
    return render_pssmlt(
        get_scene(scene_name),
        cfg.width,
        cfg.height,
        HUGE_SPP,
        method="pt_mis",
        max_depth=MAX_DEPTH,
        seed=seed,
        time_limit_s=budget,
        compile=True,
        **pssmlt_kwargs(cfg, mutation),
    )


def pssmlt_throughput(methods: list[str], cfg: argparse.Namespace) -> list[dict]:
    """Mutations/s of time-limited PSSMLT renders (bootstrap included), after one untimed
    call each; ``REPEATS`` runs, the variants alternating, the median kept."""
    scene = PSSMLT_THROUGHPUT_SCENE
    first = {}
    for m in methods:
        t0 = time.perf_counter()
        run_pssmlt(scene, METHOD_SPECS[m][1], 0, WARMUP_S, cfg)
        first[m] = time.perf_counter() - t0
    runs: dict[str, list[tuple]] = {m: [] for m in methods}
    for _ in range(REPEATS):
        for m in methods:
            with Section() as section:
                res = run_pssmlt(scene, METHOD_SPECS[m][1], 0, cfg.pssmlt_throughput_s, cfg)
            runs[m].append((res.num_mutations / res.wall_time, res, section.record()))
    defaults = inspect.signature(render_pssmlt).parameters
    chains = cfg.num_chains or defaults["num_chains"].default
    rows = []
    for m in methods:
        rate, res, _ = sorted(runs[m], key=lambda r: r[0])[len(runs[m]) // 2]  # the median
        warmup = 0  # adaptation steps (not splatted, not in num_mutations)
        if METHOD_SPECS[m][1] != "kelemen":
            warmup = GRADIENT_WARMUP if cfg.num_warmup is None else cfg.num_warmup
        rec = {
            "scene": scene,
            "method": m,
            "mutation": METHOD_SPECS[m][1],
            "first_call_s": first[m],
            "mutations": res.num_mutations,
            "pssmlt_wall_s": res.wall_time,
            "bootstrap_s": res.bootstrap_time,
            "mutations_per_s": rate,
            "all_mutations_per_s": [r[0] for r in runs[m]],
            "warmup_steps": warmup,
            "steps_per_s": (res.num_mutations + warmup * chains) / res.wall_time,
            "acceptance": res.acceptance,
        }
        rec |= _merge_sections([r[2] for r in runs[m]])
        rows.append(rec)
        log(f"{m}: {rate:.4g} mutations/s (bootstrap included; first call {first[m]:.1f} s)")
    return rows


# --- 2. references ----------------------------------------------------------------------------


def _save_npz(path: Path, **arrays) -> None:
    atomic_write(path, lambda tmp: np.savez(tmp, **arrays))


def _now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def reference(scene_name: str, cfg: argparse.Namespace) -> tuple[Tensor, Tensor, dict]:
    """The cached reference ``(image, stderr, info)`` of one scene, rendered (in chunks, with
    ``compile=True``) if absent."""
    k = cfg.reference_chunks
    stem = (
        f"reference_{scene_name}_{cfg.width}x{cfg.height}_d{MAX_DEPTH}_spp{cfg.reference_spp}"
        f"_pt_mis_seed{REFERENCE_SEED}" + (f"_chunks{k}" if k > 1 else "")
    )
    path = cfg.cache_dir / f"{stem}.npz"
    params = {
        "scene": scene_name,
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
    spp = cfg.reference_spp // k
    sums = sumsq = None
    wall = 0.0
    for c in range(k):  # n paths per pixel: Σx = n·mean, Σx² = (n − 1)·n·se² + n·mean²
        chunk = path.with_name(f"{stem}.chunk{c}.npz")
        if chunk.exists():
            with np.load(chunk) as z:
                image, se, t = torch.from_numpy(z["image"]), torch.from_numpy(z["stderr"]), z["t"]
            log(f"{scene_name} reference chunk {c + 1}/{k} reused from {chunk}")
        else:
            t0 = time.perf_counter()
            image, se = render(
                get_scene(scene_name),
                cfg.width,
                cfg.height,
                spp,
                method="pt_mis",
                max_depth=MAX_DEPTH,
                seed=REFERENCE_SEED + c,
                return_stderr=True,
                progress=not cfg.quick,
                compile=True,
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
        "compile": True,
        "wall_s": wall,
        "date": _now(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }
    _save_npz(path, image=image.numpy(), stderr=stderr.numpy(), info=np.array(json.dumps(info)))
    for c in range(k if k > 1 else 0):
        path.with_name(f"{stem}.chunk{c}.npz").unlink(missing_ok=True)
    log(f"{scene_name} reference rendered in {wall:.0f} s, cached at {path}")
    return image, stderr, info | {"reused": False}


def caustic_box(scene_name: str, width: int, height: int) -> tuple[int, int, int, int]:
    """``(row0, row1, col0, col1)`` of the floor area in front of the glass ball."""
    r0, r1, c0, c1 = CAUSTIC_BOX.get(scene_name, CAUSTIC_BOX["caustic"])
    return int(r0 * height), int(r1 * height), int(c0 * width), int(c1 * width)


def render_pixels(tracer: PathTracer, pixels: Tensor, spp: int, generator: torch.Generator):
    """Σ f and Σ f² per pixel ``[H, W, 3]`` from ``spp`` paths in each of ``pixels`` (flat
    indices): image positions uniform inside the pixel, the rest of each path from
    ``tracer.trace_uniform`` (as ``render``'s stratified paths)."""
    width, height = tracer.width, tracer.height
    sums = torch.zeros(width * height, 3, dtype=torch.float64)
    squares = torch.zeros_like(sums)
    total, batch = len(pixels) * spp, 1 << 16
    for start in range(0, total, batch):
        pix = pixels[torch.arange(start, min(start + batch, total)) % len(pixels)]
        pos = torch.rand(len(pix), 2, generator=generator, dtype=torch.float64)
        pos = torch.stack(
            ((pix % width + pos[:, 0]) / width, (pix // width + pos[:, 1]) / height), 1
        )
        rgb = tracer.trace_uniform(pos, generator)
        sums.index_add_(0, pix, rgb)
        squares.index_add_(0, pix, rgb * rgb)
    shape = (tracer.height, tracer.width, 3)
    return sums.view(shape), squares.view(shape)


def box_reference(scene_name: str, cfg: argparse.Namespace) -> tuple[Tensor, Tensor, dict]:
    """The cached extra paths of the caustic box: ``(Σ f, Σ f², info)`` ``[H, W, 3]``, zero
    outside the box."""
    r0, r1, c0, c1 = caustic_box(scene_name, cfg.width, cfg.height)
    stem = (
        f"box_{scene_name}_{cfg.width}x{cfg.height}_d{MAX_DEPTH}_spp{cfg.box_spp}"
        f"_r{r0}-{r1}_c{c0}-{c1}_pt_mis_seed{BOX_SEED}"
    )
    path = cfg.cache_dir / f"{stem}.npz"
    params = {
        "scene": scene_name,
        "width": cfg.width,
        "height": cfg.height,
        "max_depth": MAX_DEPTH,
        "spp": cfg.box_spp,
        "box": [r0, r1, c0, c1],
        "method": "pt_mis",
        "seed": BOX_SEED,
    }
    if path.exists():
        with np.load(path) as z:
            info = json.loads(str(z["info"]))
            if {p: info.get(p) for p in params} == params:
                log(f"box reference reused from {path}")
                return (
                    torch.from_numpy(z["sums"]),
                    torch.from_numpy(z["squares"]),
                    info | {"reused": True},
                )
        log(f"{path} holds other parameters; rendering it again")
    box = torch.zeros(cfg.height, cfg.width, dtype=torch.bool)
    box[r0:r1, c0:c1] = True
    tracer = PathTracer(get_scene(scene_name), cfg.width, cfg.height, "pt_mis", MAX_DEPTH, True)
    t0 = time.perf_counter()
    sums, squares = render_pixels(
        tracer,
        box.flatten().nonzero().squeeze(1),
        cfg.box_spp,
        torch.Generator().manual_seed(BOX_SEED),
    )
    info = params | {
        "compile": True,
        "pixels": int(box.sum()),
        "wall_s": time.perf_counter() - t0,
        "date": _now(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }
    _save_npz(path, sums=sums.numpy(), squares=squares.numpy(), info=np.array(json.dumps(info)))
    log(
        f"{scene_name} box: {info['pixels']} pixels × {cfg.box_spp} spp in "
        f"{info['wall_s']:.1f} s, cached at {path}"
    )
    return sums, squares, info | {"reused": False}


def pooled_reference(scene_name: str, cfg: argparse.Namespace) -> dict:
    """The scene's reference pooled with the box's extra paths, its regions and records."""
    ref, ref_se, info = reference(scene_name, cfg)
    box_sums, box_squares, box_info = box_reference(scene_name, cfg)
    r0, r1, c0, c1 = box_info["box"]
    box = torch.zeros(cfg.height, cfg.width, dtype=torch.bool)
    box[r0:r1, c0:c1] = True
    n1 = cfg.reference_spp
    n = n1 + cfg.box_spp * box.to(torch.float64).unsqueeze(-1)  # paths per pixel, pooled
    sums = n1 * ref + box_sums
    squares = (n1 - 1) * n1 * ref_se.square() + n1 * ref.square() + box_squares
    image = sums / n
    stderr = ((squares - n * image.square()).clamp(min=0) / (n - 1) / n).sqrt()
    lum = luminance(image)  # [H, W]
    median = lum[box].median()
    mask = box & (lum > MASK_FACTOR * median)
    fallback = not bool(mask.any())
    if fallback:  # only at tiny sizes
        mask = box & (lum == lum[box].max())
    regions = {"image": torch.ones_like(box), "caustic": mask, "rest": ~mask}
    floor = stderr.square() / (image.square() + EPS)
    rec = {
        "spp": n1,
        "chunks": cfg.reference_chunks,
        "wall_s": info["wall_s"],
        "reused": info["reused"],
        "box": [r0, r1, c0, c1],
        "box_spp": cfg.box_spp,
        "box_pixels": int(box.sum()),
        "box_wall_s": box_info["wall_s"],
        "box_reused": box_info["reused"],
        "box_median_luminance": float(median),
        "mask_pixels": int(mask.sum()),
        "mask_fallback": fallback,
        "mask_mean_luminance": float(lum[mask].mean()),
        "mean_luminance": float(lum.mean()),
        "noise_floor": {r: float(floor[m].mean()) for r, m in regions.items()},
    }
    log(
        f"{scene_name} caustic region: {rec['mask_pixels']} of the box's {rec['box_pixels']} "
        f"pixels; noise floors " + ", ".join(f"{r} {v:.3g}" for r, v in rec["noise_floor"].items())
    )
    return {"image": image, "stderr": stderr, "box": box, "regions": regions, "record": rec}


def mask_picture(scene_name: str, ref: dict, path: Path) -> Path:
    """The reference with the box (yellow) and the caustic region (red) outlined, and a
    zoom on the box: to check by eye that the region is the caustic."""
    plt = _pyplot()
    shown = tonemap(ref["image"]).numpy()
    r0, r1, c0, c1 = ref["record"]["box"]
    h, w = shown.shape[:2]
    crop = (slice(max(r0 - 6, 0), min(r1 + 4, h)), slice(max(c0 - 6, 0), min(c1 + 6, w)))
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.4))
    for ax, view in ((axes[0], (slice(None), slice(None))), (axes[1], crop)):
        ax.imshow(shown[view], interpolation="nearest")
        for region, color in ((ref["box"], "yellow"), (ref["regions"]["caustic"], "red")):
            ax.contour(
                region[view].numpy().astype(float), levels=[0.5], colors=color, linewidths=0.8
            )
        ax.set_axis_off()
    rec = ref["record"]
    axes[0].set_title(
        f"{scene_name} reference ({rec['spp']} spp, +{rec['box_spp']} in the box)", fontsize=9
    )
    axes[1].set_title(
        f"box rows {r0}-{r1 - 1}, columns {c0}-{c1 - 1}; red: {rec['mask_pixels']} pixels > "
        f"{MASK_FACTOR:g}× median",
        fontsize=8,
    )
    return save_figure(fig, path)


# --- 3. equal time ----------------------------------------------------------------------------


def rel_mse(image: Tensor, ref: Tensor, ref_stderr: Tensor, region: Tensor) -> float:
    """mean over ``region``'s pixels and the channels of ((I − R)² − s_R²) / (R² + EPS): the
    method's relMSE, the reference's noise removed."""
    err = (image.double() - ref).square() - ref_stderr.square()
    return float((err / (ref.square() + EPS))[region].mean())


def equal_time_run(
    method: str, scene_name: str, budget: float, seed: int, cfg: argparse.Namespace
) -> tuple[Tensor, dict]:
    """One time-limited render with ``compile=True``: ``(image, record)``."""
    psi, mutation = METHOD_SPECS[method]
    rec: dict = {"method": method, "scene": scene_name, "budget_s": budget, "seed": seed}
    if mutation is not None:
        with Section() as section:
            res = run_pssmlt(scene_name, mutation, seed, budget, cfg)
        image = res.image
        rec |= {
            "acceptance": res.acceptance,
            "large_step_acceptance": res.large_step_acceptance,
            "mutations_per_pixel": res.mutations_per_pixel,
            "mutations": res.num_mutations,
            "bootstrap_s": res.bootstrap_time,
            "normalization": float(res.normalization),
        }
    else:
        done = [0]
        with Section() as section:
            image = render(
                get_scene(scene_name),
                cfg.width,
                cfg.height,
                HUGE_SPP,
                method=psi,
                max_depth=MAX_DEPTH,
                seed=seed,
                batch_paths=PT_BATCH,
                time_limit_s=budget,
                callback=lambda d, total: done.__setitem__(0, d),
                compile=True,
            )
        rec |= {"paths": done[0], "paths_per_pixel": done[0] / (cfg.width * cfg.height)}
    rec |= section.record()
    rec["over_budget"] = rec["wall_s"] > OVER_BUDGET * budget
    return image, rec


def summarize(runs: list[dict]) -> dict:
    """Mean, sd and median of relMSE per region, and the mean run details, over the seeds
    of one (scene, method, budget)."""
    out: dict = {"rel_mse": {}}
    for region in REGIONS:
        values = [r["rel_mse"][region] for r in runs]
        out["rel_mse"][region] = {
            "mean": statistics.fmean(values),
            "sd": statistics.stdev(values) if len(values) > 1 else None,
            "median": statistics.median(values),
        }
    out["wall_s"] = statistics.fmean(r["wall_s"] for r in runs)
    out["disturbed"] = any(r["disturbed"] for r in runs)
    out["over_budget"] = any(r.get("over_budget", False) for r in runs)
    for key in (
        "paths_per_pixel",
        "mutations_per_pixel",
        "acceptance",
        "large_step_acceptance",
        "normalization",
        "bootstrap_s",
    ):
        if key in runs[0]:
            out[key] = statistics.fmean(r[key] for r in runs)
    return out


# --- 4. pictures ------------------------------------------------------------------------------


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def convergence_plot(res: dict, path: Path) -> Path:
    """relMSE against wall time (log-log): a column per scene, rows whole image / caustic."""
    from matplotlib import ticker

    plt = _pyplot()
    scenes, rows = res["scenes"], ("image", "caustic")
    fig, axes = plt.subplots(
        len(rows), len(scenes), figsize=(5.2 * len(scenes), 3.9 * len(rows)), squeeze=False
    )
    for j, scene in enumerate(scenes):
        block = res["equal_time"][scene]
        for i, region in enumerate(rows):
            ax = axes[i, j]
            for method in res["methods"]:
                cells = [block["summary"][method][str(b)] for b in res["budgets"]]
                pts = [
                    (c["wall_s"], c["rel_mse"][region]["mean"], c["rel_mse"][region]["sd"] or 0.0)
                    for c in cells
                ]
                pts = [p for p in pts if p[1] > 0]  # log axis: a noisy estimate can be <= 0
                if pts:
                    x, y, sd = zip(*pts, strict=True)
                    ax.errorbar(
                        x, y, yerr=sd if any(sd) else None, marker="o", capsize=3, label=method
                    )
            floor = block["reference"]["noise_floor"][region]
            if floor > 0:
                ax.axhline(floor, color="gray", ls="--", lw=1, label="reference noise floor")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_major_formatter(ticker.ScalarFormatter())
            ax.xaxis.set_minor_formatter(ticker.NullFormatter())
            ax.set_xticks(res["budgets"])
            ax.set_xlabel("wall time (s)")
            ax.set_ylabel(f"relMSE, {REGIONS[region]}")
            ax.set_title(f"{scene}: {REGIONS[region]}", fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
            if i == 0 and j == 0:
                ax.legend(fontsize=8)
    fig.suptitle(
        f"{res['width']}×{res['height']}, max_depth {MAX_DEPTH}, reference "
        f"{res['reference_spp']} spp PT+MIS, mean ± sd over {res['seeds']} seed(s), "
        f"{res['threads']} thread(s); reference variance subtracted",
        fontsize=10,
    )
    return save_figure(fig, path)


def side_by_side(images: dict[str, Tensor], titles: dict[str, str], ref: dict, path: Path) -> Path:
    """Each image beside the reference (caustic region outlined in red), and a zoom on the
    caustic box below."""
    plt = _pyplot()
    r0, r1, c0, c1 = ref["record"]["box"]
    h, w = ref["image"].shape[:2]
    crop = (slice(max(r0 - 6, 0), min(r1 + 4, h)), slice(max(c0 - 6, 0), min(c1 + 6, w)))
    n = len(images)
    fig, axes = plt.subplots(2, n, figsize=(3.2 * n, 4.6), height_ratios=[3, 1.6], squeeze=False)
    mask = ref["regions"]["caustic"].numpy().astype(float)
    for k, (name, image) in enumerate(images.items()):
        shown = tonemap(image).numpy()
        for ax, view in ((axes[0, k], (slice(None), slice(None))), (axes[1, k], crop)):
            ax.imshow(shown[view], interpolation="nearest")
            if name == "reference":
                ax.contour(mask[view], levels=[0.5], colors="red", linewidths=0.8)
            ax.set_axis_off()
        axes[0, k].set_title(titles[name], fontsize=8)
    return save_figure(fig, path)


# --- report -----------------------------------------------------------------------------------


def _budget(b: float) -> str:
    return f"{b:g} s"


def _g(x: float | None) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.3g}"


def _ratio(summary: dict, a: str, b: str, budget: float, region: str, stat: str = "mean"):
    """``a``'s relMSE over ``b``'s (the ``stat`` over seeds); NaN if either is missing or
    ``b``'s is <= 0."""
    if a not in summary or b not in summary:
        return math.nan
    num = summary[a][str(budget)]["rel_mse"][region][stat]
    den = summary[b][str(budget)]["rel_mse"][region][stat]
    return num / den if den > 0 else math.nan


def _wins(runs: dict, a: str, b: str, budget: float, region: str) -> str:
    """``"k/n"``: the seeds in which ``a``'s relMSE is below ``b``'s."""
    ra, rb = runs[a][str(budget)], runs[b][str(budget)]
    wins = sum(x["rel_mse"][region] < y["rel_mse"][region] for x, y in zip(ra, rb, strict=True))
    return f"{wins}/{len(ra)}"


def _verdict(ratio: float, goal: float) -> str:
    """met / missed for ``ratio <= goal``; a ratio that is NaN (the denominator's relMSE
    <= 0) or <= 0 (the numerator's) compares a value below the reference's resolution."""
    if math.isnan(ratio) or ratio <= 0:
        return "undetermined (a relMSE <= 0: below the reference's noise)"
    return "**met**" if ratio <= goal else "**missed**"


def _best_pssmlt(summary: dict, methods: list[str], budget: float, region: str) -> str | None:
    variants = [m for m in methods if is_pssmlt(m) and m in summary]
    if not variants:
        return None
    return min(variants, key=lambda m: summary[m][str(budget)]["rel_mse"][region]["mean"])


def _pssmlt_call(meta: dict) -> str:
    defaults = inspect.signature(render_pssmlt).parameters
    parts = []
    for key in ("num_chains", "num_bootstrap"):
        value = meta[key]
        if value is None:
            value = f"{defaults[key].default} (default)" if key in defaults else "default"
        parts.append(f"{key}={value}")
    warmup = meta.get("num_warmup")
    warmup = f"{meta['gradient_warmup']} (default)" if warmup is None else warmup
    parts.append(
        f"num_warmup={warmup} for mala / hmc (adaptation steps, not splatted, in the wall time)"
    )
    return ", ".join(parts)


def throughput_report(res: dict) -> list[str]:
    meta, tp = res["meta"], res["throughput"]
    lines = [
        "### 1. Throughput",
        "",
        f"`render(scene, {res['width']}, {res['height']}, spp, method, max_depth={MAX_DEPTH}, "
        "seed=0, compile=...)` and `render_smallpt(smallpt, "
        f"{res['width']}, {res['height']}, spp, max_depth={SMALLPT_DEPTH}, seed=0, "
        "compile=...)` (float64, batches of 65536 paths). *first call*: the wall time of the "
        "process's first call of that row (1 spp; `render_smallpt` 4 spp) — with "
        "`compile=True` it includes `torch.compile`; the vertex kernel is one graph for "
        "every scene, so only the first compiled row of each flag combination pays it (and "
        "torch's on-disk cache can shorten it in later processes). Then spp is doubled until a "
        "render takes a quarter of the target and extrapolated to "
        f"{meta['throughput_s']:g} s; the timed render is repeated {REPEATS} times with "
        "`compile=False` and `True` alternating, and *wall s* is the median.",
        "",
        f"*× smallpt C++* = paths/s ÷ {SMALLPT_CPP_PATHS_PER_S:,}: smallpt's own C++ "
        "(`g++ -O3 -fopenmp`, 2 threads, 256×192, 256 spp in 14.3 s) measured on a 2-core "
        "machine of this kind, **as stated in issue 13, not in this run**. Goal (issue 13): "
        f"`render` pt and `render_smallpt` ≥ {SPEED_GOAL:g}× smallpt's paths/s.",
        "",
        "| function | scene | method | max_depth | compile | spp | paths | first call s | "
        "wall s | paths/s | × smallpt C++ | compile speed-up | goal ≥ 0.5× | load | others |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    goal_parts = []
    for r in tp["pt"]:
        verdict = "-"
        if r["goal"]:
            verdict = "met" if r["x_smallpt_cpp"] >= SPEED_GOAL else "missed"
            goal_parts.append(
                f"`{r['function']}` {r['scene']} {'compiled' if r['compile'] else 'eager'} "
                f"{r['x_smallpt_cpp']:.2f}× ({verdict})"
            )
        lines.append(
            f"| `{r['function']}` | {r['scene']} | `{r['method']}` | {r['max_depth']} | "
            f"{r['compile']} | {r['spp']} | {r['paths']} | "
            + (f"{r['first_call_s']:.1f}" if r["compile"] else "-")
            + f" | {r['wall_s']:.2f} | {r['paths_per_s']:,.0f} | {r['x_smallpt_cpp']:.3f} | "
            + (f"{r['speedup']:.2f}×" if "speedup" in r else "-")
            + f" | {verdict} | {load_cell(r)} |"
        )
    lines += [
        "",
        f"- **Goal (issue 13): `render` pt and `render_smallpt` ≥ {SPEED_GOAL:g}× smallpt's "
        "paths/s**: " + "; ".join(goal_parts),
    ]
    if tp["pssmlt"]:
        lines += [
            "",
            f'PSSMLT on `{PSSMLT_THROUGHPUT_SCENE}`: `render_pssmlt(..., method="pt_mis", '
            f"compile=True, time_limit_s={meta['pssmlt_throughput_s']:g}, mutation=..., "
            f"{_pssmlt_call(meta)})`; mutations/s = `num_mutations / wall_time`, **the "
            f"bootstrap included**; median of {REPEATS} runs (the variants alternating) after "
            f"an untimed {WARMUP_S:g} s call (*first call*, compilation included). The gradient "
            "mutations' warm-up steps (adaptation, not splatted, not counted as mutations) are "
            "inside the wall time too; *chain steps/s* counts them as well "
            "(`(num_mutations + num_warmup · num_chains) / wall_time`).",
            "",
            "| method | mutation | first call s | mutations | warm-up steps | wall s | "
            "bootstrap s | mutations/s | chain steps/s | acceptance | load | others |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in tp["pssmlt"]:
            lines.append(
                f"| {r['method']} | `{r['mutation']}` | {r['first_call_s']:.1f} | "
                f"{r['mutations']} | {r['warmup_steps']} | {r['pssmlt_wall_s']:.2f} | "
                f"{r['bootstrap_s']:.2f} | {r['mutations_per_s']:,.0f} | "
                f"{r['steps_per_s']:,.0f} | {r['acceptance']:.3f} | {load_cell(r)} |"
            )
    return lines


def _cell(c: dict, region: str) -> str:
    s = c["rel_mse"][region]
    sd = "" if s["sd"] is None else f" ± {s['sd']:.3g}"
    flags = (" †" if c["disturbed"] else "") + (" ‡" if c.get("over_budget") else "")
    return f"{s['mean']:.3g}{sd} (med {s['median']:.3g}){flags}"


def equal_time_report(res: dict, scene: str) -> list[str]:
    block, budgets, methods = res["equal_time"][scene], res["budgets"], res["methods"]
    summary, runs, ref = block["summary"], block["runs"], block["reference"]
    r0, r1, c0, c1 = ref["box"]
    nf = ref["noise_floor"]
    lines = [
        "",
        f"#### `{scene}`",
        "",
        f'Reference: `render(..., spp={ref["spp"]}, method="pt_mis", seed={REFERENCE_SEED}, '
        "return_stderr=True, compile=True)`"
        + (f" in {ref['chunks']} chunks (seeds {REFERENCE_SEED} + k)" if ref["chunks"] > 1 else "")
        + f", rendered in {ref['wall_s']:.0f} s"
        + (" (cached, reused)" if ref["reused"] else "")
        + f"; plus {ref['box_spp']} spp in each of the {ref['box_pixels']} pixels of the box "
        f"(rows {r0}–{r1 - 1}, columns {c0}–{c1 - 1}; seed {BOX_SEED}) in "
        f"{ref['box_wall_s']:.0f} s" + (" (cached, reused)" if ref["box_reused"] else "") + ". "
        f"Caustic region: {ref['mask_pixels']} pixels"
        + (
            " (none above the threshold: the box's brightest pixel)"
            if ref["mask_fallback"]
            else f" above {MASK_FACTOR:g}× the box's median luminance "
            f"{ref['box_median_luminance']:.3g}"
        )
        + f", mean luminance {ref['mask_mean_luminance']:.3g} (whole image "
        f"{ref['mean_luminance']:.3g}). Noise floor (subtracted) mean s_R²/(R² + 0.01): whole "
        f"image {nf['image']:.3g}, caustic region {nf['caustic']:.3g}, rest {nf['rest']:.3g}.",
        "",
        "relMSE, mean ± sd (med: median) over seeds; †: a disturbed run in the cell; ‡: a "
        f"run in the cell took more than {OVER_BUDGET:g}× its budget (not equal time).",
        "",
        "| method | region | " + " | ".join(_budget(b) for b in budgets) + " |",
        "|---|---|" + "---|" * len(budgets),
    ]
    for m in methods:
        for region in REGIONS:
            cells = [_cell(summary[m][str(b)], region) for b in budgets]
            lines.append(f"| {m} | {REGIONS[region]} | " + " | ".join(cells) + " |")
    pairs = [("PT+MIS", "PT")]
    pairs += [(m, "PT+MIS") for m in methods if is_pssmlt(m)]
    pairs += [(m, "PSSMLT") for m in methods if is_pssmlt(m) and m != "PSSMLT"]
    pairs = [(a, b) for a, b in pairs if a in summary and b in summary]
    if pairs:
        lines += [
            "",
            "Ratios at equal time: of the means over seeds (of the medians; the seeds in which "
            "the first is lower).",
            "",
            "| ratio | region | " + " | ".join(_budget(b) for b in budgets) + " |",
            "|---|---|" + "---|" * len(budgets),
        ]
        for a, b_ in pairs:
            for region in ("image", "caustic"):
                cells = [
                    f"{_g(_ratio(summary, a, b_, b, region))} "
                    f"({_g(_ratio(summary, a, b_, b, region, 'median'))}; "
                    f"{_wins(runs, a, b_, b, region)})"
                    for b in budgets
                ]
                lines.append(f"| {a} / {b_} | {REGIONS[region]} | " + " | ".join(cells) + " |")
    return lines


def goals_report(res: dict) -> list[str]:
    budgets, methods = res["budgets"], res["methods"]
    lines = ["", "#### Goals (issue 13), from the ratios of the means over seeds", ""]
    # (i) MALA against Kelemen on caustic, whole image
    if "caustic" in res["equal_time"] and {"PSSMLT", "PSSMLT-MALA"} <= set(methods):
        summary = res["equal_time"]["caustic"]["summary"]
        runs = res["equal_time"]["caustic"]["runs"]
        parts = []
        for b in budgets:
            r = _ratio(summary, "PSSMLT-MALA", "PSSMLT", b, "image")
            rm = _ratio(summary, "PSSMLT-MALA", "PSSMLT", b, "image", "median")
            parts.append(
                f"{_verdict(r, MALA_GOAL)} at {_budget(b)} (ratio {_g(r)}, of medians "
                f"{_g(rm)}, lower in {_wins(runs, 'PSSMLT-MALA', 'PSSMLT', b, 'image')} seeds)"
            )
        lines.append(
            f"- **PSSMLT-MALA ≤ {MALA_GOAL:g}× PSSMLT's relMSE on caustic (whole image)**: "
            + "; ".join(parts)
        )
    else:
        lines.append(
            f"- PSSMLT-MALA ≤ {MALA_GOAL:g}× PSSMLT's relMSE on caustic (whole image): not "
            "measured (needs scene caustic and methods PSSMLT, PSSMLT-MALA)"
        )
    # (ii), (iii) the best PSSMLT variant against PT+MIS, per scene
    for region, goal, text in (
        ("caustic", CAUSTIC_GOAL, f"≤ {CAUSTIC_GOAL:g}× PT+MIS's relMSE in the caustic region"),
        ("image", IMAGE_GOAL, "no worse than PT+MIS over the whole image (ratio ≤ 1)"),
    ):
        for scene in res["scenes"]:
            summary = res["equal_time"][scene]["summary"]
            runs = res["equal_time"][scene]["runs"]
            parts = []
            for b in budgets:
                best = _best_pssmlt(summary, methods, b, region)
                if best is None or "PT+MIS" not in summary:
                    parts = ["not measured (needs PT+MIS and a PSSMLT variant)"]
                    break
                r = _ratio(summary, best, "PT+MIS", b, region)
                rm = _ratio(summary, best, "PT+MIS", b, region, "median")
                parts.append(
                    f"{_verdict(r, goal)} at {_budget(b)} by {best} (ratio {_g(r)}, of medians "
                    f"{_g(rm)}, lower in {_wins(runs, best, 'PT+MIS', b, region)} seeds)"
                )
            lines.append(f"- **best PSSMLT variant {text}, `{scene}`**: " + "; ".join(parts))
    return lines


def details_report(res: dict) -> list[str]:
    lines = [
        "",
        "Run details (mean over seeds): actual wall time, paths or mutations per pixel, "
        "PSSMLT's bootstrap time, acceptance, large-step acceptance and normalisation b̂ / the "
        "reference's mean luminance.",
        "",
        "| scene | method | budget | wall s | paths or mutations / pixel | bootstrap s | "
        "acceptance | large-step acceptance | b̂ / reference |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for scene in res["scenes"]:
        block = res["equal_time"][scene]
        for m in res["methods"]:
            for b in res["budgets"]:
                c = block["summary"][m][str(b)]
                if "paths_per_pixel" in c:
                    extra = f"{c['paths_per_pixel']:.1f} paths | - | - | - | -"
                else:
                    extra = (
                        f"{c['mutations_per_pixel']:.1f} mutations | {c['bootstrap_s']:.2f} | "
                        f"{c['acceptance']:.3f} | {_g(c['large_step_acceptance'])} | "
                        f"{c['normalization'] / block['reference']['mean_luminance']:.4f}"
                    )
                lines.append(f"| {scene} | {m} | {_budget(b)} | {c['wall_s']:.2f} | {extra} |")
    return lines


def report(res: dict, rendered_again: bool = False) -> str:
    meta, budgets, seeds = res["meta"], res["budgets"], res["seeds"]
    lines = [
        "## Renderer: path-tracer throughput, PT vs PSSMLT at equal time (issue 13)",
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
        f"benchmark's own {res['threads']} thread(s) count in it) and *others* the number of "
        "cores other processes kept busy (from `/proc/stat`; the most over a row's repeats; "
        f"> {DISTURBED_CORES}: **disturbed**).",
        "",
        *throughput_report(res),
        "",
        f"### 2. Equal-time relMSE ({res['width']}×{res['height']}, max_depth {MAX_DEPTH})",
        "",
        "relMSE = mean over a region's pixels and the channels of ((I − R)² − s_R²) / "
        "(R² + 0.01), R the reference and s_R its per-pixel standard error, over the whole "
        "image, the caustic region and the rest (every pixel outside the caustic region). The "
        "method's image and R are independent, so subtracting s_R² removes the reference's own "
        "variance: the numerator is unbiased for the method's squared error. The weight "
        "1/(R² + 0.01) still uses the noisy R, so reference noise can still inflate values "
        "close to the noise floor, mean s_R²/(R² + 0.01). The caustic region — the pixels of "
        "the floor area in front of the glass ball whose reference luminance is above "
        f"{MASK_FACTOR:g}× that area's median — has few pixels, so that area gets "
        f"{res['box_spp']} extra reference paths per pixel (u[:, :2] stratified in the pixel, "
        '`PathTracer(scene, W, H, "pt_mis", 16, compile=True)`), pooled with the reference.',
        "",
        "Every method traces with `compile=True`, after one untimed "
        f"{WARMUP_S:g} s render of every method on every scene (compilation outside the "
        f'budgets). PT / PT+MIS: `render(..., spp=1<<20, method="pt" / "pt_mis", '
        f"batch_paths={PT_BATCH}, time_limit_s=budget)`; PSSMLT*: `render_pssmlt(..., "
        f'method="pt_mis", time_limit_s=budget, mutation=..., {_pssmlt_call(meta)})` with '
        '`mutation="kelemen"` (PSSMLT: the default, Kelemen\'s mixture), `"mala"` '
        '(PSSMLT-MALA), `"hmc"` (PSSMLT-HMC), the bootstrap inside the budget. '
        + (f"{seeds} seeds (0..{seeds - 1}) per cell" if seeds > 1 else "One seed (0) per cell")
        + "; scenes and methods interleaved per (budget, seed).",
    ]
    for scene in res["scenes"]:
        lines += equal_time_report(res, scene)
    lines += goals_report(res)
    lines += details_report(res)
    pictures = ", ".join(f"`{p}`" for p in meta["equal_time_png"].values())
    lines += [
        "",
        f"Convergence plot (relMSE against wall time, log-log; whole image and caustic region "
        f"per scene): `{meta['convergence_png']}`; the images at {_budget(budgets[-1])} "
        f"(seed 0) beside the reference (caustic region in red): {pictures}.",
        "",
        f"Total {meta['total_s']:.0f} s.",
    ]
    return "\n".join(lines)


def _rel(path: Path) -> Path:
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


# --- main -------------------------------------------------------------------------------------


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke run (tiny settings, < 2 min)")
    p.add_argument("--output", help="report file (default benchmarks/RESULTS.md; --quick: none)")
    p.add_argument(
        "--work-dir",
        default="/tmp/genmcmc_bench_render",
        help="results.json, mask pictures, --quick's plots (default %(default)s)",
    )
    p.add_argument(
        "--cache-dir", help="reference cache (default benchmarks/cache; --quick: WORK_DIR/cache)"
    )
    p.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    p.add_argument(
        "--scenes",
        nargs="+",
        default=["caustic", "smallpt"],
        choices=sorted(SCENES),
        help="equal-time scenes (default caustic smallpt)",
    )
    p.add_argument(
        "--methods",
        nargs="+",
        choices=list(METHOD_SPECS),
        help=f"equal-time methods (default {' '.join(DEFAULT_METHODS)})",
    )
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
        "--box-spp",
        type=int,
        help="extra reference paths per pixel of the caustic box (default 4096, --quick 512)",
    )
    p.add_argument("--budgets", type=float, nargs="+", help="seconds (default 8 32, --quick 1)")
    p.add_argument("--seeds", type=int, help="seeds per equal-time cell (default 3, --quick 1)")
    p.add_argument(
        "--throughput-s",
        type=float,
        help="seconds of each timed throughput render (default 3, --quick 0.3)",
    )
    p.add_argument(
        "--num-chains", type=int, help="PSSMLT chains (default render_pssmlt's, --quick 256)"
    )
    p.add_argument(
        "--num-bootstrap",
        type=int,
        help="PSSMLT bootstrap paths (default render_pssmlt's, --quick 8192)",
    )
    p.add_argument(
        "--num-warmup",
        type=int,
        help="warm-up steps of the mala / hmc mutations (default render_pssmlt's, --quick 8)",
    )
    p.add_argument(
        "--report-only",
        action="store_true",
        help="render the block again from --work-dir/results.json (no rendering)",
    )
    args = p.parse_args(argv)
    q = 1 if args.quick else 0
    for name, values in DEFAULTS.items():
        if getattr(args, name, None) is None:
            setattr(args, name, values[q])
    args.methods = list(dict.fromkeys(args.methods or DEFAULT_METHODS))
    args.scenes = list(dict.fromkeys(args.scenes))
    args.budgets = sorted(set(args.budgets))
    args.work_dir = Path(args.work_dir).resolve()
    if args.cache_dir is None:
        args.cache_dir = args.work_dir / "cache" if args.quick else ROOT / "benchmarks" / "cache"
    args.cache_dir = Path(args.cache_dir).resolve()
    pictures = args.work_dir if args.quick else ROOT / "docs" / "img"
    args.convergence_png = pictures / "render_convergence.png"
    args.equal_time_png = {s: pictures / f"render_equal_time_{s}.png" for s in args.scenes}
    if args.seeds < 1 or args.threads < 1 or min(args.budgets) <= 0 or args.throughput_s <= 0:
        p.error("--seeds and --threads must be >= 1, the budgets and --throughput-s > 0")
    k = args.reference_chunks
    if k < 1 or args.reference_spp % k or args.reference_spp // k < 2 or args.box_spp < 2:
        p.error(
            f"--reference-spp {args.reference_spp} must be a multiple of --reference-chunks {k} "
            "(>= 1) with at least 2 spp per chunk, and --box-spp >= 2"
        )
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
        "scenes": args.scenes,
        "methods": args.methods,
        "width": args.width,
        "height": args.height,
        "threads": args.threads,
        "seeds": args.seeds,
        "budgets": args.budgets,
        "reference_spp": args.reference_spp,
        "box_spp": args.box_spp,
    }

    # 1. throughput: each row's compile=False and compile=True back to back
    pairs = [("render", s, m) for s in ("smallpt", "caustic") for m in ("pt", "pt_mis")]
    pairs.append(("render_smallpt", "smallpt", "pt"))
    res["throughput"] = {
        "pt": [row for pair in pairs for row in throughput_pair(*pair, args)],
        "pssmlt": pssmlt_throughput([m for m in args.methods if is_pssmlt(m)], args),
    }

    # 2. references, pooled with the caustic box's extra paths
    refs = {}
    for scene in args.scenes:
        refs[scene] = pooled_reference(scene, args)
        path = mask_picture(scene, refs[scene], args.work_dir / f"reference_{scene}_mask.png")
        log(f"wrote {path}")

    # 3. equal time: warm every method up on every scene (untimed), then interleave
    warmup = {}
    for scene in args.scenes:
        for m in args.methods:
            t0 = time.perf_counter()
            equal_time_run(m, scene, WARMUP_S, 0, args)
            warmup[f"{scene} {m}"] = time.perf_counter() - t0
            log(f"warm-up {scene} {m}: {warmup[f'{scene} {m}']:.1f} s")
    runs = {s: {m: {str(b): [] for b in args.budgets} for m in args.methods} for s in args.scenes}
    last_images: dict[str, dict[str, Tensor]] = {s: {} for s in args.scenes}
    for b in args.budgets:
        for seed in range(args.seeds):
            for scene in args.scenes:
                ref = refs[scene]
                for m in args.methods:  # interleaved, so that load drifts hit every method alike
                    image, rec = equal_time_run(m, scene, b, seed, args)
                    rec["rel_mse"] = {
                        r: rel_mse(image, ref["image"], ref["stderr"], region)
                        for r, region in ref["regions"].items()
                    }
                    runs[scene][m][str(b)].append(rec)
                    log(
                        f"{b:g} s seed {seed} {scene} {m}: relMSE "
                        + ", ".join(f"{r} {v:.4g}" for r, v in rec["rel_mse"].items())
                        + f" in {rec['wall_s']:.2f} s"
                    )
                    if b == args.budgets[-1] and seed == 0:
                        last_images[scene][m] = image
    res["warmup_s"] = warmup
    res["equal_time"] = {
        s: {
            "reference": refs[s]["record"],
            "runs": runs[s],
            "summary": {m: {k: summarize(v) for k, v in runs[s][m].items()} for m in args.methods},
        }
        for s in args.scenes
    }

    # 4. pictures
    convergence_plot(res, args.convergence_png)
    for scene in args.scenes:
        ref = refs[scene]
        titles = {
            "reference": f"reference ({args.reference_spp} spp PT+MIS,\n+{args.box_spp} in the "
            "box; red: caustic region)"
        }
        for m in args.methods:
            score = runs[scene][m][str(args.budgets[-1])][0]["rel_mse"]
            titles[m] = (
                f"{m}, {args.budgets[-1]:g} s\nrelMSE {score['image']:.3g}, caustic "
                f"{score['caustic']:.3g}"
            )
        side_by_side(
            {"reference": ref["image"], **last_images[scene]},
            titles,
            ref,
            args.equal_time_png[scene],
        )
        np.savez(
            args.work_dir / f"equal_time_images_{scene}.npz",
            reference=ref["image"].numpy(),
            caustic_region=ref["regions"]["caustic"].numpy(),
            **{m: im.numpy() for m, im in last_images[scene].items()},
        )
    log(f"wrote {args.convergence_png} and {', '.join(map(str, args.equal_time_png.values()))}")

    res["meta"] = {
        "date": _now(),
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
        "num_warmup": args.num_warmup,
        "gradient_warmup": GRADIENT_WARMUP,
        "convergence_png": str(_rel(args.convergence_png)),
        "equal_time_png": {s: str(_rel(p)) for s, p in args.equal_time_png.items()},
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
