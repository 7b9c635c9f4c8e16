# %% [markdown]
# # Rendering with Markov chains: PSSMLT on the sampler registry
#
# The course's rendering part in two demonstrations on the `caustic` scene (smallpt's room lit
# by a radius-2 light):
#
# a. What the chains do in primary sample space: the image positions `u[:2]` visited by a few
#    `mh` chains (Kelemen's mixture: small steps wander locally, accepted large steps jump);
# b. Path tracing (PT, PT + MIS) against PSSMLT at equal wall time, by relative MSE against a
#    high-sample reference rendered here.
#
# Run as a script from the repository root (percent format; also opens as a notebook):
#
#     python notebooks/pssmlt_demo.py            # full run, ~3 min on 2 cores; docs/img/
#     python notebooks/pssmlt_demo.py --quick    # ~30 s; figures to outputs/notebooks/
#
# The full benchmark (five budgets, two seeds, 128×96) is `benchmarks/render.py`;
# docs/render.md quotes both.

# %%
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from genmcmc.render import (  # noqa: E402
    ExpectedValueSplatter,
    PathTracer,
    PrimarySampleTarget,
    bootstrap,
    caustic,
    pssmlt_proposal,
    render,
    render_pssmlt,
    tonemap,
)
from genmcmc.samplers import MH, sample  # noqa: E402

parser = argparse.ArgumentParser()
parser.add_argument("--quick", action="store_true")
args, _ = parser.parse_known_args(sys.argv[1:])
QUICK = args.quick
ROOT = Path.cwd()
OUT = ROOT / ("outputs/notebooks" if QUICK else "docs/img")
OUT.mkdir(parents=True, exist_ok=True)
torch.set_num_threads(2)

WIDTH, HEIGHT = (32, 24) if QUICK else (64, 48)
REFERENCE_SPP = 128 if QUICK else 2048
BUDGET_S = 2.0 if QUICK else 15.0
scene = caustic()

# %% [markdown]
# ## a. Chains in primary sample space
#
# `PrimarySampleTarget` is `log luminance Ψ(u)`; `genmcmc.sample` runs `mh` on it with the
# mixture proposal. A callback records where (in the image) each of 6 chains is after every
# step; the bootstrap picked their starts in proportion to luminance.

# %%
target = PrimarySampleTarget(PathTracer(scene, WIDTH, HEIGHT, "pt_mis", 16))
generator = torch.Generator().manual_seed(0)
starts = bootstrap(target, 1 << 14, 6, generator).starts
splatter = ExpectedValueSplatter(target, large_step=0)
splatter.start(starts)
positions = []


def record(step, state, info):
    splatter(step, state, info)
    positions.append(state.position[:, :2].clone())


num_steps = 100 if QUICK else 400
chains = sample(
    target,
    MH(proposal=pssmlt_proposal(target.tracer.dim)),
    starts,
    num_steps,
    seed=generator,
    progress=False,
    callback=record,
    store=False,
)
path = torch.stack(positions)  # [steps, 6, 2]
jumps = (path[1:] - path[:-1]).norm(dim=-1) > 0.1
print(
    f"a. {num_steps} steps of 6 chains: acceptance "
    f"{splatter.accept_sum.item() / (6 * num_steps):.2f}, "
    f"{int(jumps.sum())} accepted large jumps (> 0.1 of the image)"
)

# %% [markdown]
# ## b. Equal time: PT, PT + MIS and PSSMLT
#
# relMSE = mean over pixels and channels of ((I − R)² − s_R²) / (R² + 0.01), R the reference
# (PT + MIS, `REFERENCE_SPP` paths per pixel) and s_R its standard error.

# %%
t0 = time.perf_counter()
reference, reference_stderr = render(
    scene, WIDTH, HEIGHT, REFERENCE_SPP, "pt_mis", seed=12345, return_stderr=True
)
print(f"b. reference: {REFERENCE_SPP} spp in {time.perf_counter() - t0:.0f} s")


def rel_mse(image: torch.Tensor) -> float:
    err = (image - reference) ** 2 - reference_stderr**2
    return (err / (reference**2 + 0.01)).mean().item()


huge = 1 << 20
images = {
    "PT": render(scene, WIDTH, HEIGHT, huge, "pt", seed=1, time_limit_s=BUDGET_S),
    "PT + MIS": render(scene, WIDTH, HEIGHT, huge, "pt_mis", seed=1, time_limit_s=BUDGET_S),
    "PSSMLT": render_pssmlt(
        scene,
        WIDTH,
        HEIGHT,
        huge,
        "pt_mis",
        num_chains=1024 if QUICK else 4096,  # the default bootstrap: 128 paths per chain
        seed=1,
        time_limit_s=BUDGET_S,
    ).image,
}
errors = {name: rel_mse(image) for name, image in images.items()}
for name, value in errors.items():
    print(f"   {name:9s} {BUDGET_S:g} s: relMSE {value:.3f}")
print(f"   PSSMLT / PT = {errors['PSSMLT'] / errors['PT']:.2f}")

# %%
fig, axes = plt.subplots(1, 5, figsize=(17, 3.2))
axes[0].imshow(tonemap(reference).numpy())
for k in range(6):
    axes[0].plot(path[:, k, 0] * WIDTH - 0.5, path[:, k, 1] * HEIGHT - 0.5, lw=0.8)
axes[0].set_title(f"a. 6 chains, {num_steps} steps (image positions)")
axes[1].imshow(tonemap(reference).numpy())
axes[1].set_title(f"reference ({REFERENCE_SPP} spp PT+MIS)")
for ax, (name, image) in zip(axes[2:], images.items(), strict=True):
    ax.imshow(tonemap(image).numpy())
    ax.set_title(f"{name}, {BUDGET_S:g} s: relMSE {errors[name]:.3f}")
for ax in axes:
    ax.set_axis_off()
fig.tight_layout()
figure = OUT / "pssmlt_demo.png"
fig.savefig(figure, dpi=100)
print(f"wrote {figure}")
