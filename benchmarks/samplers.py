"""Benchmarks of the genmcmc sampler registry; prints a Markdown report.

    python benchmarks/samplers.py                  # full run, writes benchmarks/RESULTS.md
    python benchmarks/samplers.py --quick          # smoke run (<= 1 min), prints only
    python benchmarks/samplers.py --device cuda --output benchmarks/RESULTS.md
    python benchmarks/samplers.py --peers          # vs NumPyro, BlackJAX, Pyro ([bench] extra):
                                                   # its own block of benchmarks/RESULTS.md

Sections: 1. throughput, 2. adapted HMC efficiency, 3. MALA overhead, 4. host-device syncs
(NUTS: per doubling, not per leapfrog step); with ``--peers``, 5. NUTS / ChEES / HMC against
the peers on the same targets (benchmarks/peers.py) and MALA's throughput against BlackJAX's.
Times are never asserted, but the run exits with status 1 if an adjusted sampler syncs in the
``sample()`` loop with progress=False more than allowed (section 4).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import functools
import io
import itertools
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import torch
from torch import Tensor

from genmcmc import diagnostics
from genmcmc.samplers import MALA, SAMPLERS, build, sample
from genmcmc.samplers.driver import REFRESH_EVERY
from genmcmc.targets import Gaussian
from genmcmc.targets.base import from_log_prob, log_prob_and_score

sys.path.insert(0, str(Path(__file__).resolve().parent))  # report.py and peers.py beside this
from report import Section, load_cell, write_block  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SHAPES = [(c, d) for c in (1, 64, 4096) for d in (2, 100)]
SYNC_METHODS = ("item", "__bool__", "__float__", "__int__", "__index__", "tolist")
SETTINGS = {  # name: (full run, --quick)
    "repeats": (5, 2),  # timed calls (at least) of every measurement
    "budget_s": (60, 5),  # seconds for extra repeats of the HMC runs, of the MALA overheads
    "throughput_budget_s": (180, 10),  # the same for all throughput cases together
    "call_s": (0.2, 0.02),  # seconds per throughput call
    "hmc_steps": (1000, 200),  # HMC warm-up steps and draws
    "overhead_calls": (15, 5),  # calls per MALA overhead measurement
}


def std_normal_log_prob(x: Tensor) -> Tensor:
    return -0.5 * x.square().sum(1)


AUTOGRAD, CLOSED_FORM = "log_prob only (autograd score)", "closed-form score"
TARGETS = {  # N(0, I): score by autograd, or in closed form
    AUTOGRAD: from_log_prob(std_normal_log_prob),
    CLOSED_FORM: SimpleNamespace(log_prob=std_normal_log_prob, score=torch.neg),
}


def fixed_params(name: str, d: int) -> dict:
    """Reasonable non-adapted parameters on N(0, I_d) (``compose``: a random mixture of those
    ``mh`` and ``mala`` kernels)."""
    if name == "compose":
        return {"kernels": (build("mh", **fixed_params("mh", d)), MALA(**fixed_params("mala", d)))}
    return {
        "mh": {"scale": round(2.38 / math.sqrt(d), 4)},
        "ula": {"step_size": 0.05},
        "mala": {"step_size": round(0.8 * d ** (-1 / 3), 4)},
        "annealed_langevin": {"step_size": 0.01, "initial_temperature": 10.0},
        "hmc": {"step_size": 0.2, "num_steps": 10},
        "nuts": {"step_size": 0.2, "max_tree_depth": 10},
        "chees": {"step_size": 0.2, "trajectory_length": 2.0},
    }[name]


def start_state(c: int, d: int, device) -> Tensor:
    return torch.randn(c, d, generator=torch.Generator().manual_seed(0)).to(device, torch.float32)


def timed(fn, device) -> float:
    """Wall seconds of ``fn()``, the device synchronised before and after."""
    sync = torch.cuda.synchronize if device.type == "cuda" else lambda: None
    sync()
    start = time.perf_counter()
    fn()
    sync()
    return time.perf_counter() - start


def section(title: str, text: str | None, header: str, rows: list[list]) -> list[str]:
    """A heading, an optional paragraph and a Markdown table (``header`` is "a|b|c")."""
    lines = [title, ""] + ([text, ""] if text else []) + [f"| {header.replace('|', ' | ')} |"]
    lines.append("|" + "---|" * (header.count("|") + 1))
    return lines + ["| " + " | ".join(map(str, row)) + " |" for row in rows] + [""]


def rate(value: float) -> str:
    scale, unit = next(((s, u) for s, u in ((1e6, " M"), (1e3, " k")) if value >= s), (1, ""))
    return f"{value / scale:.3g}{unit}"


def best_times(fns: list, minimum: int, budget_s: float, what: str) -> tuple[list[float], str]:
    """The best time of each of ``fns`` (each returns seconds) and how it was measured."""
    times, start = [[] for _ in fns], time.perf_counter()
    for r in itertools.count():
        todo = [i for i, t in enumerate(times) if r < minimum or sorted(t)[1] > 1.1 * min(t)]
        late = r >= 4 * minimum or time.perf_counter() - start > budget_s
        if not todo or (r >= minimum and late):
            return [min(t) for t in times], (
                f"best of at least {minimum} timed calls, round robin (a burst of load disturbs "
                "one call of each, not all), more while the two best differ by more than 10% "
                f"(up to {4 * minimum} calls, {budget_s} s; {len(todo)} of {len(fns)} unsettled)"
            )
        status = f"{what} round {r + 1}: {len(todo)} to time, load {os.getloadavg()[0]:.2f}"
        print(time.strftime("%X"), status, file=sys.stderr)
        for i in todo:
            times[i].append(fns[i]())


def grads_per_step(name: str, target) -> float:
    """Score evaluations per transition and chain, measured (NUTS's and ChEES's vary)."""
    x0 = start_state(64, 100, torch.device("cpu"))
    sampler = build(name, **fixed_params(name, 100))
    return sample(target, sampler, x0, 5, progress=False, seed=0).num_grad_evals / 5


def throughput(cfg, device) -> list[str]:
    cases = {}
    for title, target in TARGETS.items():
        for name in SAMPLERS:
            for c, d in SHAPES:
                sampler, x0 = build(name, **fixed_params(name, d)), start_state(c, d, device)

                def run(n, target=target, sampler=sampler, x0=x0):
                    return sample(target, sampler, x0, n, progress=False, seed=0).wall_time / n

                for _ in range(2):  # untimed warm-up, then calibrate N for a ~call_s call
                    run(3)
                n = min(2000, max(5, round(cfg.call_s / run(5))))
                cases[title, name, c, d] = lambda run=run, n=n: run(n)
    times, how = best_times(list(cases.values()), cfg.repeats, cfg.throughput_budget_s, "steps")
    best = dict(zip(cases, times, strict=True))
    text = (
        "N(0, I_d), float32, `sample(target, sampler, x0, N, num_warmup=0, progress=False)`, "
        "draws stored: chain-steps/s = C x N / `Chains.wall_time` of the best call, N set for "
        f"calls of about {cfg.call_s} s; 2 untimed calls, then the {how}. Load average after: "
        f"{loadavg()}. Parameters at d = 100: "
        + "; ".join(f"`{name}` {fixed_params(name, 100)}" for name in SAMPLERS)
        + ". *per gradient*: score evaluations per step (`Chains.num_grad_evals` / steps of a "
        "5-step run at C = 64, d = 100) x chain-steps/s."
    )
    out = ["## 1. Throughput: chain-steps/s", "", text, ""]
    for title in TARGETS:
        rows = []
        for name in SAMPLERS:
            steps = [c / best[title, name, c, d] for c, d in SHAPES]
            rows.append([f"`{name}`", *map(rate, steps)])
            grads = grads_per_step(name, target)
            if grads > 1:
                rows.append([f"`{name}` per gradient", *(rate(grads * s) for s in steps)])
        header = "sampler|" + "|".join(f"C={c}, d={d}" for c, d in SHAPES)
        out += section(f"### Target: {title}", None, header, rows)
    return out


def hmc_efficiency(cfg, device) -> list[str]:
    d, c = 100, 64
    variances = torch.logspace(0, 2, d, dtype=torch.float64)
    noise = torch.randn(d, d, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    rotation = torch.linalg.qr(noise).Q
    zeros, cov = torch.zeros(d, dtype=torch.float64), (rotation * variances) @ rotation.T
    targets = {"diagonal": Gaussian(zeros, variances), "rotated": Gaussian(zeros, cov)}
    x0, rows, runs = start_state(c, d, device), [], {label: [] for label in targets}

    def run(label, warmup=cfg.hmc_steps, draws=cfg.hmc_steps):
        hmc, target = build("hmc", num_steps=10), targets[label]
        chains = sample(target, hmc, x0, draws, num_warmup=warmup, progress=False, seed=3)
        runs[label].append(chains)

    for label in targets:
        run(label, 50, 10)  # untimed warm-up call
    fns = [lambda label=label: timed(lambda: run(label), device) for label in targets]
    times, how = best_times(fns, 2, cfg.budget_s, "hmc")
    for label, seconds in zip(targets, times, strict=True):
        chains = runs[label][-1]  # the runs are seeded alike: same draws, only the time differs
        draws = chains.samples.double()
        ess = float(diagnostics.ess_bulk(draws).min())
        grads = chains.num_grad_evals * c
        draw_grads = cfg.hmc_steps * chains.sampler.num_steps * c
        rows.append(
            [label, f"{ess:.0f}", f"{float(diagnostics.rhat(draws).max()):.3f}"]
            + [f"{seconds:.2f}", f"{ess / seconds:.0f}", f"{ess / grads:.2e}"]
            + [f"{ess / draw_grads:.2e}", f"{float(chains.info['accept_prob'].mean()):.3f}"]
            + [f"{float(chains.sampler.step_size):.4f}", int(chains.info["divergent"].sum())]
        )
    text = (
        f"`genmcmc.targets.Gaussian` N(0, Sigma), d = {d}, eigenvalues of Sigma log-spaced "
        "1..100 (condition number 100): *diagonal* Sigma = diag(eigenvalues), *rotated* "
        "Sigma = Q diag(eigenvalues) Q^T with a random orthogonal Q. float32 chains, C = "
        f"{c}, x0 ~ N(0, I), `build('hmc', num_steps=10)` with its default warm-up, "
        f"num_warmup = {cfg.hmc_steps}, num_samples = {cfg.hmc_steps}, seed 3. min ESS = "
        "smallest `diagnostics.ess_bulk` over the coordinates (chains pooled); seconds = the "
        f"whole `sample()` call of identical seeded runs after an untimed short one, the {how}; "
        "gradients = `num_grad_evals` x C (warm-up included), *draws only* = num_samples x "
        f"num_steps x C; acceptance and divergences over the draws. Load average after: "
        f"{loadavg()}."
    )
    header = "target|min ESS|max R-hat|seconds|min ESS/s|min ESS/grad"
    header += "|min ESS/grad (draws only)|accept|adapted step size|divergent"
    return section("## 2. Adapted HMC on an ill-conditioned 100-d Gaussian", text, header, rows)


def mala_overhead(cfg, device) -> list[str]:
    c, d, n = 4096, 100, cfg.overhead_calls
    x = start_state(c, d, device)
    mala = build("mala", **fixed_params("mala", d))
    compiled = mala.replace(compile=True)
    generator = torch.Generator(device).manual_seed(0)
    items = []
    for target in TARGETS.values():
        state = [mala.init(x, target)]

        def step(target=target, state=state):
            state[0] = mala.step(state[0], target, generator)[0]

        def per_step(store, target=target, sampler=mala):
            return sample(target, sampler, x, n, progress=False, store=store).wall_time / n

        loops = [
            lambda target=target: log_prob_and_score(target, x),
            lambda: torch.randn(x.shape, generator=generator, device=device, dtype=x.dtype),
            step,
        ]
        items += [lambda f=f: timed(lambda: [f() for _ in range(n)], device) / n for f in loops]
        items += [functools.partial(per_step, True), functools.partial(per_step, False)]
        items.append(functools.partial(per_step, False, sampler=compiled))
    for item in items:  # untimed warm-up (compiles)
        item()
    times, how = best_times(items, cfg.repeats, cfg.budget_s, "mala")
    best = {title: times[6 * i : 6 * i + 6] for i, title in enumerate(TARGETS)}
    rows = []
    labels = "bare `log_prob_and_score(target, x)`|one `torch.randn` of the state's shape|"
    labels += "`MALA.step` alone (chained, no driver)|`sample()` per step, store=True|"
    labels += "`sample()` per step, store=False|`sample()` per step, store=False, compile=True"
    for i, label in enumerate(labels.split("|")):
        cells = [(f"{b[i] * 1e3:.3f}", f"{b[i] / b[0]:.2f}x") for b in best.values()]
        rows.append([label, *(cell for pair in cells for cell in pair)])
    bare, noise, step, stored, unstored, fast = best[AUTOGRAD]
    other = best[CLOSED_FORM][3] / best[CLOSED_FORM][0]
    text = (
        f"C = {c}, d = {d}, float32, N(0, I), step size {mala.step_size}, device `{device}`. "
        f"Loops of {n} calls, or `sample()` calls of {n} steps timed per step by "
        f"`Chains.wall_time`; one untimed call, then the {how}. Load average after: "
        f"{loadavg()}.\n\n"
        f"**Goal <= 1.5x. Measured: {stored / bare:.2f}x** (`sample()` MALA per step / bare "
        f"evaluation, {AUTOGRAD}; {CLOSED_FORM}: {other:.2f}x; with `compile=True` "
        f"(after an untimed call that compiles) {fast / bare:.2f}x)."
    )
    header = "what|" + "|".join(f"{title}: best ms|/ bare" for title in TARGETS)
    return section("## 3. MALA overhead over one bare evaluation", text, header, rows) + [
        f"With the {AUTOGRAD} target one `randn` of the state's shape takes "
        f"{noise / bare:.1f}x the bare evaluation, so a step that only drew its noise and "
        f"evaluated the target once would already take {1 + noise / bare:.1f}x; `MALA.step` "
        f"takes {step / bare:.1f}x; `sample()` without storing takes {unstored / step:.2f}x "
        f"`MALA.step` alone, and storing the draws changes the time per step by "
        f"{1e3 * (stored - unstored):+.3f} ms.",
        "",
    ]


@contextlib.contextmanager
def count_syncs():
    """While active, count calls of the ``torch.Tensor`` methods that copy a value to the
    host (each a device sync on CUDA); yields a one-element list holding the count."""
    count, saved = [0], {name: torch.Tensor.__dict__.get(name) for name in SYNC_METHODS}

    def counting(method):
        def wrapper(*args, **kwargs):
            count[0] += 1
            return method(*args, **kwargs)

        return wrapper

    for name in SYNC_METHODS:
        setattr(torch.Tensor, name, counting(getattr(torch.Tensor, name)))
    try:
        yield count
    finally:
        for name, method in saved.items():
            if method is None:
                delattr(torch.Tensor, name)
            else:
                setattr(torch.Tensor, name, method)


class SyncingMALA(MALA):
    """Negative control: a MALA whose step reads its acceptance on the host every step."""

    def step(self, state, target, generator):
        new_state, info = super().step(state, target, generator)
        float(info.accept_prob.mean())
        return new_state, info


def loop_syncs(sampler, progress: bool, device, steps: int = 100):
    """(syncs in init, in the loop of sample(), "k, ...": after step k (0: in the first
    step), after the loop — where sample() synchronises with the device anyway)"""
    x0, target, marks = start_state(64, 2, device), TARGETS[AUTOGRAD], []

    def record(*_):
        marks.append(count[0])

    with count_syncs() as count, contextlib.redirect_stderr(io.StringIO()):  # no progress bar
        sampler.init(x0, target)
        marks.append(2 * count[0])  # sample() runs the same init again
        sample(target, sampler, x0, steps, progress=progress, seed=0, callback=record)
        record()
    at = [k for k in range(steps) if marks[k + 1] > marks[k]]
    listed = ", ".join(map(str, at[:6])) + " ..." * (len(at) > 6)
    return marks[0] // 2, marks[-2] - marks[0], listed or "-", marks[-1] - marks[-2]


def sync_section(device) -> tuple[list[str], list[str]]:
    control = "SyncingMALA (negative control)"
    makers = {name: lambda name=name: build(name, **fixed_params(name, 2)) for name in SAMPLERS}
    makers[control] = lambda: SyncingMALA(**fixed_params("mala", 2))
    rows, failures = [], []
    for label, make in makers.items():
        init, quiet, quiet_at, after = loop_syncs(make(), False, device)
        _, shown, shown_at, _ = loop_syncs(make(), True, device)  # a fresh sampler: no caches
        # NUTS asks once per doubling whether a chain still builds: <= max_tree_depth a step;
        # compose's random order reads the kernel it drew: one a step (docs/samplers.md)
        allowed = 100 * make().max_tree_depth if label == "nuts" else 100 * (label == "compose")
        if label == control:
            ok, check = quiet >= 100, "detected" if quiet >= 100 else "FAIL: not detected"
        elif make().adjusted:
            ok = quiet <= allowed
            check = ("PASS" if ok else "FAIL") + (f" ({quiet / 100:.1f} per step)" * bool(allowed))
        else:
            ok, check = True, "unadjusted: not checked"
        failures += [] if ok else [label]
        rows.append([f"`{label}`", init, quiet, quiet_at, after, shown, shown_at, check])
    text = (
        "Calls of `torch.Tensor." + "`, `".join(SYNC_METHODS) + "` (each copies a value to "
        "the host: a sync on CUDA) counted by wrapping them during a 100-step `sample()` of a "
        "fresh sampler (C = 64, d = 2, log_prob-only N(0, I), num_warmup = 0). *init*: "
        "`sampler.init`; *loop*: the loop of `sample()`, to the last step's callback; *after "
        "steps*: k where a sync followed the k-th step (0: inside the first); *after the loop*: "
        "at the end of `sample()`, which synchronises with the device there anyway (the "
        "per-chain gradient counts of `nuts` and `chees` are read then). "
        f"REFRESH_EVERY = {REFRESH_EVERY}. An "
        "adjusted sampler syncing in the loop with progress=False fails the run (NUTS: more "
        "than one sync per doubling, `max_tree_depth` per transition; `compose` in random "
        "order: more than one per transition, the drawn kernel's index), as does a "
        "missed negative control (a MALA that calls `float()` on its acceptance every step). "
        "On the CPU these are candidate syncs: a tensor that stays on the host under CUDA "
        "does not synchronise there."
    )
    header = "sampler|init|loop, progress=False|after steps|after the loop|loop, progress=True|"
    header += "after steps|check"
    return section("## 4. Host-device syncs in the `sample()` loop", text, header, rows), failures


PEER_SETTINGS = {  # name: (full run, --quick)
    "chains": (64, 8),
    "warmup": (500, 100),
    "draws": (500, 100),
    "repeats": (5, 1),  # timed runs of each configuration (median); Pyro: see PYRO_REPEATS
    "pyro_chains": (4, 2),
    "mala_steps": (200, 20),
}
PYRO_REPEATS = 1  # Pyro runs its chains one after another in Python: ~100x slower per chain
GENMCMC_RUNS = {  # label: (registry name, parameters)
    "genmcmc nuts": ("nuts", {}),
    "genmcmc nuts, compiled": ("nuts", {"compile": True}),
    "genmcmc chees": ("chees", {}),
    "genmcmc chees, compiled": ("chees", {"compile": True}),
    "genmcmc hmc (10 steps)": ("hmc", {"num_steps": 10}),
    "genmcmc hmc (10 steps), compiled": ("hmc", {"num_steps": 10, "compile": True}),
    "genmcmc hmc (10 steps, per-chain step size), compiled": (  # as NumPyro's HMC adapts
        "hmc",
        {"num_steps": 10, "per_chain_step_size": True, "compile": True},
    ),
}
PEER_RUNS = {  # label: (peers.RUNNERS key, kwargs)
    "numpyro nuts": ("numpyro_nuts", {}),
    "numpyro hmc (10 steps)": ("numpyro_hmc", {"num_steps": 10}),
    "blackjax nuts": ("blackjax_nuts", {}),
    "blackjax chees": ("blackjax_chees", {}),
    "pyro nuts": ("pyro_nuts", {}),
}


def run_genmcmc(
    name: str, params: dict, target, chains: int, warmup: int, draws: int, repeats: int
) -> dict:
    """genmcmc on a ``benchmarks.peers.Target`` (its torch log density, score by autograd,
    float32, the peers' starting points): the median wall time of ``repeats`` identical
    seeded ``sample()`` calls (warm-up, its step-size heuristic and sampling included)."""
    from peers import initial_positions

    x0 = torch.from_numpy(initial_positions(chains, target.dim, 0))
    density = from_log_prob(target.torch_log_density())
    first_call = None
    if params.get("compile"):  # torch.compile on a short untimed run, as JAX's jit is excluded
        start = time.perf_counter()
        sample(density, build(name, **params), x0, 10, num_warmup=50, seed=0, progress=False)
        first_call = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run = sample(
            density, build(name, **params), x0, draws, num_warmup=warmup, seed=0, progress=False
        )
        times.append(time.perf_counter() - start)
    steps = run.info.get("num_leapfrog", run.info.get("num_integration_steps"))
    return {
        "draws": run.samples.numpy(),
        "wall_s": float(sorted(times)[len(times) // 2]),
        "num_grad_evals": round(run.num_grad_evals * chains),
        "draw_grads": int(steps.sum()) if steps is not None else None,
        "accept": float(run.info["accept_prob"].mean()),
        "divergences": int(run.info["divergent"].sum()),
        "step_size": float(torch.as_tensor(run.sampler.step_size).double().mean()),
        "first_call_s": first_call,
    }


def peer_section(cfg) -> list[str]:
    """Section 5: min bulk ESS per second and per gradient of genmcmc's NUTS, ChEES-HMC and
    HMC against NumPyro's, BlackJAX's and Pyro's on the same targets, starts and settings."""
    import peers

    peers.REPEATS = cfg.repeats
    chains, warmup, draws = cfg.chains, cfg.warmup, cfg.draws
    rows, ratios, first_calls = [], [], []
    for target in peers.targets():
        results = {}
        for label, (name, params) in GENMCMC_RUNS.items():
            print(time.strftime("%X"), target.name, label, file=sys.stderr)
            with Section() as timed:
                results[label] = run_genmcmc(
                    name, params, target, chains, warmup, draws, cfg.repeats
                )
            results[label]["load"] = load_cell(timed.record())
            if results[label]["first_call_s"] is not None:
                first_calls.append(f"{target.name} {label} {results[label]['first_call_s']:.0f} s")
        for label, (key, kwargs) in PEER_RUNS.items():
            print(time.strftime("%X"), target.name, label, file=sys.stderr)
            pyro = key.startswith("pyro")
            size = {"num_chains": cfg.pyro_chains if pyro else chains}
            if pyro:
                peers.REPEATS = PYRO_REPEATS
            with Section() as timed:
                out = peers.RUNNERS[key](
                    target, **size, num_warmup=warmup, num_samples=draws, **kwargs
                )
            peers.REPEATS = cfg.repeats
            out["load"] = load_cell(timed.record())
            results[label] = out
        for out in results.values():
            out["ess"] = float(diagnostics.ess_bulk(torch.tensor(out["draws"]).double()).min())
            out["ess_s"] = out["ess"] / out["wall_s"]
            out["ess_grad"] = out["ess"] / out["num_grad_evals"]
        jax = [v for k, v in results.items() if k.split()[0] in ("numpyro", "blackjax")]
        best_s, best_grad = max(v["ess_s"] for v in jax), max(v["ess_grad"] for v in jax)
        pyro = results["pyro nuts"]
        for label, out in results.items():
            rows.append(
                [
                    target.name,
                    label,
                    out["draws"].shape[1],
                    f"{out['wall_s']:.2f}",
                    f"{out['ess']:.0f}",
                    f"{out['ess_s']:.1f}",
                    f"{out['ess_grad']:.2e}",
                    f"{out['accept']:.3f}",
                    out["divergences"],
                    f"{out['step_size']:.3g}",
                    out["load"],
                ]
            )
        for label in GENMCMC_RUNS:
            out = results[label]
            ratios.append(
                [
                    target.name,
                    label,
                    f"{out['ess_s'] / best_s:.2f}x",
                    f"{out['ess_grad'] / best_grad:.2f}x",
                    f"{out['ess_s'] / pyro['ess_s']:.1f}x",
                ]
            )
    mala = mala_vs_blackjax(cfg)
    versions = ", ".join(f"{k} {v}" for k, v in peers.versions().items())
    text = (
        f"{chains} chains ({cfg.pyro_chains} for Pyro, whose chains run one after another in "
        f"Python), {warmup} warm-up steps + {draws} draws, float32, starts x0 ~ N(0, I) shared "
        "by all (`peers.initial_positions`), the same log densities "
        "(`peers.Target.jax_log_density` / `torch_log_density`, scores by autograd / "
        "`jax.grad`), every library with its default warm-up: NumPyro and BlackJAX NUTS adapt "
        "per chain (vmapped Stan windows), BlackJAX ChEES across chains (diagonal metric on), "
        "genmcmc pools the chains (one step size, one metric; the *per-chain step size* row "
        "adapts one step size per chain, as NumPyro's HMC does, the metric still pooled), "
        "Pyro per chain. Targets: "
        "N(0, Σ) in 100-d with variances log-spaced 0.1…10, diagonal and rotated (a fixed "
        "Haar rotation), and Bayesian logistic regression on scikit-learn's breast-cancer data "
        "(standardised, intercept, N(0, 1) priors, d = 31). min ESS: the smallest bulk ESS over "
        "the coordinates, by `genmcmc.diagnostics.ess_bulk` for every library. Seconds: the "
        f"median of {cfg.repeats} identical seeded runs (warm-up + sampling, JAX's compilation "
        f"excluded; Pyro: {PYRO_REPEATS} run), `peers.py` and `run_genmcmc` say how. ESS/grad: "
        "min ESS over the gradient evaluations of all chains, warm-up included (each chain's "
        "own count). *compiled*: `compile=True` (docs/samplers.md), timed after one short "
        "untimed run (50 + 10 steps) that compiles, as JAX's compilation is excluded; that "
        f"first run took {', '.join(first_calls)}. Versions: {versions}."
    )
    header = "target|sampler|chains|seconds|min ESS|min ESS/s|min ESS/grad|accept|divergent|"
    header += "step size|load start → end|other cores"
    out = section(
        "## 5. NUTS, ChEES and HMC against NumPyro, BlackJAX and Pyro", text, header, rows
    )
    out += section(
        "### Ratios",
        "genmcmc's min ESS/s and min ESS/grad over the best JAX peer's (NumPyro or BlackJAX, "
        "any sampler) on the same target; and ESS/s over Pyro NUTS's. Goals: ≥ 1.0x the best "
        "JAX peer in ESS/s, ≥ 20x Pyro.",
        "target|genmcmc sampler|ESS/s vs best JAX|ESS/grad vs best JAX|ESS/s vs Pyro",
        ratios,
    )
    return out + mala


INTERLEAVED_RUNS = ("genmcmc chees, compiled", "genmcmc hmc (10 steps), compiled")
INTERLEAVED_ROUNDS = (9, 2)  # full run, --quick


def interleaved_section(cfg, rounds: int) -> list[str]:
    """The rotated Gaussian's closest race (section 5's settings): genmcmc's compiled
    ``chees`` and ``hmc`` and BlackJAX's ChEES, one run of each in turn in one process, the
    median of ``rounds`` rounds, so that a slow spell of the machine slows all alike."""
    import peers

    peers.REPEATS = 1
    target = next(t for t in peers.targets() if t.name == "gaussian_rotated")
    x0 = torch.from_numpy(peers.initial_positions(cfg.chains, target.dim, 0))
    density = from_log_prob(target.torch_log_density())
    runs, outputs = {}, {}
    for label in INTERLEAVED_RUNS:
        name, params = GENMCMC_RUNS[label]
        sample(density, build(name, **params), x0, 10, num_warmup=50, seed=0, progress=False)
        settings = {"num_warmup": cfg.warmup, "seed": 0, "progress": False}
        runs[label] = functools.partial(
            sample, density, build(name, **params), x0, cfg.draws, **settings
        )
    bj = peers.run_blackjax_chees(target, cfg.chains, cfg.warmup, cfg.draws)
    runs["blackjax chees"] = bj["rerun"]
    times = {label: [] for label in runs}
    for _ in range(rounds):
        for label, run in runs.items():
            start = time.perf_counter()
            outputs[label] = run()
            times[label].append(time.perf_counter() - start)
    draws = {label: outputs[label].samples for label in INTERLEAVED_RUNS}
    draws["blackjax chees"] = torch.from_numpy(bj["draws"])
    rows, ess_s = [], {}
    for label, seconds in times.items():
        median = sorted(seconds)[len(seconds) // 2]
        ess = float(diagnostics.ess_bulk(draws[label].double()).min())
        ess_s[label] = ess / median
        spread = f"{min(seconds):.2f}–{max(seconds):.2f}"
        rows.append([label, f"{median:.2f}", spread, f"{ess:.0f}", f"{ess_s[label]:.0f}"])
    for row in rows:
        row.append(f"{ess_s[row[0]] / ess_s['blackjax chees']:.2f}x")
    text = (
        f"`gaussian_rotated`, {cfg.chains} chains, {cfg.warmup} + {cfg.draws} steps, float32, "
        "section 5's starts and seed; genmcmc compiled after a 50 + 10-step untimed run, "
        "BlackJAX's warm-up and sampling one executable compiled ahead of time; then "
        f"{rounds} rounds of one run of each in turn, in one process. Seconds: the median "
        f"(and range) of the rounds. Load average after: {loadavg()}."
    )
    header = "sampler|seconds|range|min ESS|min ESS/s|ESS/s vs BlackJAX ChEES"
    return section("## 6. The rotated Gaussian, interleaved", text, header, rows)


def mala_vs_blackjax(cfg) -> list[str]:
    """MALA chain-steps/s at 4096 x 100 (N(0, I), autograd / jax.grad), the same step size."""
    import peers

    c, d, n = 4096, 100, cfg.mala_steps
    step_size = fixed_params("mala", d)["step_size"]
    target = from_log_prob(std_normal_log_prob)
    mala = build("mala", step_size=step_size)
    compiled = build("mala", step_size=step_size, compile=True)
    x = start_state(c, d, torch.device("cpu"))
    sample(target, compiled, x, 2, progress=False, store=False)  # compiles
    rows = []
    for repeat in range(cfg.repeats):
        ours = sample(target, mala, x, n, progress=False, seed=repeat, store=False)
        fast = sample(target, compiled, x, n, progress=False, seed=repeat, store=False)
        theirs = peers.blackjax_mala_throughput(c, d, step_size, n, seed=repeat)
        rates = [c * n / ours.wall_time, c * n / fast.wall_time, theirs["chain_steps_per_s"]]
        ratios = [f"{r / rates[2]:.2f}x" for r in rates[:2]]
        rows.append([repeat + 1, *map(rate, rates), *ratios])
    median = [sorted(float(r[k][:-1]) for r in rows)[len(rows) // 2] for k in (4, 5)]
    text = (
        f"C = {c}, d = {d}, float32, N(0, I) by its log density (autograd / jax.grad), step size "
        f"{step_size}, {n} steps per run, no draws stored (genmcmc: `sample(..., store=False)`, "
        "`Chains.wall_time`, eager and `compile=True` after a 2-step call that compiles; "
        "BlackJAX: a compiled `lax.scan` of vmapped `blackjax.mala` steps, "
        f"`peers.blackjax_mala_throughput`), alternating, {cfg.repeats} runs each. **Median "
        f"ratio {median[0]:.2f}x eager, {median[1]:.2f}x compiled** (goal ≥ 1.0x). Load "
        f"average after: {loadavg()}."
    )
    header = "run|genmcmc chain-steps/s|compiled|BlackJAX chain-steps/s|ratio|compiled ratio"
    return section("### MALA throughput against BlackJAX", text, header, rows)


def git(*args: str) -> str | None:
    env = dict(os.environ, GIT_OPTIONAL_LOCKS="0")  # read only: git status must not write
    run = subprocess.run(["git", *args], cwd=ROOT, env=env, capture_output=True, text=True)
    return run.stdout.strip() if run.returncode == 0 else None


def header(command: str, device) -> list[str]:
    cpuinfo = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    models = [s.split(":", 1)[1].strip() for s in cpuinfo.splitlines() if s.startswith("model n")]
    gpu = f", GPU {torch.cuda.get_device_name(device)}" if device.type == "cuda" else ""
    dirty = " + uncommitted changes" if git("status", "--porcelain", "-uno") else ""
    return [
        "# genmcmc sampler benchmarks",
        "",
        f"- date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"- command: `{command}`",
        f"- machine: {models[0] if models else platform.processor()}, {os.cpu_count()} "
        f"logical cores ({len(os.sched_getaffinity(0))} usable), torch threads "
        f"{torch.get_num_threads()}{gpu}; device `{device}`",
        f"- torch {torch.__version__}, Python {platform.python_version()}, git "
        f"{git('rev-parse', '--short', 'HEAD')}{dirty}",
        f"- load average (1, 5, 15 min) at start: {loadavg()}; other processes may share "
        "this machine",
        "",
    ]


def loadavg() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run (<= 1 min)")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--output", help="report file (default RESULTS.md here; --quick: none)")
    parser.add_argument(
        "--peers", action="store_true", help="only section 5, against NumPyro/BlackJAX/Pyro"
    )
    parser.add_argument(
        "--interleaved",
        action="store_true",
        help="only section 6, the rotated Gaussian against BlackJAX's ChEES, interleaved",
    )
    args = parser.parse_args(argv)
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: CUDA is not available")
    output = args.output or (None if args.quick else str(ROOT / "benchmarks" / "RESULTS.md"))
    device = torch.device(args.device)
    began = time.perf_counter()
    command = " ".join(["python benchmarks/samplers.py", *(sys.argv[1:] if argv is None else argv)])
    lines = header(command, device)
    lines += ["**Quick smoke run: short timings, not for comparison.**", ""] * args.quick
    if args.interleaved or args.peers:  # its own block: the section's title, then the header
        cfg = SimpleNamespace(**{k: v[args.quick] for k, v in PEER_SETTINGS.items()})
        if args.interleaved:
            name, own = "interleaved", interleaved_section(cfg, INTERLEAVED_ROUNDS[args.quick])
        else:
            name, own = "peers", peer_section(cfg)
        block = own[:2] + lines[2:] + own[2:]
        block.append(f"Total {time.perf_counter() - began:.0f} s; load average: {loadavg()}.")
        report = "\n".join(block)
        print(report)
        if output:
            write_block(Path(output), name, report)
            print(f"wrote the {name} block of {output}", file=sys.stderr)
        return 0
    cfg = SimpleNamespace(**{name: values[args.quick] for name, values in SETTINGS.items()})
    lines += throughput(cfg, device) + hmc_efficiency(cfg, device) + mala_overhead(cfg, device)
    syncs, failures = sync_section(device)
    total = f"Total {time.perf_counter() - began:.0f} s; load average at the end: {loadavg()}.\n"
    report = "\n".join(lines + syncs + [total])
    print(report)
    if output:  # other benchmarks' blocks (<!-- BEGIN name --> ... <!-- END name -->) stay
        old = Path(output).read_text() if Path(output).exists() else ""
        kept = old[old.find("<!-- BEGIN") :] if "<!-- BEGIN" in old else ""
        Path(output).write_text(report + ("\n" + kept) * bool(kept))
        print(f"wrote {output}", file=sys.stderr)
    if failures:
        print(f"FAIL: the sample() loop synced with the host: {failures}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
