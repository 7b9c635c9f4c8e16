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
# # 3. Rendering: Monte Carlo integration, importance sampling and Metropolis light transport
#
# The rendering part of the course *MCMC: Bridging Rendering, Optimization, and Generative
# AI* (Singh & Jakob, SIGGRAPH Asia 2024). A pixel is an integral over light paths; a
# renderer is a Monte Carlo estimator of it. This notebook goes from plain Monte Carlo to
# Markov chains on paths:
#
# 1. **Monte Carlo integration** of two integrals with known values (a 1-D one and the
#    irradiance integral $\int_{H^2}\cos\theta\,d\omega = \pi$ over the hemisphere): the error
#    falls as $N^{-1/2}$, measured on a log-log plot.
# 2. **Importance sampling**: the same integrals with good and bad proposals, including
#    proposals with lighter tails than the integrand, whose variance is infinite; then
#    **multiple importance sampling** (MIS) with Veach's balance heuristic, which combines two
#    strategies that are each good in a different region.
# 3. **The renderer** (`genmcmc.render`) on the `caustic` scene: path tracing (PT), path
#    tracing with next-event estimation and MIS (PT+MIS) and primary-sample-space Metropolis
#    light transport (PSSMLT: the registry's `mh` sampler on the path tracer's random numbers,
#    Kelemen et al. 2002) at equal wall time against a reference, over the whole image and over
#    the caustic; then what the PSSMLT chains do in primary sample space.
#
# Run it with `make notebooks` (regenerates and executes every notebook), or as a plain
# script, `python notebooks/03_rendering.py`; `GENMCMC_QUICK=1` gives a smoke run of a few
# seconds (tiny sizes; its numbers mean nothing). The full run takes about 3 minutes on one
# idle CPU thread (4–5 on a shared, loaded machine). The renderer's reference page is
# [docs/render.md](../docs/render.md); the equal-time benchmark with more budgets and seeds is
# `benchmarks/render.py`.

# %%
import math
import os
import time
from pathlib import Path

import matplotlib.pyplot as plt
import torch

import genmcmc
from genmcmc.render import (
    PathTracer,
    PrimarySampleTarget,
    balance_heuristic,
    bootstrap,
    caustic,
    luminance,
    pssmlt_proposal,
    render,
    render_pssmlt,
    tonemap,
)

QUICK = os.environ.get("GENMCMC_QUICK") == "1"  # smoke run (slow test tier): tiny sizes
FIGURES = Path(os.environ.get("GENMCMC_FIGURES", "figures"))  # make notebooks: docs/img
FIGURES.mkdir(parents=True, exist_ok=True)
plt.rcParams["figure.dpi"] = 80  # inline figures too: the executed notebook stays small
DTYPE = torch.float64
NOTEBOOK_START = time.perf_counter()

# %% [markdown]
# ## 1. Monte Carlo integration
#
# To estimate $I = \int f(x)\,dx$, draw $X_1,\dots,X_N$ from a density $p$ and average
# $$\langle I\rangle_N = \frac1N \sum_{i=1}^N \frac{f(X_i)}{p(X_i)}, \qquad
# \mathbb E\,\langle I\rangle_N = I, \qquad
# \operatorname{Var}\langle I\rangle_N = \frac{\sigma^2}{N}, \quad
# \sigma^2 = \int \frac{f^2}{p}\,dx - I^2 .$$
# The root-mean-square error is $\sigma N^{-1/2}$ whatever the dimension — the reason Monte
# Carlo is the tool for the high-dimensional path integrals of rendering. Two integrals with
# known values, both with a uniform $p$:
#
# * 1-D: $\int_0^\pi \sin x\,dx = 2$, $X \sim U(0,\pi)$, $\sigma^2 = \pi^2/2 - 4$;
# * 2-D, the irradiance at a point under a uniform sky of radiance 1:
#   $E = \int_{H^2} \cos\theta\,d\omega = \pi$, with directions uniform on the hemisphere
#   ($p = 1/2\pi$; $\cos\theta = u_1$, $\phi = 2\pi u_2$), $\sigma^2 = 4\pi^2/3 - \pi^2 = \pi^2/3$.
#
# For each $N$ the RMSE is measured over `REPS` independent estimates; the slope of
# $\log \text{RMSE}$ against $\log N$ is fitted by least squares.


# %%
def uniform_hemisphere(u1, u2):
    """Directions uniform on the upper hemisphere (z up), pdf 1/(2π)."""
    cos_theta, phi = u1, 2 * math.pi * u2
    sin_theta = (1 - cos_theta**2).clamp(min=0).sqrt()
    return torch.stack([sin_theta * phi.cos(), sin_theta * phi.sin(), cos_theta], dim=-1)


def estimate_sine(n, reps, generator):
    x = math.pi * torch.rand(reps, n, generator=generator, dtype=DTYPE)
    return (x.sin() / (1 / math.pi)).mean(-1)


def estimate_irradiance(n, reps, generator):
    u1, u2 = torch.rand(2, reps, n, generator=generator, dtype=DTYPE)
    omega = uniform_hemisphere(u1, u2)
    return (omega[..., 2] / (1 / (2 * math.pi))).mean(-1)


REPS = 64 if QUICK else 256
sizes = [2**k for k in range(2, 11 if QUICK else 15)]
integrals = {  # name: (estimator, exact value, exact sigma)
    "∫ sin x dx over [0, π] = 2": (estimate_sine, 2.0, math.sqrt(math.pi**2 / 2 - 4)),
    "∫ cos θ dω over H² = π": (estimate_irradiance, math.pi, math.pi / math.sqrt(3)),
}
generator = torch.Generator().manual_seed(0)
rmse = {}
for name, (estimator, exact, _) in integrals.items():
    rmse[name] = torch.tensor(
        [(estimator(n, REPS, generator) - exact).square().mean().sqrt().item() for n in sizes]
    )
log_n = torch.tensor(sizes, dtype=DTYPE).log()
print(
    f"{'integral':28s} {'RMSE N=' + str(sizes[0]):>12s} {'RMSE N=' + str(sizes[-1]):>14s}"
    f" {'σ/√N at ' + str(sizes[-1]):>14s} {'fitted slope':>13s}"
)
slopes = {}
for name, (_, _, sigma) in integrals.items():
    slope, _ = torch.linalg.lstsq(
        torch.stack([log_n, torch.ones_like(log_n)], 1), rmse[name].double().log().unsqueeze(1)
    ).solution.squeeze(1)
    slopes[name] = slope.item()
    print(
        f"{name:28s} {rmse[name][0].item():12.4f} {rmse[name][-1].item():14.5f}"
        f" {sigma / math.sqrt(sizes[-1]):14.5f} {slopes[name]:13.3f}"
    )

# %%
fig, ax = plt.subplots(figsize=(6, 4))
for (name, (_, _, sigma)), color in zip(integrals.items(), ["C0", "C1"], strict=True):
    ax.loglog(sizes, rmse[name], "o", color=color, label=f"{name}: fitted slope {slopes[name]:.3f}")
    ax.loglog(
        sizes,
        [sigma / math.sqrt(n) for n in sizes],
        "-",
        color=color,
        lw=1,
        label=f"σ N^(-1/2), σ = {sigma:.3f}",
    )
ax.set_xlabel("samples N")
ax.set_ylabel(f"RMSE over {REPS} estimates")
ax.set_title("Monte Carlo error falls as N^(-1/2)")
ax.legend(fontsize=8)
ax.grid(True, which="both", alpha=0.3)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 2. Importance sampling
#
# The variance $\sigma^2 = \int f^2/p - I^2$ depends on the proposal $p$: it is zero for
# $p = f/I$, small when $p$ follows $f$, and **infinite** when $p$ has lighter tails than $f$
# — wherever $f^2/p$ is not integrable. Then the estimator is still unbiased, but its sample
# variance does not settle: it jumps up at each rare sample where $p \ll f$.
#
# Four proposals for each integral (the 1-D one written as $x = \pi t$, $t \in [0,1]$;
# integer-parameter Beta laws are order statistics of uniforms, so everything is drawn from one
# `torch.Generator`):
#
# * **uniform**: $t \sim U(0,1)$; the uniform hemisphere, $p = 1/2\pi$ (section 1);
# * **good**: $t \sim \text{Beta}(2,2)$, $p \propto x(\pi - x)$, close to $\sin x$; the
#   cosine-weighted hemisphere, $p = \cos\theta/\pi = f/I$ — zero variance (the renderer's
#   diffuse sampling);
# * **bad**: $t \sim \text{Beta}(1,3)$, its mass on the left while $f$ is symmetric; directions
#   uniform on the whole sphere, $p = 1/4\pi$, half of them below the horizon where $f = 0$;
# * **light tails**: $t \sim \text{Beta}(5,5)$, a bell like $\sin$, but $p \sim t^4$ at the ends
#   where $f \sim t$, so $f^2/p \sim t^{-2}$ is not integrable; a glossy lobe
#   $p = 5\cos^4\theta/2\pi$, for which $f^2/p \sim \cos^{-2}\theta$ at grazing angles.
#
# $\sigma^2$ is computed by quadrature of $\int f^2/p$ on $[\varepsilon, 1-\varepsilon]$ for two
# cut-offs $\varepsilon$: it converges for the first three, and grows like $1/\varepsilon$ for the
# light-tailed one (infinite variance). The measured variance per sample, $\hat\sigma^2$, is the
# sample variance of $f(X)/p(X)$ over the first $N$ draws of one stream, and at $N = 10^6$ over
# four seeds.


# %%
def beta_pdf(t, a, b):
    log_norm = math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b)
    return (t.log() * (a - 1) + (1 - t).log() * (b - 1) - log_norm).exp()


def beta_order_statistic(n, a, b, generator):
    """Beta(a, b), integers: the a-th smallest of a + b − 1 uniforms."""
    u = torch.rand(n, a + b - 1, generator=generator, dtype=DTYPE)
    return u.sort(dim=-1).values[:, a - 1]


def sine_proposal(a, b):
    """(sampler of x, pdf of x) for x = π t, t ~ Beta(a, b)."""
    return (
        lambda n, g: math.pi * beta_order_statistic(n, a, b, g),
        lambda x: beta_pdf(x / math.pi, a, b) / math.pi,
    )


sine_proposals = {
    "uniform": sine_proposal(1, 1),
    "good: Beta(2,2)": sine_proposal(2, 2),
    "bad: Beta(1,3)": sine_proposal(1, 3),
    "light tails: Beta(5,5)": sine_proposal(5, 5),
}


# Hemisphere proposals depend on θ only (φ uniform, and f = cos θ has no φ): each is
# (sampler of μ = cos θ, pdf in solid angle as a function of μ).
def power_cosine(n_exp):
    """p(ω) = (n+1) cos^n θ / 2π: μ = u^(1/(n+1))."""
    return (
        lambda n, g: torch.rand(n, generator=g, dtype=DTYPE) ** (1 / (n_exp + 1)),
        lambda mu: (n_exp + 1) * mu**n_exp / (2 * math.pi),
    )


hemisphere_proposals = {
    "uniform": power_cosine(0),
    "good: cosine-weighted": power_cosine(1),
    "bad: uniform sphere": (
        lambda n, g: 2 * torch.rand(n, generator=g, dtype=DTYPE) - 1,
        lambda mu: torch.full_like(mu, 1 / (4 * math.pi)),
    ),
    "light tails: cos⁴ lobe": power_cosine(4),
}


def sine_weights(proposal, n, g):
    draw, pdf = proposal
    x = draw(n, g)
    return x.sin() / pdf(x)


def hemisphere_weights(proposal, n, g):
    draw, pdf = proposal
    mu = draw(n, g)
    return mu.clamp(min=0) / pdf(mu)  # f = max(cos θ, 0)


def geometric_grid(eps, num=20001):
    """Points on [eps, 1/2], dense near eps (for integrands singular at 0)."""
    return torch.logspace(math.log10(eps), math.log10(0.5), num, dtype=DTYPE)


def sine_sigma2(proposal, eps):
    """π² ∫ f²/q dt − 4 over [eps, 1 − eps] (q the pdf of t; singular ends are at 0 and 1)."""
    _, pdf = proposal
    t = geometric_grid(eps)
    total = 0.0
    for tt in (t, 1 - t):
        x = math.pi * tt
        total += abs(torch.trapezoid(x.sin() ** 2 / pdf(x), x).item())
    return total - 4.0


def hemisphere_sigma2(proposal, eps):
    """2π ∫ f²/p dμ − π² over μ in [eps, 1] (f = 0 below the horizon)."""
    _, pdf = proposal
    mu = torch.cat([geometric_grid(eps), torch.linspace(0.5, 1, 20001, dtype=DTYPE)[1:]])
    return 2 * math.pi * torch.trapezoid(mu**2 / pdf(mu), mu).item() - math.pi**2


N_MAX = 10**4 if QUICK else 10**6
checkpoints = [n for n in (10**3, 10**4, 10**5, 10**6) if n <= N_MAX]
cases = {
    "∫ sin x dx = 2": (sine_proposals, sine_weights, sine_sigma2, 2.0),
    "∫ cos θ dω = π": (hemisphere_proposals, hemisphere_weights, hemisphere_sigma2, math.pi),
}
running_variance = {}
for integral, (proposals, weights, sigma2, _) in cases.items():
    print(f"\n{integral}")
    print(
        f"{'proposal':24s} {'σ² (ε=1e-3)':>12s} {'σ² (ε=1e-6)':>12s}"
        + "".join(f" {'σ̂², N=' + f'{n:.0e}':>12s}" for n in checkpoints)
        + f" {'σ̂² 4 seeds, min–max':>22s} {'estimate ± MCSE':>20s}"
    )
    for name, proposal in proposals.items():
        w = weights(proposal, N_MAX, torch.Generator().manual_seed(1))
        count = torch.arange(1, N_MAX + 1, dtype=DTYPE)
        mean = w.cumsum(0) / count  # running moments about the final mean (less rounding)
        centred = w - mean[-1]
        var = (centred.square().cumsum(0) / count - (mean - mean[-1]).square()) * count
        running_variance[integral, name] = var / (count - 1).clamp(min=1)
        seeds = [
            weights(proposal, N_MAX, torch.Generator().manual_seed(s)).var().item()
            for s in (2, 3, 4, 5)
        ]
        mcse = math.sqrt(w.var().item() / N_MAX)
        truncated = [max(sigma2(proposal, eps), 0.0) for eps in (1e-3, 1e-6)]  # exact: 0 ≥ 0
        print(
            f"{name:24s} {truncated[0]:12.4g} {truncated[1]:12.4g}"
            + "".join(f" {w[:n].var().item():12.4g}" for n in checkpoints)
            + f" {min(seeds):10.4g} – {max(seeds):<9.4g}"
            + f" {mean[-1].item():11.5f} ± {mcse:.5f}"
        )

# %%
fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
x = torch.linspace(1e-4, math.pi - 1e-4, 400, dtype=DTYPE)
axes[0].plot(x, x.sin() / 2, "k", lw=2.5, label="f / I = sin x / 2")
for name, (_, pdf) in sine_proposals.items():
    axes[0].plot(x, pdf(x), label=name)
axes[0].set_xlabel("x")
axes[0].set_title("1-D integrand and proposals")
axes[0].legend(fontsize=8)
stride = torch.unique(torch.logspace(1, math.log10(N_MAX), 300).long()) - 1
for ax, integral in zip(axes[1:], cases, strict=True):
    for k, name in enumerate(cases[integral][0]):
        var = running_variance[integral, name][stride]
        if var.max() < 1e-12:  # zero variance: nothing to draw on a log axis
            ax.plot([], [], color=f"C{k}", label=f"{name}: σ̂² ≈ 0 (rounding)")
            continue
        ax.loglog(stride + 1, var, color=f"C{k}", label=name)
    ax.set_xlabel("samples N")
    ax.set_ylabel("sample variance of f/p")
    ax.set_title(f"{integral}: variance per sample")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# The cosine-weighted proposal is exact for this integrand (its $\hat\sigma^2$ is rounding
# error), which is why a path tracer samples diffuse bounces that way. The light-tailed
# proposals look reasonable — bell-shaped, peaked where $f$ is large — yet their sample
# variance keeps jumping as $N$ grows and differs from seed to seed: the estimate is unbiased
# but its error does not fall as $N^{-1/2}$, and its reported MCSE cannot be trusted. A
# proposal must be *heavier*-tailed than the integrand.
#
# ### Multiple importance sampling
#
# Often no single proposal is good everywhere. A rendering example in 1-D: a sky whose
# radiance varies smoothly, plus a small, bright light,
# $$f(x) = \tfrac12 + x + \frac{A}{\pi\gamma\,(1 + ((x-c)/\gamma)^2)}, \quad x\in[0,1],\
# c = 0.7,\ \gamma = 0.003,\ A = 1,$$
# with $I = 1 + \tfrac{A}{\pi}\big(\arctan\tfrac{1-c}{\gamma} + \arctan\tfrac{c}{\gamma}\big)$.
# Strategy $a$ ("BSDF sampling") is uniform, good for the sky and bad on the light; strategy
# $b$ ("light sampling") is a Cauchy law centred on the light, twice as wide as it
# ($\gamma_b = 0.006$: a light sampler follows the light's solid angle, not its exact
# contribution), truncated to $[0,1]$ — good on the light and bad for the sky (its density
# falls as $(x-c)^{-2}$, where $f \geq \tfrac12$). Veach's
# multi-sample estimator (Veach & Guibas 1995, [Optimally combining sampling techniques for
# Monte Carlo rendering](https://doi.org/10.1145/218380.218498)) draws $n_a$ samples from $a$
# and $n_b$ from $b$ and weights each by the **balance heuristic**
# $w_i(x) = n_i p_i(x) / \sum_k n_k p_k(x)$:
# $$\langle I\rangle = \sum_{i\in\{a,b\}} \frac1{n_i}\sum_{j=1}^{n_i}
#   w_i(X_{i,j})\,\frac{f(X_{i,j})}{p_i(X_{i,j})}
# = \sum_{i,j} \frac{f(X_{i,j})}{n_a p_a(X_{i,j}) + n_b p_b(X_{i,j})},$$
# unbiased because $w_a + w_b = 1$ wherever $f \neq 0$. Here $n_a = n_b = N/2$. To compare at
# equal cost, every estimator's variance is reported per sample, $N\operatorname{Var}\langle
# I\rangle$ (exact by quadrature on a $2\cdot10^6$-point grid, and measured over `MIS_REPS`
# estimates of $N$ = `MIS_N` samples each). The split of $\int f^2/p$ between the light
# ($|x - c| < 0.05$) and the rest shows where each strategy fails.

# %%
C, A, GAMMA_LIGHT, GAMMA_SAMPLE = 0.7, 1.0, 0.003, 0.006
I_MIS = 1 + A / math.pi * (math.atan((1 - C) / GAMMA_LIGHT) + math.atan(C / GAMMA_LIGHT))
Z = math.atan((1 - C) / GAMMA_SAMPLE) + math.atan(C / GAMMA_SAMPLE)


def f_light(x):
    return 0.5 + x + A / (math.pi * GAMMA_LIGHT * (1 + ((x - C) / GAMMA_LIGHT) ** 2))


def p_uniform(x):
    return torch.ones_like(x)


def p_light(x):
    return 1 / (GAMMA_SAMPLE * Z * (1 + ((x - C) / GAMMA_SAMPLE) ** 2))


def draw_uniform(shape, g):
    return torch.rand(shape, generator=g, dtype=DTYPE)


def draw_light(shape, g):
    u = torch.rand(shape, generator=g, dtype=DTYPE)
    return C + GAMMA_SAMPLE * torch.tan(-math.atan(C / GAMMA_SAMPLE) + Z * u)


MIS_N = 64 if QUICK else 256
MIS_REPS = 2000 if QUICK else 20000
grid = torch.linspace(0, 1, 2_000_001, dtype=DTYPE)
near = (grid - C).abs() < 0.05


def exact_per_sample_variance(p):
    """σ² = ∫ f²/p − I², and ∫ f²/p split into (near the light, elsewhere)."""
    g2 = f_light(grid) ** 2 / p(grid)
    near_part = torch.trapezoid(torch.where(near, g2, 0.0), grid).item()
    total = torch.trapezoid(g2, grid).item()
    return total - I_MIS**2, near_part, total - near_part


def exact_mis_variance():
    """N·Var for n_a = n_b = N/2: 2·(Var_a[g] + Var_b[g]), g = f / (p_a + p_b)."""
    g = f_light(grid) / (p_uniform(grid) + p_light(grid))
    total = 0.0
    for p in (p_uniform, p_light):
        second = torch.trapezoid(g**2 * p(grid), grid).item()
        first = torch.trapezoid(g * p(grid), grid).item()
        total += second - first**2
    return 2 * total


def mis_estimates(g):
    xa = draw_uniform((MIS_REPS, MIS_N // 2), g)
    xb = draw_light((MIS_REPS, MIS_N // 2), g)
    total = 0.0
    for xi, p_i in ((xa, p_uniform), (xb, p_light)):
        w = balance_heuristic(p_i(xi), p_uniform(xi) + p_light(xi) - p_i(xi))
        total = total + (w * f_light(xi) / p_i(xi)).sum(-1) / (MIS_N // 2)
    return total


g = torch.Generator().manual_seed(7)
xa, xb = draw_uniform((MIS_REPS, MIS_N), g), draw_light((MIS_REPS, MIS_N), g)
measured = {
    "a: uniform (BSDF) alone": (f_light(xa) / p_uniform(xa)).mean(-1),
    "b: Cauchy (light) alone": (f_light(xb) / p_light(xb)).mean(-1),
    "MIS, balance heuristic": mis_estimates(g),
}
exact = {
    "a: uniform (BSDF) alone": exact_per_sample_variance(p_uniform),
    "b: Cauchy (light) alone": exact_per_sample_variance(p_light),
    "MIS, balance heuristic": (exact_mis_variance(), math.nan, math.nan),
}
print(f"I = {I_MIS:.6f}; N = {MIS_N} samples per estimate, {MIS_REPS} estimates")
print(
    f"{'estimator':26s} {'∫f²/p near light':>17s} {'elsewhere':>10s} {'exact N·Var':>12s}"
    f" {'measured N·Var':>15s} {'mean − I':>10s} {'± MCSE':>8s}"
)
for name, estimates in measured.items():
    sigma2, near_part, far_part = exact[name]
    near_text, far_text = (f"{v:.2f}" if not math.isnan(v) else "—" for v in (near_part, far_part))
    print(
        f"{name:26s} {near_text:>17s} {far_text:>10s} {sigma2:12.4f}"
        f" {MIS_N * estimates.var().item():15.4f} {estimates.mean().item() - I_MIS:10.5f}"
        f" {estimates.std().item() / math.sqrt(MIS_REPS):8.5f}"
    )

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
xs = torch.linspace(0, 1, 4001, dtype=DTYPE)
axes[0].semilogy(xs, f_light(xs), "k", lw=2, label="f: sky + light")
axes[0].semilogy(xs, p_uniform(xs), label="p_a: uniform (BSDF sampling)")
axes[0].semilogy(xs, p_light(xs), label="p_b: Cauchy (light sampling)")
axes[0].set_xlabel("x")
axes[0].set_title("integrand and the two strategies")
axes[0].legend(fontsize=8)
axes[1].plot(xs, balance_heuristic(p_uniform(xs), p_light(xs)), label="w_a = p_a / (p_a + p_b)")
axes[1].plot(xs, balance_heuristic(p_light(xs), p_uniform(xs)), label="w_b = p_b / (p_a + p_b)")
axes[1].set_xlabel("x")
axes[1].set_title("balance-heuristic weights")
axes[1].legend(fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# Each strategy alone has a large variance, from the region where its density is too small
# (the uniform one on the light, the Cauchy one on the sky); the balance heuristic hands each
# region to the strategy that samples it well, and the combination's variance is bounded
# because $f/(p_a + p_b)$ is. This is exactly what the renderer's `pt_mis` does at every diffuse
# vertex, with BSDF sampling and light sampling as the two strategies.
#
# ## 3. The renderer: path tracing against PSSMLT on `caustic`
#
# `genmcmc.render` writes a path tracer as a deterministic map $\Psi: u\in[0,1)^n \mapsto$
# (image position $u_{0:2}$, RGB contribution $f(u)$), and pixel $j$ is
# $I_j = WH\int 1\{u_{0:2}\in \text{pixel } j\}\,f(u)\,du$. Path tracing draws $u$ uniformly;
# `"pt"` is smallpt's estimator (BSDF sampling only), `"pt_mis"` adds next-event estimation
# with the balance heuristic of section 2. **PSSMLT** (Kelemen et al. 2002, [A simple and
# robust mutation strategy for the Metropolis light transport
# algorithm](https://doi.org/10.1111/1467-8659.00703)) runs Metropolis–Hastings on $u$ with
# target density $\propto$ luminance $I(u)$ of $f(u)$, and proposals that are a mixture of
# *large steps* (a fresh uniform $u$, probability 0.3) and *small steps* (Kelemen's exponential
# perturbation of every coordinate, sizes between $1/1024$ and $1/64$, on the torus). The image
# is $\hat b\,WH/M \sum f(u)/I(u)$ over the $M$ mutations (splatting both the current and the
# proposed state, weighted by the acceptance probability), with $\hat b = \int I(u)\,du$
# estimated by a bootstrap of uniform paths, which also picks the chains' starts in proportion
# to $I$; `render_pssmlt` combines the bootstrap and the large steps with the chains by the
# balance heuristic again (details in [docs/render.md](../docs/render.md)). It is the registry's
# `mh` sampler, run by `genmcmc.sample`, on the target `PrimarySampleTarget`.
#
# The `caustic` scene is smallpt's room lit by a small (radius-2) light: BSDF sampling rarely
# hits it, next-event estimation does, but the caustic of the glass ball on the floor is lit by
# floor → glass → glass → light paths that only BSDF sampling finds — the case for PSSMLT.
#
# **Reference.** PT+MIS with `REFERENCE_SPP` paths per pixel, with its per-pixel standard
# error $s_R$. As in `benchmarks/render.py`, an image $I$ is scored by
# $$\text{relMSE} = \operatorname{mean}_{\text{pixels, channels}}
#   \frac{(I - R)^2 - s_R^2}{R^2 + 0.01},$$
# where subtracting $s_R^2$ removes the reference's own variance (in expectation); what is left
# of it makes the score noisy where $s_R^2/(R^2 + 0.01)$, the reference's *noise floor*, is not
# small against the scores. The caustic is where PT+MIS is noisiest (it finds those paths by
# BSDF sampling alone), so the floor area in front of the glass ball — rows $[0.85H, 0.95H)$,
# columns $[0.62W, 0.85W)$, read off the scene — gets `BOX_SPP` more paths per pixel. This
# needs no new renderer: a pixel is an integral over $u$, so calling $\Psi$ on $u$ whose first
# two coordinates are stratified inside the chosen pixels renders just those; the two
# estimates are pooled per pixel (sums of $f$ and $f^2$).
#
# **Caustic mask.** The pixels of that floor area whose pooled reference luminance is above 4×
# the area's median luminance.

# %%
scene = caustic()
WIDTH, HEIGHT = (32, 24) if QUICK else (96, 72)
REFERENCE_SPP = 64 if QUICK else 384
BOX_SPP = 512 if QUICK else 4096
t0 = time.perf_counter()
reference, reference_stderr = render(
    scene, WIDTH, HEIGHT, REFERENCE_SPP, "pt_mis", seed=12345, return_stderr=True
)
reference_time = time.perf_counter() - t0

box = torch.zeros(HEIGHT, WIDTH, dtype=torch.bool)
box[int(0.85 * HEIGHT) : int(0.95 * HEIGHT), int(0.62 * WIDTH) : int(0.85 * WIDTH)] = True


def render_pixels(tracer, pixels, spp, generator, batch_paths=1 << 16):
    """Σ f and Σ f² per pixel ``[H·W, 3]`` from ``spp`` stratified paths in each of ``pixels``."""
    sums = torch.zeros(tracer.width * tracer.height, 3, dtype=DTYPE)
    squares = torch.zeros_like(sums)
    total = len(pixels) * spp
    for start in range(0, total, batch_paths):
        pix = pixels[torch.arange(start, min(start + batch_paths, total)) % len(pixels)]
        u = torch.rand(len(pix), tracer.dim, generator=generator, dtype=DTYPE)
        u[:, 0] = (pix % tracer.width + u[:, 0]) / tracer.width  # uniform inside the pixel
        u[:, 1] = (pix // tracer.width + u[:, 1]) / tracer.height
        _, rgb = tracer(u)
        sums.index_add_(0, pix, rgb)
        squares.index_add_(0, pix, rgb * rgb)
    shape = (tracer.height, tracer.width, 3)
    return sums.view(shape), squares.view(shape)


t0 = time.perf_counter()
box_sums, box_squares = render_pixels(
    PathTracer(scene, WIDTH, HEIGHT, "pt_mis", 16),
    box.flatten().nonzero().squeeze(1),
    BOX_SPP,
    torch.Generator().manual_seed(54321),
)
box_time = time.perf_counter() - t0
n1 = REFERENCE_SPP
n = n1 + BOX_SPP * box.to(DTYPE).unsqueeze(-1)  # paths per pixel after pooling
sums = n1 * reference + box_sums
squares = (n1 - 1) * n1 * reference_stderr**2 + n1 * reference**2 + box_squares
reference = sums / n
reference_stderr = ((squares - n * reference**2).clamp(min=0) / (n - 1) / n).sqrt()

lum = luminance(reference)  # [H, W]
caustic_mask = box & (lum > 4 * lum[box].median())
if not caustic_mask.any():  # only at the quick run's tiny size
    caustic_mask = box & (lum == lum[box].max())

relative_variance = reference_stderr**2 / (reference**2 + 0.01)
paths = WIDTH * HEIGHT * REFERENCE_SPP
print(
    f"reference: PT+MIS, {WIDTH}×{HEIGHT}, {REFERENCE_SPP} spp ({paths / 1e6:.2f} M paths) in "
    f"{reference_time:.1f} s ({paths / reference_time / 1e3:.0f} k paths/s); "
    f"+ {BOX_SPP} spp on the {int(box.sum())} pixels of the floor area "
    f"({int(box.sum()) * BOX_SPP / 1e6:.2f} M paths) in {box_time:.1f} s"
)
print(
    f"caustic mask: {int(caustic_mask.sum())} pixels; mean luminance there "
    f"{lum[caustic_mask].mean().item():.3f}, floor area median {lum[box].median().item():.3f}"
    f", whole image mean {lum.mean().item():.3f}"
)
print(
    f"reference noise floor (mean s_R²/(R² + 0.01), subtracted): whole image "
    f"{relative_variance.mean().item():.4f}, "
    f"caustic {relative_variance[caustic_mask].mean().item():.4f}"
)

# %% [markdown]
# **Equal time.** Each method gets the same wall-clock budget `BUDGET_S` (the renderer's
# `time_limit_s`; PSSMLT's bootstrap is inside the budget), with three seeds: `render(...,
# time_limit_s=...)` for PT and PT+MIS, `render_pssmlt(..., method="pt_mis",
# time_limit_s=...)` for PSSMLT over the NEE + MIS path tracer, with its defaults (4096 chains,
# a bootstrap of up to 524 288 uniform paths stopped at a quarter of the budget) — the
# configuration of `benchmarks/render.py`, except that PSSMLT's bootstrap, like the path
# tracers, runs in batches of $2^{14}$ paths (the time limit's granularity: a batch of the
# default $2^{16}$ can take seconds on a loaded machine). The methods are interleaved so that
# changes in the machine's load hit all of them.

# %%
BUDGET_S = 1.0 if QUICK else 10.0
SEEDS = (1,) if QUICK else (1, 2, 3)
METHODS = ("PT", "PT+MIS", "PSSMLT")
pssmlt_options = {"num_chains": 1024, "num_bootstrap": 1 << 14} if QUICK else {}  # full: defaults


def rel_mse(image, mask=None):
    err = ((image - reference) ** 2 - reference_stderr**2) / (reference**2 + 0.01)
    return (err if mask is None else err[mask]).mean().item()


def equal_time(method, seed):
    """(image, wall s, CPU s, paths or mutations per pixel, PSSMLTResult or None)."""
    t0, cpu0 = time.perf_counter(), time.process_time()
    if method == "PSSMLT":
        result = render_pssmlt(
            scene,
            WIDTH,
            HEIGHT,
            1 << 20,
            "pt_mis",
            seed=seed,
            time_limit_s=BUDGET_S,
            batch_paths=1 << 14,
            **pssmlt_options,
        )
        image, per_pixel = result.image, result.mutations_per_pixel
    else:
        done, result = [0], None
        image = render(
            scene,
            WIDTH,
            HEIGHT,
            1 << 20,
            {"PT": "pt", "PT+MIS": "pt_mis"}[method],
            seed=seed,
            batch_paths=1 << 14,
            time_limit_s=BUDGET_S,
            callback=lambda d, total: done.__setitem__(0, d),
        )
        per_pixel = done[0] / (WIDTH * HEIGHT)
    return image, time.perf_counter() - t0, time.process_time() - cpu0, per_pixel, result


runs = {}
for seed in SEEDS:
    for method in METHODS:
        runs[method, seed] = equal_time(method, seed)

print(f"equal time: {BUDGET_S:g} s per image, {WIDTH}×{HEIGHT}, seeds {SEEDS}")
print(
    f"{'method':8s} {'seed':>4s} {'wall s':>7s} {'CPU s':>6s} {'per pixel':>17s}"
    f" {'relMSE image':>13s}"
    f" {'relMSE caustic':>15s}"
)
scores = {}
for (method, seed), (image, wall, cpu, per_pixel, _) in runs.items():
    scores[method, seed] = (rel_mse(image), rel_mse(image, caustic_mask))
    unit = "mutations" if method == "PSSMLT" else "paths"
    print(
        f"{method:8s} {seed:4d} {wall:7.2f} {cpu:6.2f} {per_pixel:7.1f} {unit:>9s}"
        f" {scores[method, seed][0]:13.4f} {scores[method, seed][1]:15.4f}"
    )
mean_scores = {}
print(
    f"\n{'over seeds':10s} {'image: mean ± s.e.':>21s} {'median':>8s}"
    f" {'caustic: mean ± s.e.':>23s} {'median':>8s}"
)
for method in METHODS:
    row = []
    for k in (0, 1):
        values = torch.tensor([scores[method, seed][k] for seed in SEEDS], dtype=DTYPE)
        se = values.std().item() / math.sqrt(len(SEEDS)) if len(SEEDS) > 1 else math.nan
        mean_scores[method, k] = values.mean().item()
        row.append(f"{values.mean().item():11.4f} ± {se:<8.4f} {values.median().item():8.4f}")
    print(f"{method:10s} " + "  ".join(row))
for a, b in (("PT+MIS", "PT"), ("PSSMLT", "PT"), ("PSSMLT", "PT+MIS")):
    wins = [sum(scores[a, seed][k] < scores[b, seed][k] for seed in SEEDS) for k in (0, 1)]
    print(
        f"ratio of means {a + ' / ' + b:16s}: image {mean_scores[a, 0] / mean_scores[b, 0]:.3f}"
        f" ({a} lower in {wins[0]} of {len(SEEDS)} seeds), caustic "
        f"{mean_scores[a, 1] / mean_scores[b, 1]:.3f} (lower in {wins[1]} of {len(SEEDS)})"
    )
for k, region in ((0, "the whole image"), (1, "the caustic")):
    wins = sum(scores["PSSMLT", seed][k] < scores["PT+MIS", seed][k] for seed in SEEDS)
    medians = [
        torch.tensor([scores[m, seed][k] for seed in SEEDS]).median().item()
        for m in ("PSSMLT", "PT+MIS")
    ]
    verdict = {len(SEEDS): "beats PT+MIS in every seed", 0: "loses to PT+MIS in every seed"}
    print(
        f"measured, {BUDGET_S:g} s, over {region}: PSSMLT "
        + verdict.get(wins, f"has the lower relMSE in {wins} of {len(SEEDS)} seeds")
        + f" (ratio of means {mean_scores['PSSMLT', k] / mean_scores['PT+MIS', k]:.2f}, "
        f"of medians {medians[0] / medians[1]:.2f})"
    )
result = runs["PSSMLT", SEEDS[0]][4]
print(
    f"PSSMLT (seed {SEEDS[0]}): bootstrap {result.num_bootstrap} paths in "
    f"{result.bootstrap_time:.2f} s, {result.num_mutations} mutations, acceptance "
    f"{result.acceptance:.3f}, large-step acceptance {result.large_step_acceptance:.3f}, "
    f"b̂ / reference mean luminance {result.normalization.item() / lum.mean().item():.4f}"
)

# %%
rows, cols = box.nonzero()[:, 0], box.nonzero()[:, 1]
crop = (
    slice(rows.min().item() - 3, rows.max().item() + 2),
    slice(cols.min().item() - 2, cols.max().item() + 3),
)
panels = {
    f"reference, PT+MIS {REFERENCE_SPP} spp (+{BOX_SPP} in the floor area)\n"
    "red: caustic mask": reference
}
for method in METHODS:
    image, _, _, per_pixel, _ = runs[method, SEEDS[0]]
    unit = "mutations/px" if method == "PSSMLT" else "spp"
    panels[
        f"{method}, {BUDGET_S:g} s ({per_pixel:.0f} {unit})\nrelMSE "
        f"{scores[method, SEEDS[0]][0]:.3f}, caustic {scores[method, SEEDS[0]][1]:.3f}"
    ] = image
fig, axes = plt.subplots(2, 4, figsize=(15, 6.4), height_ratios=[3, 2])
for k, (title, image) in enumerate(panels.items()):
    shown = tonemap(image).numpy()
    axes[0, k].imshow(shown, interpolation="nearest")
    axes[0, k].set_title(title, fontsize=9)
    axes[1, k].imshow(shown[crop], interpolation="nearest")
    if k == 0:
        for ax, region in ((axes[0, 0], caustic_mask), (axes[1, 0], caustic_mask[crop])):
            ax.contour(region.numpy().astype(float), levels=[0.5], colors="red", linewidths=0.8)
for ax in axes.flat:
    ax.set_axis_off()
axes[1, 0].set_title("zoom: the glass ball and its caustic", fontsize=9)
fig.tight_layout()
fig.savefig(FIGURES / "nb03_equal_time.png", dpi=80, bbox_inches="tight")
plt.show()

# %% [markdown]
# ### What the chains do in primary sample space
#
# The same machinery by hand: `PrimarySampleTarget` ($\log I(u)$, no score — $\Psi$ is
# discontinuous, so gradient-based samplers do not apply), a small bootstrap to start the
# chains in proportion to luminance, and the registry's `mh` with Kelemen's mixture proposal,
# run by `genmcmc.sample`. Plotted: the image positions $u_{0:2}$ that a few chains visit.
# A small step moves a few pixels at most; an accepted large step jumps anywhere in the image
# (and in the rest of $u$ — another path altogether).

# %%
NUM_SHOWN = 8
NUM_STEPS = 100 if QUICK else 400
tracer = PathTracer(scene, WIDTH, HEIGHT, "pt_mis", 16)
target = PrimarySampleTarget(tracer)
generator = torch.Generator().manual_seed(0)
starts = bootstrap(target, 1 << 14, NUM_SHOWN, generator).starts
sampler = genmcmc.build("mh", proposal=pssmlt_proposal(tracer.dim))
chains = genmcmc.sample(target, sampler, starts, NUM_STEPS, seed=generator, progress=False)
positions = torch.cat([starts[None, :, :2], chains.samples[..., :2]])  # [steps + 1, C, 2]
step = (positions[1:] - positions[:-1]) * torch.tensor([WIDTH, HEIGHT])  # in pixels
jump = step.norm(dim=-1)
accepted = chains.info["accepted"]
large = chains.info["proposal_component"] == 0  # component 0 of the mixture: the large step

print(f"{NUM_SHOWN} chains × {NUM_STEPS} mh steps on {WIDTH}×{HEIGHT}")
print(
    f"{'chain':>5s} {'start luminance':>16s} {'accept small':>13s} {'accept large':>13s}"
    f" {'median small move (px)':>23s} {'median large jump (px)':>23s}"
)
start_luminance = luminance(tracer(starts)[1])
for c in range(NUM_SHOWN):
    small_ok, large_ok = accepted[:, c] & ~large[:, c], accepted[:, c] & large[:, c]
    rate_small = small_ok.sum() / (~large[:, c]).sum()
    rate_large = large_ok.sum() / large[:, c].sum().clamp(min=1)
    med_small = jump[small_ok, c].median().item() if small_ok.any() else math.nan
    med_large = jump[large_ok, c].median().item() if large_ok.any() else math.nan
    print(
        f"{c:5d} {start_luminance[c].item():16.3g} {rate_small.item():13.3f}"
        f" {rate_large.item():13.3f} {med_small:23.3f} {med_large:23.1f}"
    )
print(
    f"all chains: acceptance {accepted.double().mean().item():.3f}; accepted small steps "
    f"move a median {jump[accepted & ~large].median().item():.3f} px, accepted large steps "
    f"jump a median {jump[accepted & large].median().item():.1f} px"
)

# %%
fig, axes = plt.subplots(1, 2, figsize=(13, 4.4), width_ratios=[4, 3])
axes[0].imshow(tonemap(reference).numpy(), alpha=0.6, interpolation="nearest")
breaks = (accepted & large) | (jump > min(WIDTH, HEIGHT) / 2)  # large jumps, torus wraps
for c in range(NUM_SHOWN):
    p = positions[:, c] * torch.tensor([WIDTH, HEIGHT]) - 0.5
    path = []  # the chain's points, with a NaN (a gap in the line) after every jump
    for t in range(NUM_STEPS):
        path += [p[t]] + ([torch.full((2,), math.nan, dtype=p.dtype)] if breaks[t, c] else [])
    path = torch.stack(path + [p[-1]])
    axes[0].plot(path[:, 0], path[:, 1], ".-", lw=0.7, ms=2.5, color=f"C{c}")
    axes[0].plot(p[0, 0], p[0, 1], "o", mfc="none", mec=f"C{c}", ms=9, mew=1.5)
axes[0].set_axis_off()
axes[0].set_title(
    f"image positions u[:2] of {NUM_SHOWN} chains, {NUM_STEPS} steps (circles: "
    "starts; lines: small steps, large jumps not drawn)",
    fontsize=9,
)
bins = torch.logspace(-4, math.log10(max(WIDTH, HEIGHT)), 50)
for kind, sel in (("small steps", accepted & ~large), ("large steps", accepted & large)):
    moves = jump[sel].clamp(min=1e-4)
    axes[1].hist(
        moves.numpy(), bins=bins.numpy(), alpha=0.7, label=f"accepted {kind} ({int(sel.sum())})"
    )
axes[1].set_xscale("log")
axes[1].set_xlabel("distance moved in the image (pixels)")
axes[1].set_ylabel("accepted moves")
axes[1].set_title("small steps wander, large steps jump", fontsize=9)
axes[1].legend(fontsize=8)
fig.tight_layout()
fig.savefig(FIGURES / "nb03_pssmlt_chains.png", dpi=80, bbox_inches="tight")
plt.show()
print(f"total notebook time {time.perf_counter() - NOTEBOOK_START:.0f} s")

# %% [markdown]
# **Reading the numbers.** Next-event estimation with MIS removes most of plain path
# tracing's error on this scene (the small light is found by light sampling rather than by
# chance), and PSSMLT over the same NEE + MIS path tracer beats plain PT as well. Against
# PT+MIS, the `measured` lines above give this run's verdict, seed by seed. Over the whole
# image **PSSMLT is expected to lose to PT+MIS at equal time** — `benchmarks/render.py` finds
# it 1.5–1.8× worse at every budget from 4 to 64 s
# ([docs/render.md](../docs/render.md#benchmark-equal-time-on-caustic)); this is a known open
# issue of this project. Most of `caustic` is direct and diffusely reflected light, which NEE
# handles well, while PSSMLT makes fewer mutations per second than PT+MIS traces paths (the
# "per pixel" column) and, by design, spends few of them on dim pixels, which weigh heavily in a
# relative error. Over the caustic, where PSSMLT should help, the score of a few pixels is
# heavy-tailed for both methods: one firefly there (for PT+MIS, a floor → glass → glass →
# light path found by BSDF sampling; for PSSMLT, chains stuck on one such path) can raise a
# seed's score tenfold or more, so the mean over seeds follows single outliers. Read the
# medians and the per-seed counts: only a unanimous count over the seeds separates the two
# methods there. The budgets are wall-clock: on a shared machine the CPU-time column shows how
# much work each run actually got.
#
# The chains in primary sample space show the mechanism PSSMLT relies on: a chain that has
# found a lit path explores its neighbourhood with small steps (moves of under a pixel to a
# few pixels), and accepted large steps move it to another part of the image; chains started
# on the brightest paths — the light itself, luminance 243 — hardly ever accept a large step,
# since almost any other path is far darker.
#
# ## References
#
# - E. Veach, L. Guibas, "Optimally combining sampling techniques for Monte Carlo rendering",
#   SIGGRAPH 1995, https://doi.org/10.1145/218380.218498
# - E. Veach, *Robust Monte Carlo Methods for Light Transport Simulation*, PhD thesis,
#   Stanford (1997), ch. 9 (MIS) and 11 (MLT), https://graphics.stanford.edu/papers/veach_thesis/
# - C. Kelemen, L. Szirmay-Kalos, G. Antal, F. Csonka, "A simple and robust mutation strategy
#   for the Metropolis light transport algorithm", Computer Graphics Forum 21(3), 2002,
#   https://doi.org/10.1111/1467-8659.00703
# - K. Beason, smallpt, https://www.kevinbeason.com/smallpt/
# - M. Pharr, W. Jakob, G. Humphreys, *Physically Based Rendering*, 4th ed.,
#   https://pbr-book.org/4ed/
