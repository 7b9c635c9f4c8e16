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
# # Optimization and sampling: SGD, SGLD and the posterior
#
# The course's optimization part: Langevin dynamics with a mini-batch gradient is an optimizer
# that samples (Welling & Teh 2011, [ICML](https://www.stats.ox.ac.uk/~teh/research/compstats/WelTeh2011a.pdf)).
# `genmcmc.optim` makes SGLD (and pSGLD, SGHMC) drop-in `torch.optim` optimizers. Three
# checks, each with a measured number and a figure:
#
# a. Welling & Teh (2011)'s mixture posterior: SGLD (minibatch 1, polynomial decay
#    γ = 0.55) against the exact grid posterior, by total-variation distance;
# b. SGD against SGLD on a 1-D loss with a wide global basin and narrow local minima: the
#    fraction of runs that end in the global basin;
# c. MAP against the posterior in Bayesian logistic regression on scikit-learn's
#    breast-cancer data: an SGLD ensemble (`PosteriorSamples.predict`) against the SGD MAP
#    estimate, both against an HMC reference posterior: accuracy, NLL, ECE.
#
# `make notebooks` regenerates and executes every notebook (this one ≤ 3 min on 2 cores);
# `python notebooks/04_optimization.py` runs it as a plain script; `GENMCMC_QUICK=1` gives
# the smoke run of the slow test tier. The numbers are quoted in docs/optim.md.

# %%
import math
import os
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch
from sklearn.datasets import load_breast_cancer
from sklearn.model_selection import train_test_split
from sklearn.preprocessing import StandardScaler
from torch import Tensor, nn
from torch.nn.functional import binary_cross_entropy_with_logits

import genmcmc
from genmcmc.optim import SGLD, PolynomialDecay, PosteriorSamples
from genmcmc.samplers import build

QUICK = os.environ.get("GENMCMC_QUICK") == "1"  # smoke run (slow test tier): tiny sizes
FIGURES = Path(os.environ.get("GENMCMC_FIGURES", "figures"))  # make notebooks: docs/img
FIGURES.mkdir(parents=True, exist_ok=True)
plt.rcParams["figure.dpi"] = 80  # inline figures too: keeps the executed notebook small
# The tensors here are tiny: one thread avoids the oversubscription that intra-op threads
# suffer on a shared 2-core machine (it made each step ~20x slower there).
torch.set_num_threads(1)
BEGAN = time.perf_counter()
print(f"torch {torch.__version__}, quick={QUICK}, figures to {FIGURES}")


def save(fig: plt.Figure, name: str) -> None:
    fig.savefig(FIGURES / name, dpi=80, bbox_inches="tight")
    plt.show()


# %% [markdown]
# ## a. Welling & Teh's mixture posterior
#
# θ₁ ~ N(0, 10), θ₂ ~ N(0, 1) (variances), xᵢ ~ ½ N(θ₁, 2) + ½ N(θ₁ + θ₂, 2), 100 points
# drawn at θ = (0, 1). The posterior has two modes, near (0, 1) and (1, −1) (the swap
# (θ₁, θ₂) → (θ₁ + θ₂, −θ₂) relabels the components; only the prior breaks the tie).
#
# SGLD with minibatch 1 as in the paper, on many chains at once: θ₁ and θ₂ are `[C]`
# parameters in two param groups with the priors' precisions (0.1 and 1), each chain gets
# its own data point per step, and the loss is the sum over chains of each chain's
# minibatch-mean negative log-likelihood (so each chain's gradient is its own). The step
# size decays polynomially, lr_t = a (b + t)^(−0.55), from 0.01 to 1e-4 as in the paper;
# snapshots of the second half of the run are compared with the exact posterior on a grid.
#
# The data seed is 1: its posterior has the paper's two modes. (With 100 points the draw
# matters: seeds 2, 5, 6 and 9 give a posterior with one mode near θ₂ = 0.)

# %%
DATA_SEED, NUM_POINTS = 1, 100
SIGMA1_SQ, SIGMA2_SQ, SIGMAX_SQ = 10.0, 1.0, 2.0
CHAINS_A, STEPS_A, KEEP_EVERY_A = (400, 2500, 25) if QUICK else (2000, 20000, 100)
LR_START, LR_END, GAMMA = 1e-2, 1e-4, 0.55
BOX = (-1.5, 2.5, -3.0, 3.0)  # θ₁ range, θ₂ range
BIN = 0.1  # histogram bins of 0.1 x 0.1
SUB = 8  # grid points per bin and axis (midpoint rule)

g = torch.Generator().manual_seed(DATA_SEED)
second = torch.rand(NUM_POINTS, generator=g) < 0.5
x_data = (
    0.0
    + 1.0 * second.double()
    + math.sqrt(SIGMAX_SQ) * torch.randn(NUM_POINTS, generator=g, dtype=torch.float64)
)


def mixture_loglik(theta1: Tensor, theta2: Tensor, x: Tensor) -> Tensor:
    """log p(x | θ) elementwise (broadcast)."""
    a = -((x - theta1) ** 2) / (2 * SIGMAX_SQ)
    b = -((x - theta1 - theta2) ** 2) / (2 * SIGMAX_SQ)
    return torch.logaddexp(a, b) + math.log(0.5) - 0.5 * math.log(2 * math.pi * SIGMAX_SQ)


# Exact posterior on the grid: bin masses by the midpoint rule on SUB x SUB points per bin.
nb1, nb2 = round((BOX[1] - BOX[0]) / BIN), round((BOX[3] - BOX[2]) / BIN)
h = BIN / SUB
g1 = BOX[0] + h * (torch.arange(nb1 * SUB, dtype=torch.float64) + 0.5)
g2 = BOX[2] + h * (torch.arange(nb2 * SUB, dtype=torch.float64) + 0.5)
T1, T2 = torch.meshgrid(g1, g2, indexing="ij")
log_post = -(T1**2) / (2 * SIGMA1_SQ) - T2**2 / (2 * SIGMA2_SQ)
for chunk in x_data.split(25):
    log_post = log_post + mixture_loglik(T1[..., None], T2[..., None], chunk).sum(-1)
edge = max(log_post[0].max(), log_post[-1].max(), log_post[:, 0].max(), log_post[:, -1].max())
print(f"grid: density on the box's edge / at the mode = {math.exp(edge - log_post.max()):.1e}")
post = (log_post - log_post.max()).exp()
post /= post.sum()
exact_bins = post.reshape(nb1, SUB, nb2, SUB).sum((1, 3)).numpy()
# The two local maxima of the posterior.
pooled = torch.nn.functional.max_pool2d(log_post[None, None], 9, 1, 4)[0, 0]
peaks = ((log_post == pooled) & (log_post > log_post.max() - 5)).nonzero()
modes = sorted((T1[i, j].item(), T2[i, j].item()) for i, j in peaks)
assert len(modes) == 2, modes
modes.sort(key=lambda m: -m[1])  # mode A: θ₂ > 0
print("posterior modes: " + ", ".join(f"({m[0]:.2f}, {m[1]:.2f})" for m in modes))


def run_sgld_mixture(lr_end: float, seed: int) -> tuple[Tensor, float, Tensor]:
    """SGLD on CHAINS_A chains; returns the kept snapshots [K, C, 2], the final lr and, per
    chain, whether it came within 0.5 of both modes at some step of the whole run."""
    gen = torch.Generator().manual_seed(seed)
    theta1 = nn.Parameter(math.sqrt(SIGMA1_SQ) * torch.randn(CHAINS_A, generator=gen))
    theta2 = nn.Parameter(math.sqrt(SIGMA2_SQ) * torch.randn(CHAINS_A, generator=gen))
    groups = [
        {"params": [theta1], "prior_precision": 1 / SIGMA1_SQ},
        {"params": [theta2], "prior_precision": 1 / SIGMA2_SQ},
    ]
    optimizer = SGLD(groups, lr=LR_START, num_data=NUM_POINTS, seed=seed + 1)
    if lr_end < LR_START:  # lr_t = a (b + t)^(-γ) from LR_START to lr_end over the run
        b = STEPS_A / ((LR_START / lr_end) ** (1 / GAMMA) - 1)
        scheduler = PolynomialDecay(optimizer, b=b, gamma=GAMMA)
    else:
        scheduler = None
    x32 = x_data.float()
    kept = []
    centres = torch.tensor(modes, dtype=torch.float32)
    visited = torch.zeros(2, CHAINS_A, dtype=torch.bool)
    for t in range(STEPS_A):
        index = torch.randint(0, NUM_POINTS, (CHAINS_A,), generator=gen)  # minibatch 1
        optimizer.zero_grad(set_to_none=True)
        (-mixture_loglik(theta1, theta2, x32[index])).sum().backward()
        optimizer.step()
        if scheduler is not None:
            scheduler.step()
        with torch.no_grad():
            position = torch.stack([theta1, theta2], -1)
            visited |= (position - centres[:, None]).norm(dim=-1) < 0.5
        if t + 1 > STEPS_A // 2 and (t + 1) % KEEP_EVERY_A == 0:
            kept.append(torch.stack([theta1.detach(), theta2.detach()], -1).clone())
    return torch.stack(kept).double(), optimizer.param_groups[0]["lr"], visited.all(0)


def binned(points: Tensor) -> tuple[np.ndarray, float]:
    """Fractions in the grid's bins and the fraction outside the box."""
    hist, _, _ = np.histogram2d(
        points[:, 0].numpy(),
        points[:, 1].numpy(),
        bins=[nb1, nb2],
        range=[[BOX[0], BOX[1]], [BOX[2], BOX[3]]],
    )
    return hist / len(points), 1.0 - hist.sum() / len(points)


def total_variation(points: Tensor) -> float:
    frac, outside = binned(points)
    return 0.5 * (np.abs(frac - exact_bins).sum() + outside)


def iid_tv(n: int, repeats: int = 5) -> float:
    """Mean TV of n i.i.d. exact draws (binned): the floor that finite n sets."""
    rng = np.random.default_rng(0)
    p = exact_bins.ravel() / exact_bins.sum()
    tvs = [0.5 * np.abs(rng.multinomial(n, p) / n - p).sum() for _ in range(repeats)]
    return float(np.mean(tvs))


def near(points: Tensor, mode, radius: float = 0.5) -> float:
    return float(((points - torch.tensor(mode)).norm(dim=-1) < radius).double().mean())


def exact_near(mode, radius: float = 0.5) -> float:
    return float(post[((T1 - mode[0]) ** 2 + (T2 - mode[1]) ** 2).sqrt() < radius].sum())


t0 = time.perf_counter()
kept_a, lr_final, visited_both = run_sgld_mixture(LR_END, seed=10)
time_a = time.perf_counter() - t0
kept_const, _, _ = run_sgld_mixture(LR_START, seed=10)  # negative control: no decay
samples_a = kept_a.reshape(-1, 2)
final_a = kept_a[-1]
result_a = {
    "tv": total_variation(samples_a),
    "tv_iid": iid_tv(len(samples_a)),
    "tv_final": total_variation(final_a),
    "tv_final_iid": iid_tv(len(final_a)),
    "tv_const": total_variation(kept_const.reshape(-1, 2)),
    "upper": float((samples_a[:, 1] > 0).double().mean()),
    "upper_exact": float(post[T2 > 0].sum()),
    "near": [near(samples_a, m) for m in modes],
    "near_exact": [exact_near(m) for m in modes],
    # chains that came within 0.5 of both modes: at some step, at some kept snapshot
    "both_run": float(visited_both.double().mean()),
    "both_kept": float(
        (
            ((kept_a - torch.tensor(modes[0])).norm(dim=-1) < 0.5).any(0)
            & ((kept_a - torch.tensor(modes[1])).norm(dim=-1) < 0.5).any(0)
        )
        .double()
        .mean()
    ),
}
print(
    f"a. {CHAINS_A} chains x {STEPS_A} SGLD steps (minibatch 1, lr {LR_START:g} -> "
    f"{lr_final:.2g}, γ = {GAMMA}) in {time_a:.1f} s; {kept_a.shape[0]} snapshots per chain "
    f"from the second half: n = {len(samples_a)}"
)
print(
    f"   TV(SGLD, exact) on {nb1}x{nb2} bins of {BIN}: {result_a['tv']:.3f} "
    f"(i.i.d. exact draws of the same n: {result_a['tv_iid']:.3f}); final snapshot of the "
    f"{CHAINS_A} independent chains: {result_a['tv_final']:.3f} "
    f"(i.i.d. floor at n = {CHAINS_A}: {result_a['tv_final_iid']:.3f})"
)
print(f"   constant lr {LR_START:g}, no decay (negative control): TV {result_a['tv_const']:.3f}")
print(f"   fraction with θ₂ > 0: SGLD {result_a['upper']:.3f}, exact {result_a['upper_exact']:.3f}")
for m, s, e in zip(modes, result_a["near"], result_a["near_exact"], strict=True):
    print(f"   within 0.5 of mode ({m[0]:.2f}, {m[1]:.2f}): SGLD {s:.3f}, exact {e:.3f}")
print(
    f"   chains within 0.5 of both modes: at some step of the run {result_a['both_run']:.3f}, "
    f"at some kept snapshot (second half) {result_a['both_kept']:.3f}"
)

# %%
fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), sharex=True, sharey=True)
extent = [BOX[0], BOX[1], BOX[2], BOX[3]]
vmax = exact_bins.max() / BIN**2
panels = [
    (exact_bins, "exact posterior (grid)"),
    (binned(samples_a)[0], f"SGLD, lr {LR_START:g} → {LR_END:g}: TV {result_a['tv']:.3f}"),
    (
        binned(kept_const.reshape(-1, 2))[0],
        f"SGLD, constant lr {LR_START:g}: TV {result_a['tv_const']:.3f}",
    ),
]
for ax, (mass, title) in zip(axes, panels, strict=True):
    ax.imshow(
        mass.T / BIN**2,
        origin="lower",
        extent=extent,
        aspect="auto",
        cmap="viridis",
        vmin=0,
        vmax=vmax,
    )
    ax.contour(
        g1.numpy(),
        g2.numpy(),
        (post / post.max()).T.numpy(),
        levels=[0.01, 0.1, 0.5],
        colors="w",
        linewidths=0.7,
    )
    ax.plot(*zip(*modes, strict=True), "r+", ms=10)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("θ₁")
axes[0].set_ylabel("θ₂")
fig.suptitle(
    f"Welling & Teh's mixture posterior: {CHAINS_A} SGLD chains, minibatch 1 "
    "(white: exact 1/10/50% of peak density)",
    fontsize=11,
)
save(fig, "sgld_mixture.png")


# %% [markdown]
# ## b. Noise escapes local minima: SGD against SGLD
#
# A 1-D loss with a wide global basin around 0 and six narrow local minima at
# ±2.5, ±4, ±5.5: L(x) = 0.04 x² − 2 exp(−x²/2) − Σₖ 1.2 exp(−(x − cₖ)² / (2 · 0.2²)).
# Runs start uniformly on [−6, 6]. SGD takes lr 0.02; SGLD takes lr η = 0.04 (the same drift,
# η/2 = 0.02; `num_data=1`: the loss is the whole potential) at temperature T for the first
# 3/4 of the steps, then `add_noise=False` for the rest (plain descent into the basin it is
# in). A run ends in the global basin if its final x lies between the two maxima around 0.
# The runs are the elements of one `[R]` parameter (summed losses): independent starts and
# independent noise.

# %%
CENTRES = torch.tensor([-5.5, -4.0, -2.5, 2.5, 4.0, 5.5])
RUNS_B, STEPS_B = (200, 1600) if QUICK else (200, 4000)
LR_B, T_B = 0.04, 0.3
SWEEP_T = (0.1, 0.2, 0.3, 0.5, 1.0)


def multimodal_loss(x: Tensor) -> Tensor:
    wells = (1.2 * torch.exp(-((x[..., None] - CENTRES) ** 2) / (2 * 0.2**2))).sum(-1)
    return 0.04 * x**2 - 2.0 * torch.exp(-(x**2) / 2) - wells


xs = torch.linspace(-7, 7, 14001, dtype=torch.float64)
curve = multimodal_loss(xs)
is_max = (curve[1:-1] > curve[:-2]) & (curve[1:-1] > curve[2:])
maxima = xs[1:-1][is_max]
basin = (maxima[maxima < 0].max().item(), maxima[maxima > 0].min().item())
is_min = (curve[1:-1] < curve[:-2]) & (curve[1:-1] < curve[2:])
minima = [
    (round(a, 2), round(b, 3))
    for a, b in zip(xs[1:-1][is_min].tolist(), curve[1:-1][is_min].tolist(), strict=True)
]
print(f"b. local minima (x, L): {minima}; global basin {basin[0]:.2f} < x < {basin[1]:.2f}")


def run_descent(kind: str, temperature: float = T_B, seed: int = 0) -> Tensor:
    start = torch.rand(RUNS_B, generator=torch.Generator().manual_seed(seed)) * 12 - 6
    x = nn.Parameter(start.clone())
    if kind == "sgd":
        optimizer = torch.optim.SGD([x], lr=LR_B / 2)
    else:
        optimizer = SGLD([x], lr=LR_B, num_data=1, temperature=temperature, seed=seed + 1)
    for t in range(STEPS_B):
        if kind == "sgld" and t == 3 * STEPS_B // 4:
            optimizer.param_groups[0]["add_noise"] = False
        optimizer.zero_grad(set_to_none=True)
        multimodal_loss(x).sum().backward()
        optimizer.step()
    return x.detach()


def in_basin(x: Tensor) -> float:
    return float(((x > basin[0]) & (x < basin[1])).double().mean())


start_b = torch.rand(RUNS_B, generator=torch.Generator().manual_seed(0)) * 12 - 6
final_sgd = run_descent("sgd")
final_sgld = run_descent("sgld")
result_b = {"start": in_basin(start_b), "sgd": in_basin(final_sgd), "sgld": in_basin(final_sgld)}
sweep = {T: in_basin(run_descent("sgld", temperature=T)) for T in SWEEP_T}


def stationary_mass(T: float) -> float:
    p = torch.exp(-(curve - curve.min()) / T)
    return float(p[(xs > basin[0]) & (xs < basin[1])].sum() / p.sum())


print(f"   {RUNS_B} runs x {STEPS_B} steps; starts in the global basin: {result_b['start']:.3f}")
print(
    f"   end in the global basin: SGD {result_b['sgd']:.3f}, SGLD (T = {T_B}) "
    f"{result_b['sgld']:.3f}"
)
for T, frac in sweep.items():
    print(f"   SGLD T = {T}: {frac:.3f} (exp(-L/T) mass of the basin: {stationary_mass(T):.3f})")

# %%
fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True, height_ratios=[1.2, 1])
axes[0].plot(xs, curve, "k", lw=1.2, label="loss L(x)")
density = torch.exp(-(curve - curve.min()) / T_B)
axes[0].plot(
    xs,
    curve.min() + density / density.max() * 1.5,
    "C1",
    lw=1,
    label=f"exp(−L/T), T = {T_B} (scaled)",
)
axes[0].axvspan(*basin, color="C2", alpha=0.12, label="global basin")
axes[0].legend(fontsize=8, loc="upper center")
axes[0].set_ylabel("L(x)")
bins_b = np.linspace(-6.5, 6.5, 131)
axes[1].hist(
    final_sgd.numpy(), bins_b, alpha=0.6, label=f"SGD: {result_b['sgd']:.0%} in the global basin"
)
axes[1].hist(
    final_sgld.numpy(),
    bins_b,
    alpha=0.6,
    label=f"SGLD (T = {T_B}, then noise off): {result_b['sgld']:.0%}",
)
axes[1].axvspan(*basin, color="C2", alpha=0.12)
axes[1].set_xlabel("x at the end of the run")
axes[1].set_ylabel(f"runs (of {RUNS_B})")
axes[1].legend(fontsize=8)
fig.suptitle(f"{RUNS_B} runs from uniform starts on [−6, 6], {STEPS_B} steps each", fontsize=11)
save(fig, "sgld_escape.png")


# %% [markdown]
# ## c. Bayesian logistic regression: SGLD ensemble against SGD MAP
#
# Breast-cancer data (569 × 30), a stratified 70/30 split (`random_state=0`), features
# standardised with the training set's statistics. Model `nn.Linear(30, 1)`; prior
# N(0, I) on weights and bias, i.e. `prior_precision = λ = 1` for SGLD and
# `weight_decay = λ / N` for SGD, which then has the same minimiser (the MAP).
#
# - SGD MAP: minibatch 32, lr 0.1 with cosine decay to 0.
# - SGLD: minibatch 32, constant lr 2e-3; `PosteriorSamples(burn_in, thin)` keeps
#   snapshots; `predict(..., transform=torch.sigmoid)` averages p(y = 1 | x, θₛ).
# - Reference: the exact posterior by HMC (`genmcmc.samplers`, full batch, adapted step
#   size and diagonal mass; jittered trajectory lengths: without them this near-Gaussian
#   posterior gives near-periodic trajectories and R-hat ≈ 1.15).
#
# Metrics on the test set: accuracy, mean NLL, and ECE with 10 equal-width bins of the
# top-label confidence max(p, 1 − p) (Guo et al. 2017).

# %%
BATCH_C, LAMBDA = 32, 1.0
MAP_STEPS, SGLD_STEPS, LR_SGLD = (3000, 5000, 2e-3) if QUICK else (20000, 30000, 2e-3)
BURN_IN, THIN = SGLD_STEPS // 6, 25
HMC_WARMUP, HMC_DRAWS = (200, 200) if QUICK else (500, 500)

X_all, y_all = load_breast_cancer(return_X_y=True)
X_tr, X_te, y_tr, y_te = train_test_split(
    X_all, y_all, test_size=0.3, random_state=0, stratify=y_all
)
scaler = StandardScaler().fit(X_tr)
X_tr = torch.tensor(scaler.transform(X_tr), dtype=torch.float32)
X_te = torch.tensor(scaler.transform(X_te), dtype=torch.float32)
y_tr = torch.tensor(y_tr, dtype=torch.float32)
y_te = torch.tensor(y_te, dtype=torch.float32)
N_TRAIN, DIM = X_tr.shape


def ece(p: Tensor, y: Tensor, bins: int = 10) -> float:
    confidence = torch.maximum(p, 1 - p)
    correct = ((p > 0.5).float() == y).float()
    index = (confidence * bins).long().clamp(max=bins - 1)
    total = 0.0
    for b in range(bins):
        sel = index == b
        if sel.any():
            total += sel.float().mean().item() * abs(correct[sel].mean() - confidence[sel].mean())
    return float(total)


def metrics(p: Tensor) -> dict[str, float]:
    p = p.clamp(1e-7, 1 - 1e-7)
    nll = -(y_te * p.log() + (1 - y_te) * (1 - p).log()).mean()
    return {
        "acc": float(((p > 0.5).float() == y_te).float().mean()),
        "nll": float(nll),
        "ece": ece(p, y_te),
    }


def minibatch_loss(model: nn.Module, gen: torch.Generator) -> Tensor:
    index = torch.randint(0, N_TRAIN, (BATCH_C,), generator=gen)
    return binary_cross_entropy_with_logits(model(X_tr[index]).squeeze(-1), y_tr[index])


# SGD MAP
torch.manual_seed(0)
map_model = nn.Linear(DIM, 1)
sgd = torch.optim.SGD(map_model.parameters(), lr=0.1, weight_decay=LAMBDA / N_TRAIN)
cosine = torch.optim.lr_scheduler.CosineAnnealingLR(sgd, MAP_STEPS)
gen_c = torch.Generator().manual_seed(0)
t0 = time.perf_counter()
for _ in range(MAP_STEPS):
    sgd.zero_grad(set_to_none=True)
    minibatch_loss(map_model, gen_c).backward()
    sgd.step()
    cosine.step()
time_map = time.perf_counter() - t0
map_model.zero_grad()
full_objective = binary_cross_entropy_with_logits(map_model(X_tr).squeeze(-1), y_tr) + (
    LAMBDA / N_TRAIN / 2 * sum(p.square().sum() for p in map_model.parameters())
)
full_objective.backward()
map_grad_norm = math.sqrt(sum(p.grad.square().sum().item() for p in map_model.parameters()))

# SGLD ensemble
torch.manual_seed(0)
sgld_model = nn.Linear(DIM, 1)
sgld = SGLD(sgld_model.parameters(), lr=LR_SGLD, num_data=N_TRAIN, prior_precision=LAMBDA, seed=0)
posterior = PosteriorSamples(burn_in=BURN_IN, thin=THIN, max_samples=SGLD_STEPS)
t0 = time.perf_counter()
for step in range(1, SGLD_STEPS + 1):
    sgld.zero_grad(set_to_none=True)
    minibatch_loss(sgld_model, gen_c).backward()
    sgld.step()
    posterior.update(sgld_model, step)
time_sgld = time.perf_counter() - t0

with torch.no_grad():
    p_map = torch.sigmoid(map_model(X_te).squeeze(-1))
p_sgld = posterior.predict(sgld_model, X_te, transform=torch.sigmoid).squeeze(-1)

# HMC reference posterior (full batch): θ = (weights, bias)
X_tr1 = torch.cat([X_tr, torch.ones(N_TRAIN, 1)], 1)


def log_posterior(theta: Tensor) -> Tensor:  # [C, DIM + 1] -> [C]
    logits = theta @ X_tr1.T
    targets = y_tr.expand_as(logits)
    loglik = -binary_cross_entropy_with_logits(logits, targets, reduction="none").sum(-1)
    return loglik - LAMBDA / 2 * theta.square().sum(-1)


t0 = time.perf_counter()
hmc = genmcmc.sample(
    log_posterior,
    build("hmc", step_size=0.05, num_steps=20, jitter_num_steps=True),
    torch.zeros(32, DIM + 1),
    num_samples=HMC_DRAWS,
    num_warmup=HMC_WARMUP,
    seed=0,
    progress=False,
)
time_hmc = time.perf_counter() - t0
theta_hmc = hmc.samples.reshape(-1, DIM + 1)
p_hmc = torch.sigmoid(theta_hmc[:, :DIM] @ X_te.T + theta_hmc[:, DIM:]).mean(0)
summary = hmc.summary()
theta_sgld = torch.stack([torch.cat([s["weight"].flatten(), s["bias"]]) for s in posterior.samples])
sd_ratio = (theta_sgld.std(0) / theta_hmc.std(0)).numpy()

result_c = {
    "SGD MAP": metrics(p_map),
    "SGLD ensemble": metrics(p_sgld),
    "HMC reference": metrics(p_hmc),
}
print(
    f"c. breast cancer: {N_TRAIN} train / {len(y_te)} test; SGD MAP {MAP_STEPS} steps "
    f"({time_map:.1f} s, final full-batch gradient norm {map_grad_norm:.1e}); SGLD "
    f"{SGLD_STEPS} steps ({time_sgld:.1f} s), {len(posterior)} snapshots; HMC 32 chains x "
    f"{HMC_DRAWS} draws ({time_hmc:.1f} s, max R-hat {float(summary.columns['rhat'].max()):.3f}, "
    f"min bulk ESS {float(summary.columns['ess_bulk'].min()):.0f})"
)
for name, m in result_c.items():
    print(f"   {name:14s} accuracy {m['acc']:.4f}  NLL {m['nll']:.4f}  ECE {m['ece']:.4f}")
print(
    f"   SGLD vs HMC: posterior sd ratio per coordinate {sd_ratio.min():.2f}..{sd_ratio.max():.2f} "
    f"(mean {sd_ratio.mean():.2f}); predictive |p_SGLD - p_HMC| mean "
    f"{(p_sgld - p_hmc).abs().mean():.4f}, max {(p_sgld - p_hmc).abs().max():.3f}; "
    f"|p_MAP - p_HMC| mean {(p_map - p_hmc).abs().mean():.4f}, max "
    f"{(p_map - p_hmc).abs().max():.3f}"
)

# Paired bootstrap over the test set: how much of the differences is test-set noise.
boot = torch.randint(0, len(y_te), (1000, len(y_te)), generator=torch.Generator().manual_seed(0))


def nll_points(p: Tensor) -> Tensor:
    p = p.clamp(1e-7, 1 - 1e-7)
    return -(y_te * p.log() + (1 - y_te) * (1 - p).log())


nll_diff = (nll_points(p_sgld) - nll_points(p_map))[boot].mean(1)
ece_boot = {
    name: torch.tensor([ece(p[i], y_te[i]) for i in boot[:200]])
    for name, p in (("SGD MAP", p_map), ("SGLD ensemble", p_sgld))
}
ece_diff = ece_boot["SGLD ensemble"] - ece_boot["SGD MAP"]
print(
    f"   bootstrap over the test set: NLL(SGLD) - NLL(MAP) = "
    f"{float(nll_points(p_sgld).mean() - nll_points(p_map).mean()):+.4f} "
    f"(sd {nll_diff.std():.4f}, 1000 resamples); ECE(SGLD) - ECE(MAP) sd "
    f"{ece_diff.std():.4f} (200 resamples); ECE sd: MAP {ece_boot['SGD MAP'].std():.4f}, "
    f"SGLD {ece_boot['SGLD ensemble'].std():.4f}"
)

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 4.3))
edges = np.linspace(0.5, 1.0, 6)
for (name, p), colour in zip(
    (("SGD MAP", p_map), ("SGLD ensemble", p_sgld), ("HMC reference", p_hmc)),
    ("C0", "C1", "C2"),
    strict=True,
):
    confidence = torch.maximum(p, 1 - p).numpy()
    correct = ((p > 0.5).float() == y_te).float().numpy()
    index = np.clip(np.digitize(confidence, edges) - 1, 0, len(edges) - 2)
    centres, accs, counts = [], [], []
    for b in range(len(edges) - 1):
        if (index == b).any():
            centres.append(confidence[index == b].mean())
            accs.append(correct[index == b].mean())
            counts.append(int((index == b).sum()))
    m = result_c[name]
    axes[0].plot(
        centres,
        accs,
        "-",
        color=colour,
        lw=1,
        alpha=0.7,
        label=f"{name}: acc {m['acc']:.3f}, NLL {m['nll']:.3f}, ECE {m['ece']:.3f}",
    )
    axes[0].scatter(centres, accs, s=8 * np.sqrt(counts), color=colour, alpha=0.8)
axes[0].plot([0.5, 1], [0.5, 1], "k:", lw=1)
axes[0].set_xlabel("confidence max(p, 1 − p) (bin mean)")
axes[0].set_ylabel("accuracy in the bin")
axes[0].set_title("reliability on the test set (bins of 0.1; area ∝ test points)", fontsize=10)
axes[0].set_ylim(-0.02, 1.05)
axes[0].legend(fontsize=7.5, loc="lower right")
axes[1].plot([0, 1], [0, 1], "k:", lw=1)
axes[1].scatter(p_hmc, p_map, s=12, label="SGD MAP", color="C0")
axes[1].scatter(p_hmc, p_sgld, s=12, label="SGLD ensemble", color="C1")
axes[1].set_xlabel("p(y = 1 | x), HMC posterior average")
axes[1].set_ylabel("p(y = 1 | x)")
axes[1].set_title("test-set predictive probabilities against the exact posterior's", fontsize=10)
axes[1].legend(fontsize=8)
save(fig, "sgld_logreg.png")

# %%
print(f"total {time.perf_counter() - BEGAN:.0f} s")
