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
# # Stochastic differential equations: Brownian motion, Euler–Maruyama, Langevin
#
# The course's part on SDEs, in four measured steps:
#
# 1. **Brownian motion** as the limit of a $\pm\sqrt{\Delta t}$ random walk (Donsker's
#    theorem): $\mathrm{Var}[W_t] = t$, and the walk's law tends to $\mathcal N(0, t)$.
# 2. **Brownian motion in regions and on curves** (the course's figure): reflected in a square,
#    a disk and a ring; on a circle and on a lamp-shaped closed curve.
# 3. **Euler–Maruyama** on SDEs with known solutions: Ornstein–Uhlenbeck (exact mean and
#    variance) and geometric Brownian motion (strong order 1/2, weak order 1).
# 4. **Overdamped Langevin** $dx = \nabla \log p(x)\,dt + \sqrt 2\, dW$ converging to a 2-D
#    mixture from far away, and the step-size bias of its discretisation (ULA).
#
# Every claim below is a number the notebook prints. Run it with `make notebooks` (regenerates
# and executes every notebook), or as a plain script, `python notebooks/01_sde.py`;
# `GENMCMC_QUICK=1` gives a smoke run of a few seconds (the slow test tier uses it).

# %%
import math
import os
from pathlib import Path

import matplotlib.pyplot as plt
import torch

from genmcmc.metrics import BANDWIDTH_SCALES, median_distance, mmd
from genmcmc.sde import brownian_motion, euler_maruyama, overdamped_langevin
from genmcmc.targets import Gaussian, GaussianMixture

QUICK = os.environ.get("GENMCMC_QUICK") == "1"  # smoke run (slow test tier): tiny sizes
FIGURES = Path(os.environ.get("GENMCMC_FIGURES", "figures"))  # make notebooks: docs/img
FIGURES.mkdir(parents=True, exist_ok=True)
plt.rcParams["figure.dpi"] = 80  # inline figures too: keeps the executed notebook small


def variance_and_mcse(x):
    """Sample variance of ``x [N]`` and its Monte Carlo standard error
    √(Var[(x − x̄)²] / N)."""
    squares = (x - x.mean()).square()
    return squares.mean().item(), (squares.var() / len(x)).sqrt().item()


# %% [markdown]
# ## 1. Brownian motion as the limit of a random walk
#
# Take steps $\pm\sqrt{\Delta t}$ with probability ½ each: after $n = t/\Delta t$ steps
# $W^{\Delta t}_t = \sqrt{\Delta t}\,\sum_{k \le n} \varepsilon_k$ has mean 0 and variance
# $n\,\Delta t = t$ *exactly*, for every $\Delta t$. As $\Delta t \to 0$ the central limit
# theorem makes $W^{\Delta t}_t$ Gaussian, and Donsker's theorem makes the whole path converge
# in law to Brownian motion $W$: continuous, independent Gaussian increments
# $W_t - W_s \sim \mathcal N(0, t - s)$. `genmcmc.sde.brownian_motion` samples $W$ on a grid
# from those Gaussian increments, so it is exact at the grid times for any $\Delta t$.


# %%
def random_walk(num_paths, num_steps, dt, generator):
    """``[num_steps + 1, num_paths]``: W_0 = 0, then steps ±√dt."""
    signs = 2.0 * torch.randint(0, 2, (num_steps, num_paths), generator=generator) - 1.0
    return torch.cat([torch.zeros(1, num_paths), math.sqrt(dt) * signs.cumsum(0)])


gen = torch.Generator().manual_seed(0)
num_paths = 2000 if QUICK else 10000
dt = 1 / 1000
walk = random_walk(num_paths, 1000, dt, gen)
times, bm = brownian_motion(torch.zeros(num_paths, 1), num_steps=1000, dt=dt, generator=gen)
bm = bm[..., 0]

print(f"Var[W_t] over {num_paths} paths (Δt = {dt}); exact: t")
print(f"{'t':>5} | {'random walk':>16} | {'brownian_motion':>16}")
for t in (0.25, 0.5, 1.0):
    k = round(t / dt)
    (v_walk, e_walk), (v_bm, e_bm) = variance_and_mcse(walk[k]), variance_and_mcse(bm[k])
    print(f"{t:5.2f} | {v_walk:7.4f} ± {e_walk:6.4f} | {v_bm:7.4f} ± {e_bm:6.4f}")

# %% [markdown]
# How fast does the walk's law approach the Gaussian? $W^{\Delta t}_1 = (2K - n)/\sqrt n$ with
# $K \sim \mathrm{Binomial}(n, \tfrac12)$ lives on a lattice of spacing $2/\sqrt n$, so its
# Kolmogorov–Smirnov distance $\sup_x |F_n(x) - \Phi(x)|$ to $\mathcal N(0,1)$ is at least
# half the largest atom, $\approx 1/\sqrt{2\pi n}$ (the Berry–Esseen rate $n^{-1/2}$). We
# measure it from simulated walks, compute it exactly from the binomial law, and compare with
# the KS distance of as many exact Gaussian draws (`brownian_motion` to $t = 1$), the noise
# floor of the sampled value.


# %%
def ks_to_normal(x):
    """Kolmogorov–Smirnov distance between the empirical law of ``x [N]`` and N(0, 1)."""
    x = x.sort().values.double()
    cdf = torch.special.ndtr(x)
    rank = torch.arange(1, len(x) + 1, dtype=torch.float64) / len(x)
    return max((rank - cdf).max().item(), (cdf - (rank - 1 / len(x))).max().item())


def ks_walk_exact(n):
    """Exact KS distance between (2K − n)/√n, K ~ Binomial(n, ½), and N(0, 1)."""
    k = torch.arange(n + 1, dtype=torch.float64)
    log_pmf = math.lgamma(n + 1) - torch.lgamma(k + 1) - torch.lgamma(n - k + 1)
    cdf = (log_pmf - n * math.log(2)).exp().cumsum(0)
    phi = torch.special.ndtr((2 * k - n) / math.sqrt(n))
    below = torch.cat([torch.zeros(1, dtype=torch.float64), cdf[:-1]])
    return torch.maximum((cdf - phi).abs(), (below - phi).abs()).max().item()


num_draws = 2000 if QUICK else 20000
step_counts = (4, 16, 64, 256) if QUICK else (4, 16, 64, 256, 1024)
endpoints = {}
print(f"KS distance of W_1 to N(0, 1); sampled from {num_draws} walks")
print(f"{'n = 1/Δt':>9} | {'sampled':>8} | {'exact':>8} | {'exact·√n':>8} | {'Gaussian draws':>14}")
for n in step_counts:
    signs = 2.0 * torch.randint(0, 2, (num_draws, n), generator=gen, dtype=torch.int8) - 1.0
    endpoints[n] = signs.sum(1) / math.sqrt(n)
    gaussian = brownian_motion(torch.zeros(num_draws, 1), 1, 1.0, generator=gen, return_path=False)
    print(
        f"{n:9d} | {ks_to_normal(endpoints[n]):8.4f} | {ks_walk_exact(n):8.4f} | "
        f"{ks_walk_exact(n) * math.sqrt(n):8.4f} | {ks_to_normal(gaussian[:, 0]):14.4f}"
    )
print(f"1/√(2π) = {1 / math.sqrt(2 * math.pi):.4f}")

# %%
fig, axes = plt.subplots(1, 4, figsize=(14, 3.3))
coarse = random_walk(4, 64, 1 / 64, torch.Generator().manual_seed(1))
axes[0].step(torch.linspace(0, 1, 65), coarse, where="post", lw=1)
axes[0].set(title="random walk, steps ±√Δt (Δt = 1/64)", xlabel="t", ylabel="W_t")
axes[1].plot(times, bm[:, :4], lw=0.8)
axes[1].set(title="brownian_motion (Δt = 1/1000)", xlabel="t")
for ax in axes[:2]:
    ax.fill_between(times, -2 * times.sqrt(), 2 * times.sqrt(), color="0.9", zorder=0)
axes[2].plot(times, walk.var(1), label="random walk")
axes[2].plot(times, bm.var(1), "--", label="brownian_motion")
axes[2].plot(times, times, "k:", label="t")
axes[2].set(title=f"Var[W_t] over {num_paths} paths", xlabel="t")
axes[2].legend()
grid = torch.linspace(-3.5, 3.5, 200)
axes[3].plot(grid, torch.exp(-grid.square() / 2) / math.sqrt(2 * math.pi), "k", label="N(0, 1)")
for n in (4, 16, 256):
    atoms, counts = endpoints[n].unique(return_counts=True)
    density = counts / num_draws / (2 / math.sqrt(n))  # probability per unit length
    axes[3].plot(atoms, density, "o-", ms=3, lw=0.8, label=f"walk, n = {n}")
axes[3].set(title="law of W_1: lattice density vs N(0, 1)", xlabel="x", xlim=(-3.5, 3.5))
axes[3].legend(fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 2. Brownian motion in regions and on curves
#
# **Reflection at a boundary.** Reflected Brownian motion in a domain $D$ moves as $W$ inside
# and is pushed back along the inward normal when it touches $\partial D$ (Skorokhod's
# problem). Its generator is $\tfrac12\Delta$ with the Neumann condition
# $\partial_n f = 0$, so its stationary law is **uniform on $D$**.
#
# * On an interval $[a, b]$ reflection is exact by *folding*: with $L = b - a$,
#   $\mathrm{fold}(x) = a + L - \lvert ((x - a) \bmod 2L) - L \rvert$ maps $\mathbb R$ onto
#   $[a, b]$ by mirror images, and $\mathrm{fold}(W_t)$ *is* reflected BM. In the square
#   $[-1, 1]^2$ both coordinates are folded: an exact sampler at every grid time.
# * In a disk or a ring $r_{\rm in} \le |x| \le r_{\rm out}$ we take a Gaussian step and
#   reflect the point through the nearest boundary point, i.e. fold its radius:
#   $x \leftarrow x\,\mathrm{fold}(|x|)/|x|$ (for the disk $r_{\rm in} = 0$). This is the
#   Euler scheme of reflected BM, accurate as $\Delta t \to 0$; we check its stationary law.
#
# **On a curve.** Brownian motion on a closed curve $\gamma$ of length $L$ is Brownian motion
# of its arc-length parameter, $x_t = \gamma(s_0 + W_t \bmod L)$: the curve with its own
# metric is a circle of circumference $L$, whose Laplace–Beltrami operator is
# $d^2/ds^2$. Two constructions:
#
# * the **circle** of radius $r$: a *retracted* walk — step in the plane, project back,
#   $x \leftarrow r\,(x + \sqrt{\Delta t}\,\xi)/|x + \sqrt{\Delta t}\,\xi|$. Only the tangential
#   part of the step survives, so the unwrapped angle $\theta_t$ is a BM of variance
#   $t / r^2$ as $\Delta t \to 0$ — the quantity we check;
# * the **lamp**: a closed polygon (shade, stem and base) whose corners are rounded by
#   Chaikin corner cutting (after adding points close to each corner, so that the rounding
#   stays local), parametrised by arc length (cumulative segment lengths, linear
#   interpolation), and driven by `brownian_motion` in $s$.
#
# All five start from the same point $x_0 = (0, 0.75)$, which lies in the three regions and on
# both curves (the middle of the lamp's top edge, which corner cutting leaves straight).


# %%
def fold(x, lo, hi):
    """Reflect ``x`` into ``[lo, hi]`` by repeated mirror images (exact reflected BM)."""
    width = hi - lo
    return lo + width - (torch.remainder(x - lo, 2 * width) - width).abs()


def reflect_ring(x, r_in, r_out):
    """Fold the radius of the points ``x [C, 2]`` into ``[r_in, r_out]`` (r_in = 0: a disk)."""
    r = x.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return x * fold(r, r_in, r_out) / r


def reflected_walk(x0, num_steps, dt, reflect, generator, keep=3):
    """Gaussian steps, each reflected back into the region; the paths of the first ``keep``
    walkers ``[S + 1, keep, 2]`` and every walker's final state ``[C, 2]``."""
    x, kept = x0, [x0[:keep]]
    for _ in range(num_steps):
        x = reflect(x + math.sqrt(dt) * torch.randn(x.shape, generator=generator))
        kept.append(x[:keep])
    return torch.stack(kept), x


def retracted_walk_circle(x0, num_steps, dt, radius, generator, keep=3):
    """Steps in the plane projected back onto the circle |x| = radius; the paths of the
    first ``keep`` walkers ``[S + 1, keep, 2]`` and every walker's unwrapped angle
    ``[S + 1, C]``."""
    x, path = x0, [x0[:keep]]
    angle = [torch.atan2(x0[:, 1], x0[:, 0])]
    for _ in range(num_steps):
        y = x + math.sqrt(dt) * torch.randn(x.shape, generator=generator)
        y = radius * y / y.norm(dim=-1, keepdim=True)
        cross, dot = x[:, 0] * y[:, 1] - x[:, 1] * y[:, 0], (x * y).sum(-1)
        angle.append(angle[-1] + torch.atan2(cross, dot))
        x = y
        path.append(x[:keep])
    return torch.stack(path), torch.stack(angle)


def chaikin(vertices, iterations):
    """Round the corners of the closed polygon ``vertices [V, 2]`` (Chaikin 1974)."""
    for _ in range(iterations):
        following = vertices.roll(-1, 0)
        cut = torch.stack([0.75 * vertices + 0.25 * following, 0.25 * vertices + 0.75 * following])
        vertices = cut.transpose(0, 1).reshape(-1, 2)
    return vertices


def rounded_polygon(corners, cut=0.06, iterations=3):
    """The closed polygon ``corners [V, 2]`` with each corner rounded within ``cut`` of it:
    points added ``cut`` along both edges, then Chaikin corner cutting."""
    following = corners.roll(-1, 0)
    unit = (following - corners) / (following - corners).norm(dim=1, keepdim=True)
    dense = torch.stack([corners, corners + cut * unit, following - cut * unit], 1)
    return chaikin(dense.reshape(-1, 2), iterations)


class ClosedCurve:
    """Arc-length parametrisation ``s -> γ(s)`` of a closed polyline (``s`` taken mod L)."""

    def __init__(self, vertices):
        self.vertices = vertices
        self.edges = vertices.roll(-1, 0) - vertices
        self.edge_lengths = self.edges.norm(dim=1)
        self.knots = torch.cat([torch.zeros(1), self.edge_lengths.cumsum(0)])  # s at vertices
        self.length = self.knots[-1].item()

    def _edge(self, s):
        s = torch.remainder(s, self.length)
        edge = (torch.searchsorted(self.knots, s, right=True) - 1).clamp(0, len(self.edges) - 1)
        return edge, (s - self.knots[edge]) / self.edge_lengths[edge]

    def __call__(self, s):
        edge, frac = self._edge(s)
        return self.vertices[edge] + frac[..., None] * self.edges[edge]

    def normal(self, s):
        """Outward unit normal (the polygon is counter-clockwise)."""
        tangent = self.edges[self._edge(s)[0]] / self.edge_lengths[self._edge(s)[0], None]
        return torch.stack([tangent[..., 1], -tangent[..., 0]], -1)

    def arc_length_of(self, point):
        """``s`` of the point of the curve nearest to ``point [2]``."""
        frac = ((point - self.vertices) * self.edges).sum(1) / self.edge_lengths.square()
        frac = frac.clamp(0, 1)
        distance = (self.vertices + frac[:, None] * self.edges - point).norm(dim=1)
        edge = distance.argmin()
        return (self.knots[edge] + frac[edge] * self.edge_lengths[edge]).item()


# a table lamp, counter-clockwise from the bottom-left corner of the base
# fmt: off
lamp_corners = torch.tensor([
    [-0.6, -0.95], [0.6, -0.95], [0.6, -0.75], [0.08, -0.75],  # base (right half)
    [0.08, -0.2], [0.85, -0.2], [0.35, 0.75],  # stem, shade (right)
    [-0.35, 0.75], [-0.85, -0.2], [-0.08, -0.2], [-0.08, -0.75], [-0.6, -0.75],  # the left
])
# fmt: on
lamp = ClosedCurve(rounded_polygon(lamp_corners))
start = torch.tensor([0.0, 0.75])
s0 = lamp.arc_length_of(start)
print(
    f"lamp: length L = {lamp.length:.3f}, x0 at s0 = {s0:.3f}, "
    f"|γ(s0) − x0| = {(lamp(torch.tensor(s0)) - start).norm():.1e}"
)

# %% [markdown]
# Each panel shows three paths from $x_0$ up to $t = 1$ (regions), $t = 2$ (circle) or $t = 4$
# (lamp, of perimeter 8). On the curves the three paths are drawn slightly offset along the
# normal so that one can tell them apart; a square marks where each ends. The sixth panel is
# the quantitative check: the walkers' positions at a late time against the uniform law.

# %%
gen = torch.Generator().manual_seed(2)
num_walkers = 500 if QUICK else 10000
dt = 1e-3
T_late = 1.0 if QUICK else 2.0  # the radial law of the disk and the ring has relaxed by then
T_square = 5.0  # the square's slowest mode decays as exp(−π² t / 8)
T_circle = (0.5, 1.0) if QUICK else (0.5, 1.0, 2.0)
x0 = start.expand(num_walkers, 2).clone()
r_ring = (0.5, 1.0)
radius = 0.75

# square: fold of brownian_motion, for the pictures and (final state only) for the check
T_picture = 1.0  # the paths drawn in the regions
square_paths = fold(brownian_motion(x0[:3], round(T_picture / dt), dt, generator=gen)[1], -1.0, 1.0)
square_late = fold(
    brownian_motion(x0, round(T_square / dt), dt, generator=gen, return_path=False), -1.0, 1.0
)
disk_paths, disk_late = reflected_walk(
    x0, round(T_late / dt), dt, lambda x: reflect_ring(x, 0.0, 1.0), gen
)
ring_paths, ring_late = reflected_walk(
    x0, round(T_late / dt), dt, lambda x: reflect_ring(x, *r_ring), gen
)
circle_paths, circle_angle = retracted_walk_circle(x0, round(max(T_circle) / dt), dt, radius, gen)
lamp_s = s0 + brownian_motion(torch.zeros(3, 1), round(4.0 / dt), dt, generator=gen)[1][..., 0]

# %% [markdown]
# The check. For the square: the total-variation distance between an $8 \times 8$ histogram
# of the walkers and the uniform law; for the disk and the ring: the KS distance of the radius
# to its uniform-area law $P(|x| \le \rho) = (\rho^2 - r_{\rm in}^2)/(r_{\rm out}^2 -
# r_{\rm in}^2)$. Each next to the same statistic for as many exact uniform draws (the noise
# floor). For the circle: $\mathrm{Var}[\theta_t] \cdot r^2 / t$, which should be 1.


# %%
def histogram_tv(points, bins=8):
    """Total variation between the 2-D histogram of ``points`` in [-1, 1]² and uniform."""
    cell = ((points + 1) / 2 * bins).long().clamp(0, bins - 1)
    counts = torch.bincount(cell[:, 0] * bins + cell[:, 1], minlength=bins * bins)
    return 0.5 * (counts / len(points) - 1 / bins**2).abs().sum().item()


def ks_radius(points, r_in, r_out):
    """KS distance between the radii of ``points`` and the uniform-area law of the ring."""
    r = points.norm(dim=-1).sort().values.double()
    cdf = ((r.square() - r_in**2) / (r_out**2 - r_in**2)).clamp(0, 1)
    rank = torch.arange(1, len(r) + 1, dtype=torch.float64) / len(r)
    return max((rank - cdf).max().item(), (cdf - (rank - 1 / len(r))).max().item())


def uniform_ring(num, r_in, r_out, generator):
    r = (r_in**2 + torch.rand(num, generator=generator) * (r_out**2 - r_in**2)).sqrt()
    phi = 2 * math.pi * torch.rand(num, generator=generator)
    return torch.stack([r * phi.cos(), r * phi.sin()], -1)


def mean_and_sd(values):
    values = torch.tensor(values)
    return f"{values.mean():.4f} ± {values.std():.4f}"


reference = torch.Generator().manual_seed(3)
num_sets = 20  # sets of exact uniform draws: the statistic's spread under the uniform law
print(
    f"{num_walkers} walkers from x0 = (0, 0.75), Δt = {dt}; uniform draws: mean ± sd of "
    f"{num_sets} sets of {num_walkers}"
)
print(f"{'region':>8} | {'t':>4} | {'statistic':>20} | {'walkers':>7} | {'uniform draws':>15}")
iid = [
    histogram_tv(2 * torch.rand(num_walkers, 2, generator=reference) - 1) for _ in range(num_sets)
]
print(
    f"{'square':>8} | {T_square:4.1f} | {'TV, 8×8 histogram':>20} | "
    f"{histogram_tv(square_late):7.4f} | {mean_and_sd(iid):>15}"
)
for name, late, (r_in, r_out) in (("disk", disk_late, (0.0, 1.0)), ("ring", ring_late, r_ring)):
    iid = [
        ks_radius(uniform_ring(num_walkers, r_in, r_out, reference), r_in, r_out)
        for _ in range(num_sets)
    ]
    print(
        f"{name:>8} | {T_late:4.1f} | {'KS of the radius':>20} | "
        f"{ks_radius(late, r_in, r_out):7.4f} | {mean_and_sd(iid):>15}"
    )
print(f"\ncircle (r = {radius}), retracted walk: Var[θ_t] · r² / t (exact BM on the circle: 1)")
for t in T_circle:
    variance, error = variance_and_mcse(circle_angle[round(t / dt)])
    print(f"  t = {t:3.1f}: {variance * radius**2 / t:.4f} ± {error * radius**2 / t:.4f}")


# %%
def draw_on_curve(ax, points, normals, colors, offset=0.025):
    """Paths ``[S + 1, 3, 2]`` on a curve, each shifted along the normal by its own offset."""
    for k, color in enumerate(colors):
        shifted = points[:, k] + (k - 1) * offset * normals[:, k]
        ax.plot(shifted[:, 0], shifted[:, 1], color=color, lw=1.2)
        ax.plot(*shifted[-1], "s", color=color, ms=5)


colors = ["tab:blue", "tab:orange", "tab:green"]
circle_grid = torch.linspace(0, 2 * math.pi, 400)
fig, axes = plt.subplots(2, 3, figsize=(10, 6.9))
axes = axes.ravel()
axes[0].add_patch(plt.Rectangle((-1, -1), 2, 2, fc="0.93", ec="k"))
axes[1].add_patch(plt.Circle((0, 0), 1.0, fc="0.93", ec="k"))
axes[2].add_patch(plt.Circle((0, 0), r_ring[1], fc="0.93", ec="k"))
axes[2].add_patch(plt.Circle((0, 0), r_ring[0], fc="w", ec="k"))
k_picture = round(T_picture / dt) + 1
region_paths = (square_paths, disk_paths[:k_picture], ring_paths[:k_picture])
for ax, paths in zip(axes[:3], region_paths, strict=True):
    for k, color in enumerate(colors):
        ax.plot(paths[:, k, 0], paths[:, k, 1], color=color, lw=0.6)
        ax.plot(*paths[-1, k], "s", color=color, ms=5, mec="k")
axes[3].plot(radius * circle_grid.cos(), radius * circle_grid.sin(), color="0.6", lw=3)
draw_on_curve(axes[3], circle_paths, circle_paths / radius, colors)
closed = torch.cat([lamp.vertices, lamp.vertices[:1]])
axes[4].plot(closed[:, 0], closed[:, 1], color="0.6", lw=3)
draw_on_curve(axes[4], lamp(lamp_s), lamp.normal(lamp_s), colors)
titles = (
    "square, reflected (fold)",
    "disk, reflected",
    "ring, reflected",
    "circle, retracted walk",
    "lamp, BM of arc length",
)
for ax, title in zip(axes[:5], titles, strict=True):
    ax.plot(*start, "ko", ms=6, zorder=5)
    ax.set(title=title, xlim=(-1.1, 1.1), ylim=(-1.1, 1.1), aspect="equal", xticks=[], yticks=[])
ax = axes[5]
ax.hist(
    square_late[:, 0],
    bins=20,
    range=(-1, 1),
    density=True,
    histtype="step",
    label=f"square: x at t = {T_square:g}",
)
ax.hist(
    disk_late.norm(dim=-1),
    bins=20,
    range=(0, 1),
    density=True,
    histtype="step",
    label=f"disk: |x| at t = {T_late:g}",
)
ax.hist(
    ring_late.norm(dim=-1),
    bins=20,
    range=r_ring,
    density=True,
    histtype="step",
    label=f"ring: |x| at t = {T_late:g}",
)
rho = torch.linspace(0, 1, 100)
ax.plot([-1, 1], [0.5, 0.5], "k:", lw=1, label="uniform law")
ax.plot(rho, 2 * rho, "k:", lw=1)
ring_rho = torch.linspace(*r_ring, 100)
ax.plot(ring_rho, 2 * ring_rho / (r_ring[1] ** 2 - r_ring[0] ** 2), "k:", lw=1)
ax.set(title=f"late-time law of {num_walkers} walkers", xlabel="x or |x|", ylabel="density")
ax.legend(fontsize=8, loc="upper left")
fig.tight_layout()
fig.savefig(FIGURES / "nb01_brownian_regions.png", dpi=80, bbox_inches="tight")
plt.show()

# %% [markdown]
# ## 3. Euler–Maruyama
#
# For $dx = \mu(x, t)\,dt + \sigma(x, t)\,dW$, Euler–Maruyama freezes the coefficients over a
# step: $x_{k+1} = x_k + \mu(x_k, t_k)\,h + \sigma(x_k, t_k)\,\sqrt h\,\xi_k$,
# $\xi_k \sim \mathcal N(0, I)$ (`genmcmc.sde.euler_maruyama`).
# See Higham, [*An algorithmic introduction to numerical simulation of SDEs*](
# https://doi.org/10.1137/S0036144500378302), SIAM Review 2001, whose experiments we follow.
#
# **Ornstein–Uhlenbeck**, $dx = -\theta x\,dt + \sigma\,dW$: the exact solution is Gaussian
# with $\mathbb E[x_t] = x_0 e^{-\theta t}$ and
# $\mathrm{Var}[x_t] = \frac{\sigma^2}{2\theta}(1 - e^{-2\theta t})$. Euler–Maruyama is the
# AR(1) chain $x_{k+1} = a x_k + \sigma\sqrt h\,\xi_k$, $a = 1 - \theta h$, so its own mean
# and variance are $x_0 a^k$ and $\sigma^2 h\,(1 - a^{2k})/(1 - a^2)$, stationary at
# $\sigma^2/(2\theta - \theta^2 h)$: a variance bias of order $h$.

# %%
theta, sigma, ou_x0, T = 2.0, 1.0, 3.0, 3.0
num_paths = 2000 if QUICK else 20000
gen = torch.Generator().manual_seed(4)
ou_x0s = torch.full((num_paths, 1), ou_x0, dtype=torch.float64)
ou_runs = {}
for h in (0.3, 0.1, 0.01):
    ou_runs[h] = euler_maruyama(
        ou_x0s,
        lambda x, t: -theta * x,
        lambda x, t: sigma,
        (0.0, T),
        num_steps=round(T / h),
        generator=gen,
    )


def ou_exact(t):
    return ou_x0 * math.exp(-theta * t), sigma**2 / (2 * theta) * (1 - math.exp(-2 * theta * t))


def ou_euler(t, h):
    a, k = 1 - theta * h, round(t / h)
    return ou_x0 * a**k, sigma**2 * h * (1 - a ** (2 * k)) / (1 - a**2)


print(f"OU (θ = {theta}, σ = {sigma}, x0 = {ou_x0}), {num_paths} paths")
print(
    f"{'t':>4} {'h':>5} | {'mean: EM':>17} {'EM law':>8} {'exact':>8} | "
    f"{'variance: EM':>17} {'EM law':>8} {'exact':>8}"
)
for t in (0.6, T):
    for h, (_, path) in ou_runs.items():
        x = path[round(t / h), :, 0]
        mean, mean_error = x.mean().item(), (x.std() / math.sqrt(num_paths)).item()
        variance, variance_error = variance_and_mcse(x)
        (euler_mean, euler_var), (exact_mean, exact_var) = ou_euler(t, h), ou_exact(t)
        print(
            f"{t:4.1f} {h:5.2f} | {mean:8.4f} ± {mean_error:6.4f} {euler_mean:8.4f} "
            f"{exact_mean:8.4f} | {variance:8.4f} ± {variance_error:6.4f} {euler_var:8.4f} "
            f"{exact_var:8.4f}"
        )

# %% [markdown]
# **Geometric Brownian motion**, $dX = \lambda X\,dt + \mu X\,dW$, has the exact solution
# $X_T = X_0 \exp\big((\lambda - \tfrac12\mu^2)T + \mu W_T\big)$ *along the same Brownian
# path*. The **strong error** $\mathbb E|X^h_T - X_T|$ compares paths and falls as
# $h^{1/2}$; the **weak error** $|\mathbb E[X^h_T] - \mathbb E[X_T]|$ compares laws and falls
# as $h$. For the same path we need $W_T$ of the noise Euler–Maruyama drew: `brownian_motion`
# *is* Euler–Maruyama with zero drift and unit diffusion, and all randomness comes from the
# generator, so the same seed, shape and grid give the same increments $\sqrt h\,\xi_k$, and
# $W_T$ is its final state (were the paths not the same, the "strong error" would not fall
# with $h$). We estimate the weak error as the mean of $X^h_T - X_T$ (unbiased,
# since $\mathbb E[X_T] = X_0 e^{\lambda T}$, and with a much smaller variance than
# $\bar X^h_T - X_0 e^{\lambda T}$), and compare it with the Euler law's exact mean
# $X_0 (1 + \lambda h)^{T/h}$. Higham's parameters: $\lambda = 2$, $\mu = 1$, $X_0 = 1$,
# $T = 1$.

# %%
lam, mu, gbm_x0, T = 2.0, 1.0, 1.0, 1.0
num_paths = 2000 if QUICK else 50000
gbm_x0s = torch.full((num_paths, 1), gbm_x0, dtype=torch.float64)
powers = range(3, 9) if QUICK else range(3, 11)
steps, strong, weak = [], [], []
print(f"GBM (λ = {lam}, μ = {mu}), {num_paths} paths")
print(f"{'h':>8} | {'strong E|X^h − X|':>19} | {'weak E[X^h − X]':>19} | {'EM law':>8}")
for p in powers:
    h, n = 2.0**-p, 2**p
    grid = h * torch.arange(n + 1, dtype=torch.float64)
    x_euler = euler_maruyama(
        gbm_x0s,
        lambda x, t: lam * x,
        lambda x, t: mu * x,
        grid,
        generator=torch.Generator().manual_seed(100 + p),
        return_path=False,
    )
    w_T = brownian_motion(
        torch.zeros_like(gbm_x0s),
        n,
        h,
        return_path=False,
        generator=torch.Generator().manual_seed(100 + p),
    )
    x_exact = gbm_x0s * torch.exp((lam - mu**2 / 2) * T + mu * w_T)
    difference = (x_euler - x_exact)[:, 0]
    mcse = [(d.std() / math.sqrt(num_paths)).item() for d in (difference.abs(), difference)]
    steps.append(h)
    strong.append(difference.abs().mean().item())
    weak.append(difference.mean().item())
    euler_law = gbm_x0 * ((1 + lam * h) ** n - math.exp(lam * T))
    print(
        f"{h:8.5f} | {strong[-1]:9.5f} ± {mcse[0]:7.5f} | {weak[-1]:9.5f} ± {mcse[1]:7.5f} | "
        f"{euler_law:8.5f}"
    )


def fitted_slope(h, error):
    """Least-squares slope of log(error) against log(h)."""
    design = torch.stack([torch.tensor(h).log(), torch.ones(len(h))], 1).double()
    target = torch.tensor(error).abs().log().double()[:, None]
    return torch.linalg.lstsq(design, target).solution[0].item()


slope_strong, slope_weak = fitted_slope(steps, strong), fitted_slope(steps, weak)
print(
    f"fitted log-log slopes: strong {slope_strong:.3f} (theory 0.5), "
    f"weak {slope_weak:.3f} (theory 1)"
)

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
times, path = ou_runs[0.01]
axes[0].plot(times, path[:, :5, 0], color="0.6", lw=0.5)
exact = [ou_exact(t) for t in times.tolist()]
exact_mean = torch.tensor([m for m, _ in exact])
exact_sd = torch.tensor([v for _, v in exact]).sqrt()
axes[0].plot(times, exact_mean, "k", label="exact mean ± 2 sd")
axes[0].plot(times, exact_mean + 2 * exact_sd, "k--", times, exact_mean - 2 * exact_sd, "k--")
for h, marker in ((0.3, "o"), (0.1, "^")):
    times_h, path_h = ou_runs[h]
    mean_h, sd_h = path_h[..., 0].mean(1), path_h[..., 0].std(1)
    (line,) = axes[0].plot(times_h, mean_h, marker, ms=4, label=f"EM h = {h}: mean ± 2 sd")
    axes[0].plot(
        times_h,
        mean_h + 2 * sd_h,
        marker,
        times_h,
        mean_h - 2 * sd_h,
        marker,
        ms=4,
        color=line.get_color(),
    )
axes[0].set(title=f"Ornstein–Uhlenbeck (θ = {theta}, σ = {sigma})", xlabel="t", ylabel="x_t")
axes[0].legend(fontsize=8)
h = torch.tensor(steps)
axes[1].loglog(h, strong, "o-", label=f"strong E|X^h − X| (slope {slope_strong:.2f})")
axes[1].loglog(h, [abs(w) for w in weak], "s-", label=f"weak |E[X^h − X]| (slope {slope_weak:.2f})")
axes[1].loglog(h, strong[-1] * (h / h[-1]).sqrt(), "k:", label="h^½, h")
axes[1].loglog(h, abs(weak[-1]) * h / h[-1], "k:")
axes[1].set(
    title=f"geometric BM (λ = {lam}, μ = {mu}): Euler–Maruyama error at T = 1",
    xlabel="step h",
    ylabel="error",
)
axes[1].legend(fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 4. Overdamped Langevin converging to a target
#
# The overdamped Langevin diffusion $dx = \nabla \log p(x)\,dt + \sqrt 2\,dW$ has $p$ as its
# stationary law (its Fokker–Planck equation $\partial_t \rho = \nabla\cdot(\rho\nabla\log
# (\rho / p))$ vanishes at $\rho = p$), and converges to it from any start for smooth,
# well-behaved $p$ (Roberts & Tweedie, [Bernoulli 1996](https://doi.org/10.2307/3318418)).
# Its Euler–Maruyama discretisation $x' = x + h\nabla\log p(x) + \sqrt{2h}\,\xi$ is the
# unadjusted Langevin algorithm; `genmcmc.sde.overdamped_langevin` runs the registry's `ula`.
#
# Target: a 2-D mixture of three Gaussians. The chains start in a tight cluster at $(6, -5)$,
# far from all modes. We follow the cloud of chains and measure, at each time, the error of
# its mean and covariance against the mixture's exact moments, the MMD² against exact draws
# (`genmcmc.metrics.mmd`, bandwidths fixed from the exact draws), and the fraction of chains
# in each mode against the weights — the slowest part, since reaching a far mode means
# crossing a low-density region.

# %%
mixture = GaussianMixture([0.3, 0.3, 0.4], [[-2.0, 0.0], [2.0, 0.0], [0.0, 2.5]], 0.7)
num_chains = 300 if QUICK else 3000
dt, T = 0.02, (4.0 if QUICK else 40.0)
gen = torch.Generator().manual_seed(5)
langevin_x0 = torch.tensor([6.0, -5.0]) + 0.2 * torch.randn(num_chains, 2, generator=gen)
times, path = overdamped_langevin(langevin_x0, mixture.score, round(T / dt), dt, generator=gen)
exact_draws = mixture.sample(num_chains, gen)
bandwidths = median_distance(exact_draws) * torch.tensor(BANDWIDTH_SCALES)

centred = path - path.mean(1, keepdim=True)
cov_t = torch.einsum("tci,tcj->tij", centred, centred) / (num_chains - 1)
mean_error = (path.mean(1) - mixture.mean).norm(dim=-1)
cov_error = (cov_t - mixture.cov).norm(dim=(-2, -1))  # Frobenius


def noise_floor(statistic, repeats=5):
    """Mean and sd of ``statistic(draws)`` over sets of ``num_chains`` exact draws."""
    values = torch.tensor([statistic(mixture.sample(num_chains, gen)) for _ in range(repeats)])
    return values.mean().item(), values.std().item()


floor_mean = noise_floor(lambda y: (y.mean(0) - mixture.mean).norm().item())
floor_cov = noise_floor(lambda y: (torch.cov(y.T) - mixture.cov).norm().item())
floor_mmd = noise_floor(lambda y: mmd(y, exact_draws, bandwidths).item())

report_times = (0.0, 0.3, 1.0, 4.0) if QUICK else (0.0, 0.3, 1.0, 3.0, 10.0, 20.0, 40.0)
weights = " ".join(f"{w:.3f}" for w in mixture.weights.tolist())
print(f"{num_chains} chains from (6, -5), dt = {dt}; exact mode weights {weights}")
print(f"{'t':>5} | {'|mean err|':>10} | {'|cov err|_F':>11} | {'MMD²':>8} | fraction in modes")
mmd_curve = []
for t in report_times:
    x = path[round(t / dt)]
    mmd_curve.append(mmd(x, exact_draws, bandwidths).item())
    fractions = torch.bincount(mixture.component(x), minlength=3) / num_chains
    print(
        f"{t:5.1f} | {mean_error[round(t / dt)]:10.4f} | {cov_error[round(t / dt)]:11.4f} | "
        f"{mmd_curve[-1]:8.5f} | {' '.join(f'{f:.3f}' for f in fractions.tolist())}"
    )
print(
    f"exact | {floor_mean[0]:10.4f} | {floor_cov[0]:11.4f} | {floor_mmd[0]:8.5f} | the noise "
    f"floor: mean over 5 sets of {num_chains} exact draws,"
)
print(f"   sd | {floor_mean[1]:10.4f} | {floor_cov[1]:11.4f} | {floor_mmd[1]:8.5f} | and its sd")

# %%
snapshots = (0.0, 0.3, 1.0, 4.0, T) if QUICK else (0.0, 1.0, 3.0, 10.0, T)
grid_1d = torch.linspace(-4.5, 7.0, 200)
gx, gy = torch.meshgrid(grid_1d, grid_1d, indexing="xy")
density = mixture.log_prob(torch.stack([gx.ravel(), gy.ravel()], 1)).exp().reshape(gx.shape)
fig = plt.figure(figsize=(14, 6.2))
panels = fig.add_gridspec(2, 5, height_ratios=(1, 0.8))
for i, t in enumerate(snapshots):
    ax = fig.add_subplot(panels[0, i])
    ax.contour(gx, gy, density, levels=6, colors="0.5", linewidths=0.8)
    x = path[round(t / dt), :1000]  # 1000 of the chains, to keep the figure light
    ax.scatter(x[:, 0], x[:, 1], s=2, color="tab:blue", lw=0)
    ax.set(title=f"t = {t:g}", aspect="equal", xlim=(-4.5, 7), ylim=(-6.5, 5))
ax = fig.add_subplot(panels[1, :])
ax.semilogy(times[1:], mean_error[1:], label="|mean error|")
ax.semilogy(times[1:], cov_error[1:], label="‖covariance error‖_F")
ax.semilogy(report_times[1:], [max(m, 1e-6) for m in mmd_curve[1:]], "o-", label="MMD²")
for floor, color in ((floor_mean, "C0"), (floor_cov, "C1"), (floor_mmd, "C2")):
    ax.axhline(max(floor[0], floor[1]), color=color, ls=":", lw=1)
ax.set(
    xscale="log",
    xlabel="t",
    title="distance to the target (dotted: its noise floor, the "
    f"same statistic of {num_chains} exact draws; for MMD² its sd)",
)
ax.legend()
fig.tight_layout()
fig.savefig(FIGURES / "nb01_langevin.png", dpi=80, bbox_inches="tight")
plt.show()

# %% [markdown]
# ### The step-size bias of ULA
#
# The discretised chain is not stationary at $p$. On $p = \mathcal N(0, s^2 I)$ the ULA step
# is the AR(1) map $x' = (1 - h/s^2)\,x + \sqrt{2h}\,\xi$, whose stationary variance solves
# $v = (1 - h/s^2)^2 v + 2h$: $v = s^2 / (1 - h/(2s^2))$, which grows without bound as
# $h \to 2s^2$ (and the chain diverges beyond). We run chains from $(8, 8)$ long enough to
# forget the start and measure the variance of their final states, pooled over both
# coordinates, against $s^2 = 1$ and against that formula.

# %%
gaussian = Gaussian(torch.zeros(2), 1.0)
num_chains = 1000 if QUICK else 10000
step_sizes = (0.05, 0.2, 0.5, 1.0, 1.5)
measured = []
print(f"ULA on N(0, I) from (8, 8), {num_chains} chains, t = 15 (at least 50 steps)")
print(
    f"{'h':>5} | {'measured v':>17} | {'s²/(1 − h/2s²)':>14} | {'(v − s²)/MCSE':>13} | "
    f"{'(v − formula)/MCSE':>18}"
)
for i, h in enumerate(step_sizes):
    gen = torch.Generator().manual_seed(6 + i)
    x = overdamped_langevin(
        torch.full((num_chains, 2), 8.0),
        gaussian.score,
        max(50, round(15 / h)),
        h,
        generator=gen,
        return_path=False,
    )
    variance, error = variance_and_mcse(x.ravel())
    measured.append((variance, error))
    print(
        f"{h:5.2f} | {variance:8.4f} ± {error:6.4f} | {1 / (1 - h / 2):14.4f} | "
        f"{(variance - 1) / error:13.1f} | {(variance - 1 / (1 - h / 2)) / error:18.1f}"
    )

# %%
fig, ax = plt.subplots(figsize=(5.5, 3.5))
h_grid = torch.linspace(0, 1.6, 100)
ax.plot(h_grid, 1 / (1 - h_grid / 2), "k", label="s² / (1 − h / 2s²)")
ax.axhline(1.0, color="0.5", ls=":", label="target variance s² = 1")
ax.errorbar(
    step_sizes,
    [v for v, _ in measured],
    [2 * e for _, e in measured],
    fmt="o",
    capsize=3,
    label="ULA, measured ± 2 MCSE",
)
ax.set(xlabel="step size h", ylabel="stationary variance", title="ULA's step-size bias")
ax.legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# **What the numbers show.** The walk's $\mathrm{Var}[W_t]$ matches $t$ within its MCSE, and
# its KS distance to the Gaussian falls as $n^{-1/2}$ with the predicted constant
# $1/\sqrt{2\pi}$. Reflected walkers forget their start and become uniform in the square, the
# disk and the ring (within the spread of the same statistic for as many uniform draws), and
# the retracted walk's angle spreads as $t/r^2$. Euler–Maruyama's OU moments agree with its
# own exactly computable law, whose variance is biased by $O(h)$, and its GBM errors have
# fitted slopes close to ½ (strong) and 1 (weak). Langevin chains started far away reach the
# mixture — the mode fractions settle last; at the final time the mean and covariance errors
# are at the noise floor of as many exact draws and the MMD² within a few of its sd — and
# ULA's stationary variance follows $s^2/(1 - h/2s^2)$: a too-large step is visibly wrong.
