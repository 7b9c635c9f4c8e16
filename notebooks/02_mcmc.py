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
# # MCMC: the registry's samplers side by side
#
# The course's MCMC part compares Metropolis–Hastings (MH), Langevin Monte Carlo (LMC) and
# Hamiltonian Monte Carlo (HMC) in a table of qualities: MH needs only the density but
# moves by small random steps; LMC follows the gradient but, unadjusted, is biased; HMC
# takes long gradient-guided moves at the cost of many gradients per step. This notebook
# turns that table into measurements. It runs the registry's `mh`, `ula`,
# `annealed_langevin`, `mala`, `hmc` and `nuts` on three 2-D targets: a correlated
# Gaussian, Haario et al.'s banana and a mixture of three well-separated Gaussians. It
# shows
#
# 1. the registry in two calls and what a run returns;
# 2. sample clouds, traces and autocorrelation functions of every sampler on every target;
# 3. a table of acceptance rate, bulk ESS per gradient (per density evaluation for MH) and
#    per second, integrated autocorrelation time and R-hat, and which modes of the mixture
#    each sampler finds;
# 4. the diagnostics on one good run, and on a run whose step size is far too small.
#
# References: Metropolis et al. (1953), Hastings (1970); Roberts & Tweedie (1996),
# [Langevin diffusions](https://doi.org/10.2307/3318418); Neal (2011),
# [MCMC using Hamiltonian dynamics](https://arxiv.org/abs/1206.1901); Hoffman & Gelman
# (2014), [the No-U-Turn Sampler](https://arxiv.org/abs/1111.4246); Vehtari et al. (2021),
# [rank-normalised R-hat and ESS](https://arxiv.org/abs/1903.08008).
#
# **Running it.** `make notebooks` regenerates and executes every notebook;
# `python notebooks/02_mcmc.py` runs this one as a plain script (≤ 3 min on 2 CPU cores);
# `GENMCMC_QUICK=1` gives a smoke run of a few seconds, used by the slow test tier.

# %%
import os
from pathlib import Path

import matplotlib.pyplot as plt
import torch

import genmcmc
from genmcmc import diagnostics
from genmcmc.samplers import GaussianRandomWalk, Independence, Mixture, uniform_initial_state
from genmcmc.targets import Banana, Gaussian, GaussianMixture, Uniform, log_prob_and_score

QUICK = os.environ.get("GENMCMC_QUICK") == "1"  # smoke run (slow test tier): tiny sizes
FIGURES = Path(os.environ.get("GENMCMC_FIGURES", "figures"))  # make notebooks: docs/img
FIGURES.mkdir(parents=True, exist_ok=True)
plt.rcParams["figure.dpi"] = 80  # inline figures too: keeps the executed notebook small

num_chains = 16 if QUICK else 64
num_warmup = 30 if QUICK else 300
num_samples = 40 if QUICK else 500
BOX = 6.0  # chains start uniform in [-BOX, BOX]^2, away from every target's law

# %% [markdown]
# ## 1. The registry in two calls
#
# `genmcmc.build(name, **options)` returns a sampler (a frozen dataclass of its
# parameters); `genmcmc.sample(target, sampler, x0, num_samples, num_warmup=..., seed=...)`
# runs all chains at once. A state is `[C, *event]`, the stored draws are
# `[num_samples, num_chains, *event]`, and `chains.info` holds the sampler's per-draw
# statistics, each `[num_samples, num_chains]`. Warm-up adapts what the sampler can adapt
# (MH's proposal scale, the step size and diagonal metric of MALA, HMC and NUTS) and then
# freezes it; `chains.params` shows the frozen values.

# %%
print("registry:", sorted(genmcmc.SAMPLERS))
demo_target = Gaussian(mean=[0.0, 0.0], cov=[[1.0, 0.95], [0.95, 1.0]])
demo = genmcmc.sample(
    demo_target,
    genmcmc.build("hmc", num_steps=10),
    torch.zeros(8, 2),
    num_samples=50,
    num_warmup=50,
    seed=0,
    progress=False,
)
print("samples:", tuple(demo.samples.shape), "= [num_samples, num_chains, *event]")
print("info:", {key: tuple(value.shape) for key, value in demo.info.items()})
print(f"adapted step size: {demo.params['step_size']:.3f}")
print(f"gradients per chain (warm-up included): {demo.num_grad_evals}")

# %% [markdown]
# What each sampler reports (`info` keys) and which of its parameters warm-up changed,
# from a 10-step run of each (5 warm-up steps: the adapted values mean nothing yet):

# %%
for name in ["mh", "ula", "annealed_langevin", "mala", "hmc", "nuts"]:
    options = {"initial_temperature": 10.0} if name == "annealed_langevin" else {}
    built = genmcmc.build(name, **options)
    run = genmcmc.sample(
        demo_target, built, torch.zeros(8, 2), num_samples=5, num_warmup=5, seed=0, progress=False
    )
    adapted = [k for k, v in run.params.items() if str(v) != str(built.params()[k])]
    print(f"{name:18s} adapted {adapted}\n{'':18s} info {sorted(run.info)}")

# %% [markdown]
# ## 2. Six samplers on three targets
#
# The targets, all normalised with exact moments:
#
# - **Gaussian**, correlation 0.95: variances 1.95 and 0.05 along the diagonals, condition
#   number 39; the diagonal metric that warm-up adapts cannot undo a correlation.
# - **Banana** (Haario et al. 1999): $x_1 = z_1$, $x_2 = z_2 - b(z_1^2 - v)$ with
#   $z \sim N(0, \mathrm{diag}(v, 1))$, $v = 4$, $b = 0.25$: a curved ridge of width 1.
# - **Mixture** of $N(\mu_k, 0.5^2 I)$ with weights 0.2, 0.3, 0.5 at $(-4, 0)$, $(4, 0)$ and
#   $(0, 7)$: the modes are 8 or more apart, 16 standard deviations, so between them
#   the density is below $e^{-30}$ of its peaks.
#
# Every chain starts uniform in the box $[-6, 6]^2$ (`uniform_initial_state`: Stan's
# uniform initialisation, with radius 6 instead of 2), the same starts for all samplers,
# never at the target's law. Every sampler runs `num_warmup` steps (adaptation where it
# has one) and keeps the next `num_samples`.
#
# Step sizes. MH (the random walk's scale, goal acceptance 0.234), MALA (0.574), HMC and
# NUTS (0.8) adapt theirs during warm-up. ULA and annealed Langevin have no accept step
# to adapt to, so we set $\varepsilon$ by hand at 0.2 × the smallest local variance of the
# target (0.05 for the Gaussian, 0.1 at the banana's tips, 0.25 for the mixture): on
# $N(0, \sigma^2)$ the ULA chain $x' = x + \varepsilon\nabla\log p + \sqrt{2\varepsilon}\xi$
# has stationary variance $\sigma^2 / (1 - \varepsilon / 2\sigma^2)$, here 11% too wide.
# Annealed Langevin runs the same ULA step on $p^{1/T}$ with $T$ falling geometrically
# from $T_0 = 30$ to 1 in 10 levels during warm-up (step $\varepsilon T$), then stays at
# $T = 1$. HMC takes 10 leapfrog steps per iteration.

# %%
targets = {
    "gaussian": demo_target,
    "banana": Banana(b=0.25, var1=4.0),
    "mixture": GaussianMixture(
        weights=[0.2, 0.3, 0.5], means=[[-4.0, 0.0], [4.0, 0.0], [0.0, 7.0]], covs=0.25
    ),
}
ula_step = {"gaussian": 0.01, "banana": 0.02, "mixture": 0.05}  # 0.2 x smallest variance
SAMPLER_NAMES = ["mh", "ula", "annealed", "mala", "hmc", "nuts"]


def make_sampler(name, target_name):
    if name == "ula":
        return genmcmc.build("ula", step_size=ula_step[target_name])
    if name == "annealed":
        return genmcmc.build(
            "annealed_langevin",
            step_size=ula_step[target_name],
            initial_temperature=30.0,
            num_levels=10,
            steps_per_level=num_warmup // 10,
        )
    if name == "hmc":
        return genmcmc.build("hmc", num_steps=10)
    return genmcmc.build(name)


class Counted:
    """The target, counting the states at which its density or gradient is evaluated."""

    def __init__(self, target):
        self.target, self.event_shape = target, target.event_shape
        self.densities = self.gradients = 0

    def log_prob(self, x):
        self.densities += x.shape[0]
        return self.target.log_prob(x)

    def score(self, x):
        self.gradients += x.shape[0]
        return self.target.score(x)

    def log_prob_and_score(self, x):  # what MALA, HMC and NUTS call: one gradient
        self.gradients += x.shape[0]
        return log_prob_and_score(self.target, x)


starts = {
    name: uniform_initial_state(target, num_chains, BOX, torch.Generator().manual_seed(1))
    for name, target in targets.items()
}
runs, executed = {}, {}
for target_name, target in targets.items():
    for name in SAMPLER_NAMES:
        counted = Counted(target)
        runs[target_name, name] = genmcmc.sample(
            counted,
            make_sampler(name, target_name),
            starts[target_name],
            num_samples=num_samples,
            num_warmup=num_warmup,
            seed=2,
            progress=False,
        )
        executed[target_name, name] = (counted.gradients, counted.densities)
        params = runs[target_name, name].params
        step = params.get("scale", params.get("step_size"))
        print(
            f"{target_name:9s} {name:9s} {runs[target_name, name].wall_time:6.2f} s"
            f"  step/scale {float(step):.3g}"
        )

# %% [markdown]
# ### Sample clouds
#
# All draws of all chains (a random subset of 800 per panel) over the exact density's
# 50, 90 and 99% highest-density regions (red).


# %%
def grid_density(target, lo, hi, n=150):
    """Exact density on an n x n grid over [lo, hi] and the thresholds of its 50/90/99%
    highest-density regions."""
    gx, gy = torch.meshgrid(
        torch.linspace(lo[0], hi[0], n), torch.linspace(lo[1], hi[1], n), indexing="xy"
    )
    density = target.log_prob(torch.stack([gx.reshape(-1), gy.reshape(-1)], 1)).exp()
    ordered = density.sort(descending=True).values
    mass = ordered.cumsum(0) / ordered.sum()
    levels = sorted(ordered[torch.searchsorted(mass, m)].item() for m in (0.99, 0.9, 0.5))
    return gx, gy, density.reshape(gx.shape), levels


limits = {}
for target_name, target in targets.items():
    exact = target.sample(20000, torch.Generator().manual_seed(3))
    lo, hi = exact.quantile(0.002, dim=0), exact.quantile(0.998, dim=0)
    limits[target_name] = (lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo))

subset = torch.randperm(num_samples * num_chains, generator=torch.Generator().manual_seed(4))
fig, axes = plt.subplots(3, 6, figsize=(14, 7), sharex="row", sharey="row", layout="constrained")
for row, (target_name, target) in enumerate(targets.items()):
    gx, gy, density, levels = grid_density(target, *limits[target_name])
    for col, name in enumerate(SAMPLER_NAMES):
        ax = axes[row, col]
        xy = runs[target_name, name].samples.reshape(-1, 2)[subset[:800]]
        ax.scatter(xy[:, 0], xy[:, 1], s=2, alpha=0.4, lw=0)
        ax.contour(gx, gy, density, levels=levels, colors="tab:red", linewidths=0.8)
        lo, hi = limits[target_name]
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]))
        if row == 0:
            ax.set_title(name)
        if col == 0:
            ax.set_ylabel(f"{target_name}\n$x_2$")
        if row == 2:
            ax.set_xlabel("$x_1$")
fig.savefig(FIGURES / "nb02_clouds.png", dpi=80, bbox_inches="tight")
plt.show()

# %% [markdown]
# ### Traces
#
# $x_1$ of four chains over the kept draws. On the mixture a flat trace is a chain that
# never leaves its mode.

# %%
fig, axes = plt.subplots(3, 6, figsize=(14, 5.5), sharex=True, sharey="row", layout="constrained")
for row, target_name in enumerate(targets):
    for col, name in enumerate(SAMPLER_NAMES):
        ax = axes[row, col]
        ax.plot(runs[target_name, name].samples[:, :4, 0], lw=0.6, antialiased=False)
        if row == 0:
            ax.set_title(name)
        if col == 0:
            ax.set_ylabel(f"{target_name}\n$x_1$")
        if row == 2:
            ax.set_xlabel("draw")
plt.show()

# %% [markdown]
# ### Autocorrelation
#
# $\rho_k$ of $x_1$ (`genmcmc.diagnostics.autocorrelation`, per chain, then averaged over
# the chains). The faster it falls, the more effective draws per draw.

# %%
max_lag = 20 if QUICK else 60
fig, axes = plt.subplots(1, 3, figsize=(14, 3.5), sharey=True, layout="constrained")
for ax, target_name in zip(axes, targets, strict=True):
    for name in SAMPLER_NAMES:
        acf = diagnostics.autocorrelation(runs[target_name, name].samples[:, :, 0].double())
        ax.plot(acf[: max_lag + 1].mean(1), label=name)
    ax.axhline(0.0, color="gray", lw=0.5)
    ax.set(title=target_name, xlabel="lag", ylim=(-0.3, 1.05))
axes[0].set_ylabel(r"autocorrelation of $x_1$")
axes[0].legend()
plt.show()

# %% [markdown]
# ## 3. The comparison table, measured
#
# Per sampler and target, over the kept draws of all chains:
#
# - **accept**: mean acceptance probability (ULA and annealed Langevin accept everything);
# - **grad/it**: gradient evaluations per iteration and chain (MH: 0; HMC: 10; NUTS: the
#   mean of its per-chain leapfrog counts, `info["num_leapfrog"]`);
# - **ESS**: bulk ESS (`genmcmc.diagnostics.ess`), the smaller of the two coordinates;
# - **ESS/1k evals**: ESS per 1000 evaluations summed over all chains, warm-up included
#   (the package's `Chains.num_grad_evals` × chains); an evaluation is one gradient
#   $\nabla\log p$, or for MH one density $\log p$;
# - **ESS/s**: ESS per second of the whole run (warm-up included) on this machine;
# - **IAT**: integrated autocorrelation time, draws × chains / ESS, in iterations per
#   effective draw (below 1: anticorrelated draws);
# - **R-hat**: rank-normalised split R-hat, the larger coordinate; above 1.01 the chains
#   disagree.


# %%
def measure(run):
    x = run.samples.double()
    ess = diagnostics.ess(x, method="bulk").min().item()
    evals = (run.num_grad_evals or run.num_steps) * x.shape[1]  # MH: one log p per step
    accept = run.info["accept_prob"].double().mean().item() if "accept_prob" in run.info else 1
    return {
        "accept": accept,
        "grad/it": run.num_grad_evals / run.num_steps,
        "ESS": ess,
        "ESS/1k evals": 1000 * ess / evals,
        "ESS/s": ess / run.wall_time,
        "IAT": x.shape[0] * x.shape[1] / ess,
        "R-hat": diagnostics.rhat(x).max().item(),
    }


table = {key: measure(run) for key, run in runs.items()}
header = ["accept", "grad/it", "ESS", "ESS/1k evals", "ESS/s", "IAT", "R-hat"]
print(f"{num_chains} chains, {num_warmup} warm-up + {num_samples} kept iterations each\n")
print(f"{'target':9s} {'sampler':9s}" + "".join(f"{h:>13s}" for h in header))
for (target_name, name), row in table.items():
    print(
        f"{target_name:9s} {name:9s}{row['accept']:13.3f}{row['grad/it']:13.1f}"
        f"{row['ESS']:13.0f}{row['ESS/1k evals']:13.2f}{row['ESS/s']:13.0f}"
        f"{row['IAT']:13.2f}{row['R-hat']:13.3f}"
    )

# %% [markdown]
# **Counted and executed evaluations.** The table counts what each chain needs (the
# package's `Chains.num_grad_evals`). The `Counted` wrapper above measured what was
# executed: every state at which the target's gradient (or, for MH, its density) was
# evaluated, per chain and iteration, warm-up included. Two things differ. NUTS runs all
# chains in one batch, so every chain waits for the deepest tree of the iteration: the
# batch executes more leapfrog steps than the chains need. And the warm-up's step-size
# heuristic (Stan's, run at the start and after every metric window) probes with extra
# evaluations that `num_grad_evals` leaves out.

# %%
print(f"{'sampler':9s}" + "".join(f"{t:>26s}" for t in targets))
print(f"{'':9s}" + "   counted  executed  ratio" * len(targets))
for name in SAMPLER_NAMES:
    cells = ""
    for target_name in targets:
        run = runs[target_name, name]
        gradients, densities = executed[target_name, name]
        counted = (run.num_grad_evals or run.num_steps) / run.num_steps
        done = (gradients or densities) / num_chains / run.num_steps
        cells += f"{counted:10.2f}{done:10.2f}{done / counted:6.2f}"
    print(f"{name:9s}{cells}")

# %% [markdown]
# **The bias of unadjusted Langevin.** ULA and annealed Langevin never reject, so their
# draws follow the wrong law. On the Gaussian the thin direction $u = (1, -1)/\sqrt 2$ has
# variance 0.05; ULA with $\varepsilon = 0.01$ should give $0.05 / 0.9 = 0.0556$. The
# standard error comes from the per-chain variances (the chains are independent).

# %%
u = torch.tensor([1.0, -1.0], dtype=torch.float64) / 2**0.5
exact = (u @ demo_target.cov.double() @ u).item()
print(f"exact variance along u: {exact:.4f}; ULA theory: {exact / (1 - 0.01 / (2 * exact)):.4f}")
for name in SAMPLER_NAMES:
    projected = runs["gaussian", name].samples.double() @ u  # [draws, chains]
    per_chain = projected.var(0)
    mcse = per_chain.std() / num_chains**0.5
    print(f"{name:9s} variance along u: {per_chain.mean():.4f} ± {mcse:.4f}")

# %% [markdown]
# ### Modes of the mixture
#
# Each draw is assigned to its most responsible component (`GaussianMixture.component`).
# Per sampler: the fraction of draws in each mode, ± the standard error from the per-chain
# fractions (the chains are independent); how many modes the pooled draws hold (at least
# 0.1% of them); how many chains visit more than one mode after warm-up; and the total
# variation distance between the fractions and the weights (0.2, 0.3, 0.5). The row
# `start` is where the box puts the chains: the mode each $x_0$ is most responsible to.
#
# A seventh sampler shows what does hop between modes: `mh` with a mixture proposal, the
# rendering part's recipe (Kelemen et al. 2002). Half of the proposals are the random walk
# with `mh`'s adapted scale, half an independence proposal uniform on the box
# $[-6, 6] \times [-2, 9]$, which lands near a mode with some probability whatever the
# current state. Both kernels leave the target invariant, so their state-independent
# mixture does too.

# %%
mixture = targets["mixture"]
mh_scale = runs["mixture", "mh"].params["scale"]
jump_proposal = Mixture(
    [GaussianRandomWalk(mh_scale), Independence(Uniform([-6.0, -2.0], [6.0, 9.0]))], [0.5, 0.5]
)
runs["mixture", "mh+jumps"] = genmcmc.sample(
    mixture,
    genmcmc.build("mh", proposal=jump_proposal),
    starts["mixture"],
    num_samples=num_samples,
    num_warmup=num_warmup,
    seed=2,
    progress=False,
)
table["mixture", "mh+jumps"] = measure(runs["mixture", "mh+jumps"])

weights = mixture.weights.double()
print(
    f"{'sampler':9s} {'mode (-4,0)':>14s} {'mode (4,0)':>14s} {'mode (0,7)':>14s}"
    f"{'modes':>7s}{'switching':>11s}{'TV':>7s}{'R-hat':>8s}"
)
start_modes = mixture.component(starts["mixture"])
fractions = torch.stack([(start_modes == k).double().mean() for k in range(3)])
print(f"{'start':9s}" + "".join(f"{f:14.3f}" for f in fractions.tolist()))
print(f"{'weights':9s}" + "".join(f"{w:14.3f}" for w in weights.tolist()))
for name in [*SAMPLER_NAMES, "mh+jumps"]:
    draws = runs["mixture", name].samples
    modes = mixture.component(draws.reshape(-1, 2)).reshape(draws.shape[:2])  # [draws, chains]
    per_chain = torch.stack([(modes == k).double().mean(0) for k in range(3)], 1)  # [C, 3]
    fractions, se = per_chain.mean(0), per_chain.std(0) / num_chains**0.5
    held = int((fractions >= 1e-3).sum())
    switching = int((modes != modes[:1]).any(0).sum())
    tv = 0.5 * (fractions - weights).abs().sum().item()
    cells = "".join(f"{f:8.3f}±{s:.3f}" for f, s in zip(fractions, se, strict=True))
    print(
        f"{name:9s}{cells}{held:7d}{switching:7d}/{num_chains:<3d}{tv:7.3f}"
        f"{table['mixture', name]['R-hat']:8.3f}"
    )
row = table["mixture", "mh+jumps"]
print(
    f"\nmh+jumps: accept {row['accept']:.3f}, ESS {row['ESS']:.0f}, "
    f"ESS/1k evals {row['ESS/1k evals']:.2f}, ESS/s {row['ESS/s']:.0f}"
)

# %% [markdown]
# **HMC on the mixture.** Its row stands out: acceptance 0.98, the lowest ESS per
# gradient, the highest R-hat, and smooth, slowly wandering traces. Two measured causes.
# Warm-up pools the chains' draws for the metric, and with chains in three modes the
# pooled variances are those of the whole mixture, not of one mode (0.25). And with a
# fixed number of leapfrog steps a trajectory can come back to where it started: on a mode
# of standard deviation $\sigma$, in the metric's coordinates, each leapfrog step of size
# $\varepsilon$ turns phase space by $\theta_i = 2\arcsin(\varepsilon\omega_i/2)$ with
# $\omega_i = \sqrt{M^{-1}_{ii}}/\sigma$, so 10 steps make $10\theta_i/2\pi$ turns, and a
# whole number of turns moves nothing. Drawing each chain's number of steps uniformly from
# 1 to 10 at every iteration (`jitter_num_steps=True`) breaks the resonance. Below: both
# runs' step, metric and turns, and the lag-1 autocorrelation and per-chain ESS of $x_1$
# (`ess_bulk` of each chain alone, averaged: mixing within a mode). The jittered run's
# package count is the mean of the chains' steps, while the batch executes the longest.

# %%
counted = Counted(mixture)
runs["mixture", "hmc jitter"] = genmcmc.sample(
    counted,
    genmcmc.build("hmc", num_steps=10, jitter_num_steps=True),
    starts["mixture"],
    num_samples=num_samples,
    num_warmup=num_warmup,
    seed=2,
    progress=False,
)
executed["mixture", "hmc jitter"] = (counted.gradients, counted.densities)
for name in ["hmc", "hmc jitter"]:
    run = runs["mixture", name]
    step = run.params["step_size"]
    inverse_mass = torch.as_tensor(run.params["inverse_mass_matrix"])
    omega = inverse_mass.sqrt() / 0.5
    turns = 10 * 2 * torch.asin((step * omega / 2).clamp(max=1.0)) / (2 * torch.pi)
    x1 = run.samples[:, :, 0].double()
    lag1 = diagnostics.autocorrelation(x1)[1].mean()
    per_chain_ess = diagnostics.ess_bulk(x1[:, None, :]).mean()  # each chain on its own
    grads = executed["mixture", name][0] / num_chains / run.num_steps
    print(
        f"{name:10s} step {step:.3f}  M^-1 diag {[round(v, 2) for v in inverse_mass.tolist()]}"
        f"  turns in 10 steps {[round(v, 2) for v in turns.tolist()]}"
        f"\n{'':10s} accept {run.info['accept_prob'].double().mean():.3f}  lag-1 autocorrelation"
        f" {lag1:.3f}  per-chain ESS {per_chain_ess:.0f} of {num_samples}"
        f"  grad/it counted {run.num_grad_evals / run.num_steps:.1f}, executed {grads:.1f}"
    )

# %% [markdown]
# **What the numbers show** (full run: 64 chains × (300 + 500) iterations, seeds fixed; the
# quick run's numbers are too small to read, and ESS/s depends on the machine's load).
#
# - *Correlated Gaussian.* HMC wins outright: ESS 35 000 from 32 000 draws (IAT 0.9,
#   anticorrelated draws), 69 ESS per 1000 gradients against 19 for NUTS, 6.6 for MALA and
#   2 for ULA, and the most ESS per second. MH, with no gradient, gets 12.5 per 1000
#   density evaluations, more than MALA and ULA: Langevin steps are limited by the thin
#   direction (variance 0.05) and crawl along the long one (1.95). Only HMC and NUTS reach
#   R-hat ≤ 1.01 in this budget; ULA and annealed Langevin are far from it (1.7, 2.0).
#   ULA's bias is there as predicted: variance 0.0558 ± 0.0010 along the thin direction
#   against the exact 0.05 (theory for ε = 0.01: 0.0556), where MALA's Metropolis
#   correction gives 0.0503 ± 0.0006.
# - *Banana.* In two dimensions the random walk holds its own: MH gets the most ESS per
#   evaluation (28 per 1000, HMC 19) and at least HMC's ESS per second here, but HMC has
#   6.7 times its ESS per iteration and the only R-hat below 1.01. MALA and the
#   unadjusted chains are the slowest; annealing from $T_0 = 30$ throws chains far into
#   the banana's arms ($x_1 \approx 9$ in the traces), from which steps of 0.02 do not
#   bring them back: R-hat 3.9.
# - *Mixture.* No local sampler moves between modes after warm-up: 0 of 64 chains switch,
#   ULA's and MALA's mode fractions are exactly those of the start, and MH's, HMC's and
#   NUTS's differ from them only by chains that changed mode during warm-up. Their bulk
#   ESS, about 90, is about one per chain, and R-hat is 1.8–2.6, while the within-chain
#   autocorrelations of all but HMC fall to zero within ~20 lags: a chain cannot see the
#   modes it never visits, R-hat can. Annealed Langevin ends closer to the weights than
#   the start (total variation 0.19 against 0.41) but still flatter than them (0.31 ± 0.06
#   in the mode of weight 0.5): each chain stays in the mode it froze into.
#   MH with independence jumps moves every chain between modes and its fractions match the
#   weights within one standard error (TV 0.016); its R-hat, 1.10, says 500 draws are still
#   too few for a tight answer. HMC hardly moves even within its modes: 10 steps make 2.02
#   turns along $x_1$, lag-1 autocorrelation 0.98 and 7 effective draws per chain of 500;
#   with jittered steps 0.07 and 426.
# - NUTS spends its gradients well on the Gaussian (second to HMC per gradient) and
#   comes close to converging on both unimodal targets (R-hat 1.007 and 1.031), but per
#   second it trails HMC by a factor of 15–30: batched chains execute about 2.2 times the
#   leapfrog steps they need, every chain waiting for the deepest tree.
#
# The table is one seed. The closest comparison above, MH against HMC per evaluation on
# the banana (1.5×), is repeated below with two more seeds; ESS/s also depends on the
# machine's load.

# %%
print("banana, ESS per 1000 evaluations by seed")
for name in ["mh", "hmc"]:
    values = [table["banana", name]["ESS/1k evals"]]
    for seed in (3, 4):
        run = genmcmc.sample(
            targets["banana"],
            make_sampler(name, "banana"),
            starts["banana"],
            num_samples=num_samples,
            num_warmup=num_warmup,
            seed=seed,
            progress=False,
        )
        values.append(measure(run)["ESS/1k evals"])
    print(f"{name:4s}" + "".join(f"{v:8.2f}" for v in values))

# %% [markdown]
# MH stays ahead of HMC per evaluation in all three seeds (28–42 against 17–19 per 1000);
# the spread between seeds, up to 1.5× for MH, is the scale of noise to keep in mind when
# reading the table's smaller differences.

# %% [markdown]
# ## 4. Diagnostics
#
# `genmcmc.diagnostics.summarize` gives, per coordinate, the mean, sd, their Monte Carlo
# standard errors, bulk and tail ESS and R-hat (equal to ArviZ's). First on NUTS on the
# banana (exact mean 0, sd 2 and 1.73):

# %%
STATS = ["mean", "sd", "mcse_mean", "mcse_sd", "ess_bulk", "ess_tail", "rhat"]


def print_summary(title, draws):
    stats = diagnostics.summarize(draws.double())
    print(title)
    print(f"{'':6s}" + "".join(f"{k:>11s}" for k in STATS))
    for i in range(draws.shape[-1]):
        print(f"x[{i}]  " + "".join(f"{stats[k][i].item():11.4g}" for k in STATS))


print_summary("nuts on the banana", runs["banana", "nuts"].samples)
print("exact sd:", [round(v, 3) for v in targets["banana"].variance.sqrt().tolist()])

# %% [markdown]
# NUTS's means and sds are within 2 MCSE of the exact values; its R-hat of 1.03 still asks
# for a longer run by the 1.01 rule.
#
# **A run that has not mixed.** MALA with its step size frozen at $10^{-4}$ (no
# adaptation), same starts, same budget. Almost every proposal is accepted, which says
# nothing about mixing: in 800 steps the chains move a median distance of 0.6 (the random
# walk alone would give $\sqrt{2\varepsilon n} = 0.4$) and stay near where the box put
# them. R-hat far above 1.01 and a bulk ESS of about one per chain flag it; the summary's
# sds are nearer the starting box's ($12/\sqrt{12} = 3.46$) than the banana's.

# %%
stuck = genmcmc.sample(
    targets["banana"],
    genmcmc.build("mala", step_size=1e-4, adapt_step_size=False, adapt_mass_matrix=False),
    starts["banana"],
    num_samples=num_samples,
    num_warmup=num_warmup,
    seed=2,
    progress=False,
)
moved = (stuck.samples[-1] - starts["banana"]).norm(dim=1)
print(
    f"acceptance: {stuck.info['accept_prob'].double().mean():.3f}; distance from the start "
    f"after {stuck.num_steps} steps: median {moved.median():.2f}, max {moved.max():.2f}"
)
print_summary("mala, step size 1e-4", stuck.samples)

fig, axes = plt.subplots(1, 2, figsize=(12, 3), sharey=True, layout="constrained")
for ax, (title, run) in zip(
    axes, [("mala, step 1e-4", stuck), ("mala, adapted step", runs["banana", "mala"])], strict=True
):
    ax.plot(run.samples[:, :8, 0], lw=0.6, antialiased=False)
    ax.set(title=f"{title}: $x_1$ of 8 chains", xlabel="draw")
plt.show()
