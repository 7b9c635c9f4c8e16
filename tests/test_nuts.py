"""NUTS beyond the shared statistical suite (tests/test_sampler_statistics.py runs it on the
Gaussians, the mixture and the banana, with wrong-target controls and one-step invariance):

- a non-centred hierarchical model (eight schools) against moments computed by quadrature,
  with a negative control — a NUTS that always keeps the trajectory's last leaf — failing the
  same check;
- the tree depth grows as log2 of the condition number;
- divergences on the centred funnel are reported where they belong (the neck), and not on its
  non-centred version;
- Info and ``Chains`` bookkeeping (leapfrog counts, tree-depth histogram, max-depth hits,
  E-BFMI) and at most one host sync per doubling.

Chains start away from the target (``x0 ~ N(0, I)`` for targets that are not N(0, I)), and
tolerances are Monte Carlo standard errors (4 MCSE, as the shared suite). The first three
take 10–20 s each: slow tier (``make test-all``).
"""

from __future__ import annotations

import contextlib
import math

import pytest
import torch
from torch import Tensor

import genmcmc
from genmcmc import diagnostics
from genmcmc.samplers import build, nuts
from genmcmc.targets import Funnel, Gaussian

F64 = torch.float64
Z_TOL = 4.0


def generator(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# --- eight schools, non-centred ------------------------------------------------------------

SCHOOLS_Y = torch.tensor([28.0, 8.0, -3.0, 7.0, -1.0, 1.0, 18.0, 12.0], dtype=F64)
SCHOOLS_SIGMA = torch.tensor([15.0, 10.0, 16.0, 11.0, 9.0, 11.0, 10.0, 18.0], dtype=F64)
MU_SD, TAU_SCALE = 5.0, 5.0  # mu ~ N(0, 5²), tau ~ half-Cauchy(5)


class EightSchools:
    """Rubin's eight schools, non-centred: ``(mu, log tau, eta_1..8)`` with ``theta = mu +
    tau * eta``, ``eta ~ N(0, I)``, ``y_j ~ N(theta_j, sigma_j²)``; the density includes the
    Jacobian of ``log tau``."""

    event_shape = torch.Size([10])

    def log_prob(self, z: Tensor) -> Tensor:
        mu, log_tau, eta = z[:, 0], z[:, 1], z[:, 2:]
        tau = log_tau.exp()
        theta = mu[:, None] + tau[:, None] * eta
        y, sigma = SCHOOLS_Y.to(z), SCHOOLS_SIGMA.to(z)
        likelihood = -0.5 * (((y - theta) / sigma) ** 2).sum(1)
        prior = -0.5 * (mu / MU_SD) ** 2 - torch.log1p((tau / TAU_SCALE) ** 2) + log_tau
        return likelihood + prior - 0.5 * eta.square().sum(1)


def eight_schools_moments() -> dict[str, Tensor]:
    """Exact posterior means and variances of ``(mu, log tau, eta_1)`` by quadrature over
    ``log tau``: given tau, ``y_j ~ N(mu, sigma_j² + tau²)`` and ``mu ~ N(0, 5²)`` are
    Gaussian, so ``p(log tau | y)`` and ``E[mu | tau, y]``, ``E[eta | tau, y]`` are closed
    forms."""
    log_tau = torch.linspace(-12.0, 8.0, 40001, dtype=F64)
    tau = log_tau.exp()
    v = SCHOOLS_SIGMA**2 + tau[:, None] ** 2  # [G, 8]
    precision = 1 / MU_SD**2 + (1 / v).sum(1)
    mu_mean = (SCHOOLS_Y / v).sum(1) / precision
    mu_var = 1 / precision
    # log p(y | tau) up to a constant: the Gaussian integral over mu
    log_evidence = (
        -0.5 * torch.log(v).sum(1)
        - 0.5 * (SCHOOLS_Y**2 / v).sum(1)
        + 0.5 * mu_mean**2 * precision
        - 0.5 * torch.log(precision)
    )
    log_post = log_evidence - torch.log1p((tau / TAU_SCALE) ** 2) + log_tau
    weight = torch.softmax(log_post, 0)
    # Given mu, tau, y: theta_1 ~ N(r y_1 + (1 - r) mu, (1 - r) tau²), r = tau² / (tau² + s²),
    # so eta_1 = (theta_1 - mu) / tau = a + b mu + noise of variance 1 - r.
    r = tau**2 / (tau**2 + SCHOOLS_SIGMA[0] ** 2)
    a, b = r * SCHOOLS_Y[0] / tau, -r / tau
    eta_mean = a + b * mu_mean
    eta_second = eta_mean**2 + b**2 * mu_var + (1 - r)

    def moments(mean, second):
        m = (weight * mean).sum()
        return m, (weight * second).sum() - m**2

    mu = moments(mu_mean, mu_mean**2 + mu_var)
    lt = moments(log_tau, log_tau**2)
    eta = moments(eta_mean, eta_second)
    return {
        "mean": torch.stack([mu[0], lt[0], eta[0]]),
        "variance": torch.stack([mu[1], lt[1], eta[1]]),
    }


def moment_z(draws: Tensor, exact: dict[str, Tensor]) -> dict[str, Tensor]:
    """z of the means and of the variances (mean of ``(x - exact mean)²``), in MCSE."""
    z_mean = (draws.mean((0, 1)) - exact["mean"]) / diagnostics.mcse_mean(draws)
    squared = (draws - exact["mean"]) ** 2
    z_var = (squared.mean((0, 1)) - exact["variance"]) / diagnostics.mcse_mean(squared)
    return {"mean": z_mean, "variance": z_var}


def eight_schools(seed: int) -> genmcmc.Chains:
    """250 warm-up steps and 250 draws of 128 chains started from N(0, I)."""
    x0 = torch.randn(128, 10, generator=generator(seed), dtype=F64)
    return genmcmc.sample(
        EightSchools(), build("nuts"), x0, 250, num_warmup=250, seed=seed + 1, progress=False
    )


def eight_schools_z(chains: genmcmc.Chains) -> dict[str, Tensor]:
    """z of (mu, log tau, eta_1)'s means and variances against the quadrature."""
    return moment_z(chains.samples[..., :3], eight_schools_moments())


@contextlib.contextmanager
def last_leaf_nuts():
    """Negative control: NUTS that always moves to the newest leaf of every subtree and to
    every valid subtree — it returns the trajectory's last point, not a weighted draw."""
    keep_new = nuts._keep_new
    nuts._keep_new = lambda log_uniform, *_: torch.ones_like(log_uniform, dtype=torch.bool)
    try:
        yield
    finally:
        nuts._keep_new = keep_new


@pytest.mark.slow
def test_eight_schools_non_centred_moments():
    """Means and variances of mu, log tau and eta_1 within 4 MCSE of the quadrature values,
    with (almost) no divergence. Negative control: the last-leaf NUTS, continuing the same
    chains with the same adapted sampler, fails the same check."""
    chains = eight_schools(seed=1)
    worst = {k: float(v.abs().max()) for k, v in eight_schools_z(chains).items()}
    assert max(worst.values()) <= Z_TOL, worst
    assert float(chains.info["divergent"].double().mean()) < 0.005
    with last_leaf_nuts():
        wrong = genmcmc.sample(EightSchools(), None, chains, 250, progress=False)
    worst_wrong = {k: float(v.abs().max()) for k, v in eight_schools_z(wrong).items()}
    assert max(worst_wrong.values()) > Z_TOL, worst_wrong


# --- tree depth and divergences ------------------------------------------------------------


def mean_depth(condition: float, sampler=None) -> float:
    """Mean tree depth on N(0, diag) in 8-d with standard deviations log-spaced from 1 to
    sqrt(condition), identity metric and a fixed step 0.5 (set by the smallest scale)."""
    sd = torch.logspace(0, 0.5 * math.log10(condition), 8, dtype=F64)
    target = Gaussian(torch.zeros(8, dtype=F64), sd**2)
    sampler = sampler or build(
        "nuts", step_size=0.5, adapt_step_size=False, adapt_mass_matrix=False
    )
    x0 = target.sample(32, generator(4))
    chains = genmcmc.sample(target, sampler, x0, 20, seed=5, progress=False)
    return float(chains.info["tree_depth"].double().mean())


def depth_slope(sampler=None) -> tuple[float, Tensor]:
    """Least-squares slope of the mean depth against log2(condition), condition 1 … 4^6."""
    conditions = torch.tensor([4.0**k for k in range(0, 7, 2)], dtype=F64)
    depths = torch.tensor([mean_depth(float(c), sampler) for c in conditions], dtype=F64)
    x = torch.log2(conditions)
    slope = ((x - x.mean()) * (depths - depths.mean())).sum() / (x - x.mean()).square().sum()
    return float(slope), depths


@pytest.mark.slow
def test_tree_depth_grows_as_log2_of_the_condition_number():
    """The trajectory must reach across the largest scale with steps set by the smallest, so
    its length grows as a power of the condition number and its depth as a log2: linear in
    log2(condition). Measured: depths 3.0, 4.0, 5.2, 6.5 for conditions 1, 16, 256, 4096
    (slope ≈ 0.3, below the ½ of a trajectory that spanned the slowest half-orbit: the faster
    coordinates end some trees early). Checked: every sixteenfold condition deepens the trees
    by 0.7 … 2, and the slope is within 0.15 … 0.5. Negative control: a NUTS whose U-turn
    check never fires runs to max_tree_depth whatever the condition (slope 0)."""
    slope, depths = depth_slope()
    increments = depths.diff()
    assert bool(((increments > 0.7) & (increments < 2.0)).all()), depths.tolist()
    assert 0.15 <= slope <= 0.5, (slope, depths.tolist())
    never = build(
        "nuts", step_size=0.5, max_tree_depth=6, adapt_step_size=False, adapt_mass_matrix=False
    )
    turned = nuts._turned
    nuts._turned = lambda rho, a, b: torch.zeros(rho.shape[:-1], dtype=torch.bool)
    try:
        slope_never, depths_never = depth_slope(never)
    finally:
        nuts._turned = turned
    assert bool((depths_never == 6).all()) and slope_never == 0.0, depths_never.tolist()


def funnel_run(centred: bool):
    """Neal's funnel (dim 3, scale 3), centred, or its non-centred form (a standard normal):
    16 chains, 150 warm-up steps, 100 draws, max_tree_depth 7."""
    target = (
        Funnel(3, scale=3.0, dtype=F64)
        if centred
        else Gaussian(torch.zeros(3, dtype=F64), torch.ones(3, dtype=F64))
    )
    x0 = torch.randn(16, 3, generator=generator(6), dtype=F64)
    sampler = build("nuts", max_tree_depth=7)
    return genmcmc.sample(target, sampler, x0, 100, num_warmup=150, seed=7, progress=False)


@pytest.mark.slow
def test_divergences_are_reported_in_the_funnels_neck():
    """The centred funnel diverges where the log scale v is small; the summary counts it. The
    same sampler on the non-centred funnel (a standard normal) has no divergence."""
    chains = funnel_run(centred=True)
    divergent = chains.info["divergent"]
    assert int(divergent.sum()) >= 10
    assert chains.summary().footer["divergent"] == int(divergent.sum())
    v = chains.samples[..., 0]
    # a divergent transition is drawn from the part of the trajectory before it: in the neck
    assert float(v[divergent].mean()) < float(v.mean()) - 1.0
    assert int(funnel_run(centred=False).info["divergent"].sum()) == 0


# --- bookkeeping ---------------------------------------------------------------------------


def test_info_counts_and_summary():
    target = Gaussian(torch.zeros(3, dtype=F64), torch.tensor([1.0, 4.0, 9.0], dtype=F64))
    sampler = build(
        "nuts", step_size=0.4, max_tree_depth=3, adapt_step_size=False, adapt_mass_matrix=False
    )
    chains = genmcmc.sample(
        target, sampler, target.sample(32, generator(8)), 50, seed=9, progress=False
    )
    depth, steps = chains.info["tree_depth"], chains.info["num_leapfrog"]
    # a kept tree of depth j has 2^j - 1 steps; a discarded last subtree adds up to 2^j more
    assert bool(((steps >= 2**depth - 1) & (steps <= 2 ** (depth + 1) - 1)).all())
    assert bool((depth >= 1).all() & (depth <= 3).all())
    assert chains.num_grad_evals == pytest.approx(float(steps.double().sum(0).mean()))
    accept = chains.info["accept_prob"]
    assert bool(((accept >= 0) & (accept <= 1)).all())
    footer = chains.summary().footer
    histogram = footer["tree_depth"]
    assert sum(histogram.values()) == depth.numel()
    assert footer["max_tree_depth_hits"] == int((depth == 3).sum()) > 0
    torch.testing.assert_close(chains.e_bfmi(), diagnostics.e_bfmi(chains.info["energy"]))
    assert footer["e_bfmi_min"] == round(float(chains.e_bfmi().min()), 3) > 0.3
    per_chain = chains.summary().per_chain
    assert len(per_chain["e_bfmi"]) == len(per_chain["divergent"]) == 32
    assert per_chain["divergent"] == chains.info["divergent"].sum(0).tolist()
    assert "per chain e_bfmi: [" in str(chains.summary())


def test_at_most_one_host_sync_per_doubling(monkeypatch):
    """``Tensor.__bool__`` / ``item`` (copies to the host: syncs on CUDA) are called at most
    ``max_tree_depth`` times per transition in a sampling run without progress bar."""
    calls = [0]
    for name in ("__bool__", "item"):
        method = getattr(torch.Tensor, name)

        def counting(self, *args, _method=method, **kwargs):
            calls[0] += 1
            return _method(self, *args, **kwargs)

        monkeypatch.setattr(torch.Tensor, name, counting)
    target = Gaussian(torch.zeros(2, dtype=F64), torch.ones(2, dtype=F64))
    sampler = build("nuts", step_size=0.2, max_tree_depth=4)
    x0 = target.sample(8, generator(10))
    counts = []
    for steps in (1, 21):  # the difference is 20 transitions, without init's checks
        calls[0] = 0
        genmcmc.sample(target, sampler, x0, steps, seed=0, progress=False)
        counts.append(calls[0])
    per_transition = (counts[1] - counts[0]) / 20
    assert 1 <= per_transition <= sampler.max_tree_depth, per_transition
