"""Step time of the SGLD family against torch.optim on a ~1M-parameter MLP, on the CPU.

    python benchmarks/optim.py            # full run, writes the optim block of RESULTS.md
    python benchmarks/optim.py --quick    # smoke run (<= 30 s), prints only
    python benchmarks/optim.py --output other.md

1. ``optimizer.step()`` alone, with fixed gradients: SGLD, PSGLD, SGHMC against
   ``torch.optim.SGD(foreach=True)`` (plain and with momentum) and
   ``torch.optim.RMSprop(foreach=True)``; best and median ms of round-robin repeats after
   warm-up, and the ratio to SGD (the goal is <= 1.2x; reported, never asserted);
2. a full forward / backward / step of the same MLP for context;
3. where SGLD's step time goes: its parts timed one by one, a ``torch.profiler`` table, and
   prototypes (defined here, not in the library) of the changes that would make it cheaper.

Only the block between ``<!-- BEGIN optim -->`` and ``<!-- END optim -->`` of the report
file is written (the markers are appended if absent); the rest of the file belongs to
``benchmarks/samplers.py``.
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import torch
from report import loadavg, machine, write_block
from torch import Tensor, nn

from genmcmc.optim import PSGLD, SGHMC, SGLD

ROOT = Path(__file__).resolve().parent.parent
WIDTHS = (784, 1024, 256, 10)  # 1,068,810 parameters in 6 tensors
BATCH = 128
NUM_DATA = 60_000
SETTINGS = {  # name: (full run, --quick)
    "repeats": (30, 3),
    "call_s": (0.05, 0.03),
    "warmup_steps": (10, 3),
    "profile_steps": (20, 5),
}


def log(message: str) -> None:
    print(f"[optim bench] {message}", file=sys.stderr, flush=True)


def mlp() -> nn.Module:
    torch.manual_seed(0)
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(zip(WIDTHS[:-1], WIDTHS[1:], strict=True)):
        layers += [nn.Linear(fan_in, fan_out)] + ([nn.ReLU()] if i < len(WIDTHS) - 2 else [])
    return nn.Sequential(*layers)


# --- prototypes of the suggested library changes (benchmark-only) ---------------------------


CHUNK = 32768  # torch's GRAIN_SIZE: an elementwise op on at most this many runs on one thread


class SuggestedSGLD(SGLD):
    """SGLD with the changes suggested in the report, for measuring them; not the library.

    - no ``∇U`` copy of the gradients: ``θ ← (1 − ηλ/2) θ − (ηN/2) g + √(ηT) ξ`` in place;
    - that whole update is done chunk by chunk (``CHUNK`` elements; the noise drawn into a
      reused buffer with ``normal_``), so no parameter-sized noise tensor is allocated and
      a chunk's parameters and noise stay in the cache of the core that updates it; with
      ``threads > 1`` the chunks are dealt round robin to that many threads (always the
      same chunks to the same thread), each thread with its own generator.
    """

    def __init__(self, *args, threads: int = 1, **kwargs):
        super().__init__(*args, **kwargs)
        self.threads = threads
        self._pool = ThreadPoolExecutor(threads) if threads > 1 else None
        self._chunk_generators = [
            torch.Generator().manual_seed(self._seed + 1000 + i) for i in range(threads)
        ]
        self._buffers = [torch.empty(CHUNK) for _ in range(threads)]

    def _chunked_update(
        self, params: list[Tensor], grads: list[Tensor], decay: float, drift: float, std: float
    ) -> None:
        """``θ ← decay θ + drift g + std ξ`` chunk by chunk; every chunk is updated by one
        thread, always the same one, so its cache lines stay in one core."""
        chunks = [
            (c, gc)
            for p, g in zip(params, grads, strict=True)
            for c, gc in zip(p.view(-1).split(CHUNK), g.reshape(-1).split(CHUNK), strict=True)
        ]

        @torch.no_grad()  # grad mode is thread-local
        def work(i: int) -> None:
            buffer, generator = self._buffers[i], self._chunk_generators[i]
            for chunk, grad in chunks[i :: self.threads]:
                if decay != 1.0:
                    chunk.mul_(decay)
                chunk.add_(grad, alpha=drift)
                if std:
                    chunk.add_(buffer[: chunk.numel()].normal_(generator=generator), alpha=std)

        if self._pool is None:
            work(0)
        else:
            list(self._pool.map(work, range(self.threads)))

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        self._check_finite()
        for group in self.param_groups:
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            lr, temperature = group["lr"], group["temperature"]
            std = math.sqrt(lr * temperature) if group["add_noise"] else 0.0
            decay = 1.0 - lr * group["prior_precision"] / 2
            drift = -lr * group["num_data"] / 2
            self._chunked_update(params, [p.grad for p in params], decay, drift, std)
        return loss


# --- cases -------------------------------------------------------------------------------

SGLD_KW = dict(lr=1e-6, num_data=NUM_DATA, seed=0)
OPTIMIZERS: dict[str, Callable[[list[Tensor]], torch.optim.Optimizer]] = {
    "`torch.optim.SGD(foreach=True)`": lambda p: torch.optim.SGD(p, lr=1e-3, foreach=True),
    "`torch.optim.SGD(momentum=0.9, foreach=True)`": lambda p: torch.optim.SGD(
        p, lr=1e-3, momentum=0.9, foreach=True
    ),
    "`torch.optim.RMSprop(foreach=True)`": lambda p: torch.optim.RMSprop(p, lr=1e-3, foreach=True),
    "`SGLD`": lambda p: SGLD(p, **SGLD_KW),
    "`PSGLD`": lambda p: PSGLD(p, **SGLD_KW),
    "`SGHMC`": lambda p: SGHMC(p, **SGLD_KW),
    "`SGLD(temperature=0)` (no noise)": lambda p: SGLD(p, temperature=0.0, **SGLD_KW),
}
SGD_NAME, MOMENTUM_NAME, RMSPROP_NAME = list(OPTIMIZERS)[:3]
PEERS = {"`SGLD`": SGD_NAME, "`PSGLD`": RMSPROP_NAME, "`SGHMC`": MOMENTUM_NAME}
PROTOTYPES: dict[str, Callable[[list[Tensor]], torch.optim.Optimizer]] = {
    "prototype `SuggestedSGLD`: in-place update per chunk, 1 thread": lambda p: SuggestedSGLD(
        p, **SGLD_KW
    ),
    "prototype `SuggestedSGLD(threads=2)`: the chunks on 2 threads": lambda p: SuggestedSGLD(
        p, threads=2, **SGLD_KW
    ),
}


def fixed_grads(model: nn.Module) -> None:
    generator = torch.Generator().manual_seed(1)
    for p in model.parameters():
        p.grad = 1e-3 * torch.randn(p.shape, generator=generator)


def time_block(fn: Callable[[], None], steps: int) -> float:
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - start) / steps


def calibrate(fn: Callable[[], None], cfg: SimpleNamespace) -> int:
    per_step = time_block(fn, 3)
    return max(3, min(2000, round(cfg.call_s / max(per_step, 1e-7))))


def round_robin(cases: dict[str, Callable[[], None]], cfg: SimpleNamespace, what: str):
    """Per case: warm-up, a calibrated block length, then ``repeats`` timed blocks taken
    round robin over the cases (a burst of load disturbs one repeat of each)."""
    steps = {}
    for name, fn in cases.items():
        for _ in range(cfg.warmup_steps):
            fn()
        steps[name] = calibrate(fn, cfg)
    times: dict[str, list[float]] = {name: [] for name in cases}
    for r in range(cfg.repeats):
        log(f"{what}: round {r + 1}/{cfg.repeats}, load {os.getloadavg()[0]:.2f}")
        for name, fn in cases.items():
            times[name].append(time_block(fn, steps[name]))
    return {n: (min(t), statistics.median(t), max(t), steps[n]) for n, t in times.items()}


def step_cases(optimizers: dict) -> dict[str, Callable[[], None]]:
    cases = {}
    for name, make in optimizers.items():
        model = mlp()
        fixed_grads(model)
        cases[name] = make(list(model.parameters())).step
    return cases


def full_cases(optimizers: dict) -> dict[str, Callable[[], None]]:
    generator = torch.Generator().manual_seed(2)
    x = torch.randn(BATCH, WIDTHS[0], generator=generator)
    y = torch.randint(0, WIDTHS[-1], (BATCH,), generator=generator)
    cases = {}
    for name, make in {"forward + backward only (no step)": None, **optimizers}.items():
        model = mlp()
        optimizer = make(list(model.parameters())) if make is not None else None

        def train_step(model=model, optimizer=optimizer):
            model.zero_grad(set_to_none=True)
            nn.functional.cross_entropy(model(x), y).backward()
            if optimizer is not None:
                optimizer.step()

        cases[name] = train_step
    return cases


# --- where SGLD's time goes --------------------------------------------------------------


PARTS = {  # the parts of an SGLD step timed one by one
    "total": "`SGLD.step()` in total",
    "check": "`_check_finite()`: one fused `_foreach_norm` per tensor + 1 sync",
    "grad_u": "`∇U = _foreach_mul(grads, N)` (allocates a copy)",
    "drift": "drift `_foreach_add_(params, ∇U, alpha=-η/2)`",
    "noise": "`_noise()`: one `torch.randn` per parameter",
    "noise_add": "noise `_foreach_add_(params, ξ, alpha=√(ηT))` (ξ drawn once, reused)",
    "noise_and_add": "`_noise()` + that `_foreach_add_`, as in the step",
    "exact_check": "the exact check it replaced: `isfinite(g).all()` per tensor + 1 sync",
    "flat": "one `normal_` into a preallocated flat buffer (no add)",
    "flat_add": "that `normal_` + `_foreach_add_` of its views (2 threads read what 1 wrote)",
    "chunked": f"suggested update per {CHUNK}-element chunk (drift + `normal_` + `add_`), 1 thread",
    "chunked_2": "suggested update, the same chunks on 2 threads (2 generators)",
}


def breakdown(cfg: SimpleNamespace) -> dict[str, tuple[float, float, float, int]]:
    model = mlp()
    fixed_grads(model)
    params = [p.detach() for p in model.parameters()]
    grads = [p.grad for p in model.parameters()]
    optimizer = SGLD(list(model.parameters()), **SGLD_KW)
    suggested, threaded = (
        SuggestedSGLD(params, **SGLD_KW),
        SuggestedSGLD(params, threads=2, **SGLD_KW),
    )
    sizes = [p.numel() for p in params]
    flat = torch.empty(sum(sizes))
    views = [v.view_as(p) for v, p in zip(flat.split(sizes), params, strict=True)]
    generator = torch.Generator().manual_seed(0)
    noise = optimizer._noise(params)
    zeros = [torch.zeros_like(p) for p in params]

    def flat_then_add():
        flat.normal_(generator=generator)
        torch._foreach_add_(params, views, alpha=1e-12)

    parts = {
        "total": optimizer.step,
        "check": optimizer._check_finite,
        "grad_u": lambda: torch._foreach_mul(grads, float(NUM_DATA)),
        "drift": lambda: torch._foreach_add_(params, grads, alpha=-1e-12),
        "noise": lambda: optimizer._noise(params),
        "noise_add": lambda: torch._foreach_add_(params, noise, alpha=1e-12),
        "noise_and_add": lambda: torch._foreach_add_(params, optimizer._noise(params), alpha=1e-12),
        "exact_check": lambda: bool(torch.stack([torch.isfinite(g).all() for g in grads]).all()),
        "flat": lambda: flat.normal_(generator=generator),
        "flat_add": flat_then_add,
        "chunked": lambda: suggested._chunked_update(params, zeros, 1.0, 0.0, 1e-12),
        "chunked_2": lambda: threaded._chunked_update(params, zeros, 1.0, 0.0, 1e-12),
    }
    assert set(parts) == set(PARTS)
    parts = {name: torch.no_grad()(fn) for name, fn in parts.items()}
    result = round_robin(parts, cfg, "breakdown")
    threaded._pool.shutdown()
    return result


def profile_table(cfg: SimpleNamespace, rows: int = 8) -> list[str]:
    model = mlp()
    fixed_grads(model)
    optimizer = SGLD(list(model.parameters()), **SGLD_KW)
    for _ in range(cfg.warmup_steps):
        optimizer.step()
    sessions = []
    for _ in range(3):  # keep the least disturbed of 3 profiling sessions
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
            for _ in range(cfg.profile_steps):
                optimizer.step()
        events = [e for e in prof.key_averages() if e.key.startswith("aten::")]
        sessions.append((sum(e.self_cpu_time_total for e in events), events))
    total, events = min(sessions, key=lambda session: session[0])
    events.sort(key=lambda e: e.self_cpu_time_total, reverse=True)
    lines = [
        f"`torch.profiler` over {cfg.profile_steps} `SGLD.step()` calls, the least disturbed "
        "of 3 sessions (self CPU time of aten ops, per step; the profiler adds overhead):",
        "",
        "| op | calls/step | self ms/step | share |",
        "|---|---|---|---|",
    ]
    for e in events[:rows]:
        lines.append(
            f"| `{e.key}` | {e.count / cfg.profile_steps:g} | "
            f"{e.self_cpu_time_total / 1e3 / cfg.profile_steps:.3f} | "
            f"{100 * e.self_cpu_time_total / total:.0f}% |"
        )
    return lines + [""]


# --- report ------------------------------------------------------------------------------


def git_revision() -> str:
    env = dict(os.environ, GIT_OPTIONAL_LOCKS="0")  # read only

    def git(*args):
        run = subprocess.run(["git", *args], cwd=ROOT, env=env, capture_output=True, text=True)
        return run.stdout.strip() if run.returncode == 0 else None

    revision = git("rev-parse", "--short", "HEAD") or "unknown"
    return revision + (" + uncommitted changes" if git("status", "--porcelain", "-uno") else "")


def ms(seconds: float) -> str:
    return f"{seconds * 1e3:.3f}"


def timing_table(result: dict, baseline: str, peers: dict[str, str] | None = None) -> list[str]:
    base = result[baseline][0]
    head = "| optimizer | best ms | median ms | worst ms | steps/repeat | best / SGD |"
    rule = "|---|---|---|---|---|---|"
    if peers is not None:
        head, rule = head + " best / torch peer |", rule + "---|"
    lines = [head, rule]
    for name, (best, median, worst, steps) in result.items():
        row = f"| {name} | {ms(best)} | {ms(median)} | {ms(worst)} | {steps} | {best / base:.2f}x |"
        if peers is not None:
            peer = peers.get(name)
            row += f" {best / result[peer][0]:.2f}x vs {peer} |" if peer else " |"
        lines.append(row)
    return lines + [""]


def report(cfg, command, step_result, full_result, parts, profile_lines, began, load) -> str:
    n_params = sum(p.numel() for p in mlp().parameters())
    sgd, full_sgd = step_result[SGD_NAME][0], full_result[SGD_NAME][0]
    worst_ratio = max(step_result[n][0] / sgd for n in PEERS)
    total = parts["total"][0]
    lines = [
        "## SGLD family: optimizer step time",
        "",
        f"- date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"- command: `{command}`",
        f"- machine: {machine()}; device `cpu`",
        f"- torch {torch.__version__}, Python {platform.python_version()}, git {git_revision()}",
        f"- load average (1, 5, 15 min) at start: {load}; other processes may share this machine",
        "",
    ]
    if cfg.quick:
        lines += ["**Quick smoke run: short timings, not for comparison.**", ""]
    spread = max(median / best for best, median, _, _ in step_result.values())
    if spread > 1.5:
        lines += [
            f"**Disturbed run: a case's median is {spread:.1f}x its best (other load on the "
            "machine); the best times are the least disturbed, ratios may still be off.**",
            "",
        ]
    lines += [
        f"MLP {'-'.join(map(str, WIDTHS))} with ReLU: {n_params:,} float32 parameters in "
        f"{2 * (len(WIDTHS) - 1)} tensors. SGLD family: `lr=1e-6, num_data={NUM_DATA}, seed=0` "
        "(temperature 1, no prior; PSGLD alpha 0.99, SGHMC friction 0.1). Times are ms per "
        f"call; each case gets {cfg.warmup_steps} untimed warm-up calls, then {cfg.repeats} "
        f"repeats of a block of calls (block length calibrated to ~{cfg.call_s} s), round "
        "robin over the cases; best / median / worst are over the repeats' per-call means. "
        "The goal for the SGLD family is best / SGD <= 1.2x (reported, not asserted).",
        "",
        "### `optimizer.step()` alone (fixed gradients)",
        "",
    ]
    lines += timing_table(step_result, SGD_NAME, PEERS)
    lines += [
        f"Worst of SGLD / PSGLD / SGHMC over SGD: **{worst_ratio:.1f}x** (goal 1.2x).",
        "",
        f"### Full training step (batch {BATCH}: `zero_grad`, forward, cross-entropy, "
        "backward, `step()`)",
        "",
    ]
    lines += timing_table(full_result, SGD_NAME)
    lines += [
        "### Where `SGLD.step()`'s time goes",
        "",
        "Each part of the step timed alone on the same parameters and gradients (same "
        "protocol); the share is of the best `SGLD.step()` time.",
        "",
        "| part | best ms | median ms | share of step |",
        "|---|---|---|---|",
    ]
    for key, (best, median, _, _) in parts.items():
        lines.append(f"| {PARTS[key]} | {ms(best)} | {ms(median)} | {100 * best / total:.0f}% |")
    lines += [""] + profile_lines
    best = {key: value[0] for key, value in parts.items()}
    noise, noise_add, check, exact_check = (
        best[k] for k in ("noise", "noise_and_add", "check", "exact_check")
    )
    flat, flat_add, chunked = best["flat"], best["flat_add"], (best["chunked"], best["chunked_2"])
    proto = [step_result[name][0] for name in PROTOTYPES]
    lines += [
        f"Reading: the noise is the step. Drawing {n_params:,} Gaussians with torch's CPU "
        f"generator (mt19937 + Box-Muller, one thread) takes {ms(noise)} ms, {noise / sgd:.0f}x "
        f"a whole SGD step; drawing them and adding them as the step does takes "
        f"{ms(noise_add)} ms: when a 2-thread `add_` reads noise that one thread has just "
        f"written, every cache line crosses cores ({ms(flat)} ms for a `normal_` alone, "
        f"{ms(flat_add)} ms with the add). The finiteness check costs {ms(check)} ms "
        f"({check / sgd:.1f}x an SGD step; the per-element check it replaced: "
        f"{ms(exact_check)} ms). "
        f"Updating chunk by chunk ({CHUNK} elements: drift, noise into a reused buffer, add) "
        f"takes {ms(chunked[0])} ms on one thread and {ms(chunked[1])} ms on two; the "
        f"prototypes that combine the changes take {ms(proto[0])} ms and {ms(proto[1])} ms "
        f"per step ({proto[0] / sgd:.0f}x and {proto[1] / sgd:.0f}x SGD, against "
        f"{step_result['`SGLD`'][0] / sgd:.0f}x now). Even the fastest update measured "
        f"({ms(min(chunked))} ms) is {min(chunked) / sgd:.0f}x an SGD step, which is one "
        "bandwidth-bound pass: drawing one Gaussian per parameter per step keeps a CPU SGLD "
        "step far above 1.2x of SGD whatever else changes. In a full training step "
        f"(second table) SGLD costs {full_result['`SGLD`'][0] / full_sgd:.2f}x SGD now, "
        f"the threaded prototype {full_result[list(PROTOTYPES)[1]][0] / full_sgd:.2f}x.",
        "",
        f"Total benchmark time {time.perf_counter() - began:.0f} s; load average at the end: "
        f"{loadavg()}.",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run (<= 30 s)")
    parser.add_argument("--threads", type=int, help="torch.set_num_threads (default: torch's)")
    parser.add_argument(
        "--output", help="report file (default benchmarks/RESULTS.md; --quick: none)"
    )
    args = parser.parse_args(argv)
    output = args.output or (None if args.quick else str(ROOT / "benchmarks" / "RESULTS.md"))
    settings = {k: v[1 if args.quick else 0] for k, v in SETTINGS.items()}
    cfg = SimpleNamespace(quick=args.quick, **settings)
    torch.set_default_dtype(torch.float32)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    command = " ".join(["python benchmarks/optim.py", *(sys.argv[1:] if argv is None else argv)])
    began, load = time.perf_counter(), loadavg()
    step_result = round_robin(step_cases({**OPTIMIZERS, **PROTOTYPES}), cfg, "step")
    full_result = round_robin(full_cases({**OPTIMIZERS, **PROTOTYPES}), cfg, "full step")
    parts = breakdown(cfg)
    profile_lines = profile_table(cfg)
    block = report(cfg, command, step_result, full_result, parts, profile_lines, began, load)
    print(block)
    if output:
        write_block(Path(output), "optim", block)
        log(f"wrote the optim block of {output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
