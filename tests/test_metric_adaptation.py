"""Adaptation made for many chains: the dense metric, per-chain step sizes, ChEES's trajectory
length, Stan's step-size heuristic, and the warm-up's fallbacks.

Every statistical check is in Monte Carlo standard errors or binomial errors with fixed seeds,
and each has a negative control that fails it.
"""

from __future__ import annotations

import functools
import math

import pytest
import torch
from torch import Tensor

import genmcmc
from genmcmc import diagnostics
from genmcmc.samplers import build
from genmcmc.samplers.adaptation import (
    HEURISTIC_ACCEPT,
    regularized_covariance,
    slow_windows,
    step_size_heuristic,
)
from genmcmc.samplers.chees import ChEESAdaptation, halton, whiten
from genmcmc.samplers.metric import Metric
from genmcmc.targets import Gaussian, from_log_prob

F64 = torch.float64
Z_TOL = 4.0


def generator(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def rotated_gaussian(dim: int, condition: float, seed: int = 0) -> Gaussian:
    """N(0, Q diag(v) Qᵀ), v log-spaced 1 … condition, Q a random rotation."""
    q = torch.linalg.qr(torch.randn(dim, dim, generator=generator(seed), dtype=F64)).Q
    variances = torch.logspace(0, math.log10(condition), dim, dtype=F64)
    return Gaussian(torch.zeros(dim, dtype=F64), (q * variances) @ q.T)


# --- the metric's algebra ------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["identity", "diag", "diag_per_chain", "dense"])
def test_metric_operations_are_the_matrix_formulas(kind):
    """momentum ~ N(0, M), velocity Σp, kinetic ½pᵀΣp, Σ^½ξ, Lᵀv and vᵀΣ⁻¹v against explicit
    [D, D] matrices (Σ = M⁻¹)."""
    c, d = 5, 4
    a = torch.randn(d, d, generator=generator(1), dtype=F64)
    dense = a @ a.T + torch.eye(d, dtype=F64)
    diag = torch.linspace(0.5, 2.0, d, dtype=F64)
    per_chain = torch.rand(c, d, generator=generator(2), dtype=F64) + 0.5
    inverse = {"identity": None, "diag": diag, "diag_per_chain": per_chain, "dense": dense}[kind]
    metric = Metric(inverse, "dense" if kind == "dense" else "diag", torch.zeros(1, dtype=F64))
    if inverse is None:
        sigma = torch.eye(d, dtype=F64).expand(c, d, d)
    elif kind == "dense":
        sigma = dense.expand(c, d, d)
    else:
        sigma = torch.diag_embed(inverse.expand(c, d))
    v = torch.randn(c, d, generator=generator(3), dtype=F64)
    torch.testing.assert_close(metric.velocity(v), (sigma @ v[..., None])[..., 0])
    torch.testing.assert_close(metric.kinetic_energy(v), 0.5 * (v * metric.velocity(v)).sum(1))
    quadratic = (v[:, None] @ torch.linalg.solve(sigma, v[..., None]))[:, 0, 0]
    torch.testing.assert_close(metric.inverse_quadratic(v), quadratic)
    # L ξ has covariance Σ and p = L⁻ᵀ ξ covariance Σ⁻¹ = M: check on the exact maps
    xi = torch.randn(c, d, generator=generator(4), dtype=F64)
    noise = metric.scale_noise(xi)
    torch.testing.assert_close(metric.inverse_quadratic(noise), xi.square().sum(1))
    p = metric.momentum(xi)
    torch.testing.assert_close(2 * metric.kinetic_energy(p), xi.square().sum(1))
    # Lᵀ is the transpose of the noise map: (L ξ)·v = ξ·(Lᵀ v)
    torch.testing.assert_close((noise * v).sum(1), (xi * metric.scale_noise_transpose(v)).sum(1))


# --- the dense metric ----------------------------------------------------------------------


@pytest.mark.slow
def test_dense_metric_is_the_regularised_window_covariance():
    """Stan's dense_e: after 1000 warm-up steps on a rotated Gaussian (condition 50) the dense
    M⁻¹ is exactly the regularised covariance of the last slow window's pooled draws, and
    within 15% of the true covariance (relative Frobenius norm). Negative control: the diag
    metric of the same warm-up is not (its error is the off-diagonal mass)."""
    target = rotated_gaussian(6, 50.0)
    x0 = torch.randn(100, 6, generator=generator(5), dtype=F64)
    start, end = slow_windows(1000)[-1]
    window = []

    def collect(step, state, info):
        if start <= step < end:
            window.append(state.position.clone())

    def error(m: Tensor) -> float:
        m = m if m.ndim == 2 else torch.diag(m)
        return float(torch.linalg.norm(m - target.cov) / torch.linalg.norm(target.cov))

    chains = genmcmc.sample(
        target,
        build("hmc", metric="dense"),
        x0,
        10,
        num_warmup=1000,
        seed=6,
        progress=False,
        callback=collect,
    )
    inverse = chains.params["inverse_mass_matrix"]
    pooled = torch.cat(window)
    centred = pooled - pooled.mean(0)
    expected = regularized_covariance(centred.T @ centred / (len(pooled) - 1), len(pooled), True)
    torch.testing.assert_close(inverse, expected, rtol=1e-9, atol=1e-12)
    assert error(inverse) < 0.15, error(inverse)
    diagonal = genmcmc.sample(
        target, build("hmc"), x0, 10, num_warmup=1000, seed=6, progress=False
    ).params["inverse_mass_matrix"]
    assert error(diagonal) > 0.3, error(diagonal)


def min_ess_per_grad(target, name: str, metric: str, seed: int) -> float:
    """min bulk ESS / gradient evaluations of the draws (the adapted sampler's efficiency):
    64 chains started from N(0, I), 300 warm-up steps, 200 draws."""
    x0 = torch.randn(64, target.event_shape[0], generator=generator(seed), dtype=F64)
    chains = genmcmc.sample(
        target,
        build(name, metric=metric),
        x0,
        200,
        num_warmup=300,
        seed=seed + 1,
        progress=False,
    )
    ess = float(diagnostics.ess_bulk(chains.samples).min())
    steps = chains.info["num_leapfrog" if name == "nuts" else "num_integration_steps"]
    return ess / float(steps.sum())


@pytest.mark.parametrize("name", [pytest.param("nuts", marks=pytest.mark.slow), "chees"])
def test_dense_metric_makes_a_rotated_gaussian_as_easy_as_an_isotropic_one(name):
    """min ESS per gradient of the draws on a rotated 10-d Gaussian of condition 100 with
    metric="dense" is within 2x of the same sampler on N(0, I). Negative control: the diagonal
    metric on the rotated Gaussian is not."""
    dim = 10
    isotropic = Gaussian(torch.zeros(dim, dtype=F64), torch.ones(dim, dtype=F64))
    rotated = rotated_gaussian(dim, 100.0)
    reference = min_ess_per_grad(isotropic, name, "dense", seed=7)
    dense = min_ess_per_grad(rotated, name, "dense", seed=7)
    assert dense >= 0.5 * reference, (dense, reference)
    diagonal = min_ess_per_grad(rotated, name, "diag", seed=7)
    assert diagonal < 0.5 * reference, (diagonal, reference)


@pytest.mark.parametrize(
    "name", ["hmc", pytest.param("nuts", marks=pytest.mark.slow), "chees", "mala"]
)
def test_dense_metric_moments(name):
    """Means and variances of the rotated Gaussian within 4 MCSE after dense-metric warm-up
    from N(0, I); the same draws fail against the variances scaled by 1.2."""
    target = rotated_gaussian(4, 30.0, seed=1)
    x0 = torch.randn(200, 4, generator=generator(8), dtype=F64)
    thin = 2 if name == "mala" else 1
    draws = genmcmc.sample(
        target,
        build(name, metric="dense"),
        x0,
        200,
        num_warmup=400,
        thin=thin,
        seed=9,
        progress=False,
    ).samples
    squared = draws.square()  # exact mean 0
    z_mean = draws.mean((0, 1)) / diagnostics.mcse_mean(draws)
    se = diagnostics.mcse_mean(squared)
    z_var = (squared.mean((0, 1)) - target.variance) / se
    assert float(z_mean.abs().max()) <= Z_TOL and float(z_var.abs().max()) <= Z_TOL
    z_wrong = (squared.mean((0, 1)) - 1.2 * target.variance) / se
    assert float(z_wrong.abs().max()) > Z_TOL


# --- per-chain step sizes ------------------------------------------------------------------


TEMPERATURES = torch.logspace(-2, 2, 8, dtype=F64).repeat_interleave(25)  # 200 chains


def tempered(x: Tensor) -> Tensor:
    """Chain c targets N(0, T_c I) in 5-d: chains that live at different scales, as tempered
    chains do."""
    return -0.5 * x.square().sum(1) / TEMPERATURES.to(x)


@pytest.mark.parametrize(
    ("name", "goal"),
    [("hmc", 0.8), pytest.param("nuts", 0.8, marks=pytest.mark.slow), ("mala", 0.574)],
)
def test_per_chain_step_size_reaches_the_goal_in_every_chain(name, goal):
    """``per_chain_step_size=True``: one dual-averaging state per chain, a [C] step size. Over
    temperatures 0.01 … 100 every group of 25 chains ends within 0.08 of the acceptance goal
    and the step grows as sqrt(T) (as T for MALA, whose ε is a variance). Negative control:
    the pooled default misses the goal by far in the extreme groups."""
    x0 = torch.randn(200, 5, generator=generator(10), dtype=F64)
    params = {"adapt_mass_matrix": False} | ({"max_tree_depth": 6} if name == "nuts" else {})

    def group_accept(per_chain: bool) -> tuple[Tensor, Tensor]:
        sampler = build(name, per_chain_step_size=per_chain, **params)
        chains = genmcmc.sample(
            from_log_prob(tempered), sampler, x0, 100, num_warmup=400, seed=11, progress=False
        )
        accept = chains.info["accept_prob"].mean(0).reshape(8, 25).mean(1)
        return accept, torch.as_tensor(chains.sampler.step_size)

    accept, step = group_accept(True)
    assert step.shape == (200,)
    assert bool(((accept - goal).abs() < 0.08).all()), accept.tolist()
    power = 1.0 if name == "mala" else 0.5  # MALA's ε is a variance, HMC's a length
    scale = step.reshape(8, 25).log().mean(1) - power * TEMPERATURES[::25].log()
    assert float(scale.max() - scale.min()) < 1.0, step.reshape(8, 25).mean(1).tolist()
    if name == "nuts":  # pooled, the hot chains' trees run to the maximum depth: slow
        return
    pooled, pooled_step = group_accept(False)
    assert pooled_step.ndim == 0
    assert float((pooled - goal).abs().max()) > 0.3, pooled.tolist()


def test_per_chain_mh_scale():
    """MH's per-chain scale also reaches 0.234 in every temperature group (within 0.05)."""
    x0 = torch.randn(200, 5, generator=generator(12), dtype=F64)
    chains = genmcmc.sample(
        from_log_prob(tempered),
        build("mh", per_chain_step_size=True),
        x0,
        200,
        num_warmup=1000,
        seed=13,
        progress=False,
    )
    accept = chains.info["accept_prob"].mean(0).reshape(8, 25).mean(1)
    assert chains.sampler.scale.shape == (200,)
    assert bool(((accept - 0.234).abs() < 0.05).all()), accept.tolist()


# --- ChEES ---------------------------------------------------------------------------------


def test_halton_sequence():
    assert [halton(i) for i in range(1, 8)] == [0.5, 0.25, 0.75, 0.125, 0.625, 0.375, 0.875]


@pytest.mark.parametrize("scale", [1.0, 4.0])
def test_chees_trajectory_length_follows_the_scale(scale):
    """On N(0, s² I) with the identity metric the ChEES optimum is a fixed fraction of the
    orbit (T ≈ π/2 · s, BlackJAX measures the same): the adapted T is 1.1 … 2.4 times s.
    Negative control: without trajectory-length adaptation T stays at its start."""
    target = Gaussian(torch.zeros(20, dtype=F64), torch.full((20,), scale**2, dtype=F64))
    x0 = torch.randn(128, 20, generator=generator(14), dtype=F64) * scale
    sampler = build("chees", adapt_mass_matrix=False, trajectory_length=0.3)
    chains = genmcmc.sample(target, sampler, x0, 20, num_warmup=600, seed=15, progress=False)
    length = chains.sampler.trajectory_length
    assert isinstance(length, float) and 1.1 * scale <= length <= 2.4 * scale, length
    steps = chains.info["num_integration_steps"]
    assert bool((steps == steps[:, :1]).all())  # one jitter, one step count for all chains
    frozen = build(
        "chees", adapt_mass_matrix=False, adapt_trajectory_length=False, trajectory_length=0.3
    )
    kept = genmcmc.sample(target, frozen, x0, 5, num_warmup=200, seed=15, progress=False)
    assert kept.sampler.trajectory_length == 0.3


@pytest.mark.parametrize("dense", [False, True])
def test_whiten_is_the_covariance_in_the_metrics_coordinates(dense):
    """A covariance whitened by itself is I (dense); by its own diagonal, a correlation."""
    a = torch.randn(4, 4, generator=generator(30), dtype=F64)
    covariance = a @ a.T + 0.5 * torch.eye(4, dtype=F64)
    metric = covariance if dense else covariance.diagonal()
    whitened = whiten(covariance, metric, dense)
    if dense:
        torch.testing.assert_close(whitened, torch.eye(4, dtype=F64))
    else:
        d = covariance.diagonal().rsqrt()
        torch.testing.assert_close(whitened, covariance * d[:, None] * d[None, :])
        torch.testing.assert_close(whitened.diagonal(), torch.ones(4, dtype=F64))


def test_chees_length_floor_is_a_quarter_period_of_the_slow_direction():
    """On a rotated Gaussian (condition 100) a diagonal metric leaves one slow direction; the
    floored T is (π/2)√λ_max of the covariance whitened by its diagonal, within 15%.
    Negative control: ChEES's criterion alone ends below 90% of it."""
    target = rotated_gaussian(10, 100.0)
    scale = target.cov.diagonal().rsqrt()
    whitened = target.cov * scale[:, None] * scale[None, :]
    floor = 0.5 * math.pi * float(torch.linalg.eigvalsh(whitened)[-1].sqrt())
    x0 = torch.randn(64, 10, generator=generator(3), dtype=F64)

    def adapted_length(length_floor: bool) -> float:
        sampler = build("chees", length_floor=length_floor)
        chains = genmcmc.sample(target, sampler, x0, 5, num_warmup=400, seed=4, progress=False)
        return chains.sampler.trajectory_length

    assert abs(adapted_length(True) / floor - 1) < 0.15, (adapted_length(True), floor)
    assert adapted_length(False) < 0.9 * floor


@pytest.mark.parametrize("restarts", [False, True])
def test_chees_step_size_reaches_its_harmonic_goal(restarts, monkeypatch):
    """ChEES's one dual averaging through the warm-up leaves the draws' harmonic-mean
    acceptance within 0.1 of its 0.651 goal. Negative control: restarting it at each new
    metric, as Stan does, leaves too short a terminal window for the noisy harmonic mean of
    64 chains: the draws accept more than 0.1 above the goal."""
    monkeypatch.setattr(ChEESAdaptation, "restarts_step_size", restarts)
    target = rotated_gaussian(10, 100.0)
    x0 = torch.randn(64, 10, generator=generator(3), dtype=F64)
    chains = genmcmc.sample(target, build("chees"), x0, 200, num_warmup=400, seed=4, progress=False)
    accept = chains.info["accept_prob"]
    harmonic = float((1 / (1 / accept).mean(1)).mean())
    assert (abs(harmonic - 0.651) < 0.1) != restarts, harmonic


def test_chees_jitter_is_halton_and_sets_the_steps():
    """Transition n integrates ceil(h_n T / ε) steps, h_n the Halton sequence, the same for
    every chain; after warm-up (frozen floats) no host sync is needed to know it."""
    target = Gaussian(torch.zeros(3, dtype=F64), torch.ones(3, dtype=F64))
    sampler = build(
        "chees",
        step_size=0.1,
        trajectory_length=1.0,
        adapt_step_size=False,
        adapt_mass_matrix=False,
        adapt_trajectory_length=False,
    )
    chains = genmcmc.sample(
        target, sampler, target.sample(4, generator(16)), 6, seed=17, progress=False
    )
    jitter = chains.info["jitter"][:, 0].tolist()
    assert jitter == [halton(i) for i in range(1, 7)]
    expected = [math.ceil(h * 1.0 / 0.1) for h in jitter]
    assert chains.info["num_integration_steps"][:, 0].tolist() == expected
    assert chains.num_grad_evals == float(sum(expected))


# --- Stan's step-size heuristic and the warm-up's first step ------------------------------


HEURISTIC_DIM = 100


@functools.cache
def one_step_acceptance(step: float, num: int = 40_000) -> float:
    """Mean acceptance of one leapfrog step on N(0, I_100) from exact draws (x, p), computed
    directly (independent of the package's integrator)."""
    g = generator(18)
    shape = (num, HEURISTIC_DIM)
    x, p = torch.randn(shape, generator=g, dtype=F64), torch.randn(shape, generator=g, dtype=F64)
    p_half = p - 0.5 * step * x
    x_new = x + step * p_half
    p_new = p_half - 0.5 * step * x_new
    delta = 0.5 * (x_new**2 + p_new**2 - x**2 - p**2).sum(1)
    return float(torch.exp((-delta).clamp(max=0)).mean())


@pytest.mark.parametrize("start", [pytest.param(0.05, marks=pytest.mark.slow), 3.0])
def test_initial_step_size_follows_stans_rule(start):
    """Stan's init_stepsize: double while one step's acceptance exceeds 0.8 (halve while it
    does not) and stop at the first step past the crossing — here with the acceptance pooled
    over 10000 chains, against the same rule applied to directly computed acceptances (0.05
    doubles to 0.8, 3.0 halves to 0.375). Negative control: Hoffman & Gelman's 0.5 threshold
    picks another step."""
    zeros = torch.zeros(HEURISTIC_DIM, dtype=F64)
    target = Gaussian(zeros, torch.ones(HEURISTIC_DIM, dtype=F64))
    sampler = build("hmc", step_size=start, num_steps=1)
    state = sampler.init(target.sample(10000, generator(19)), target)
    found, grad_evals = step_size_heuristic(sampler, state, target, generator(20))

    def rule(threshold: float) -> tuple[float, int]:
        """The step found and the one-leapfrog probes (one gradient each) it took."""
        step, probes = start, 1
        up = one_step_acceptance(step) > threshold
        while True:
            step, probes = (step * 2 if up else step / 2), probes + 1
            if (one_step_acceptance(step) > threshold) != up:
                return step, probes

    assert HEURISTIC_ACCEPT == 0.8
    assert (found, grad_evals) == (pytest.approx(rule(0.8)[0], rel=1e-12), rule(0.8)[1])
    assert rule(0.5)[0] != rule(0.8)[0]


@pytest.mark.parametrize("name", ["hmc", "nuts", "mala", "chees"])
def test_first_warmup_step_uses_the_heuristic_step_size(name, monkeypatch):
    """The first warm-up transition runs at Stan's heuristic step size, not at the user's."""
    target = Gaussian(torch.zeros(2, dtype=F64), torch.ones(2, dtype=F64))
    sampler = build(name, step_size=1e-3)
    x0 = target.sample(50, generator(21))
    expected = step_size_heuristic(sampler, sampler.init(x0, target), target, generator(22))[0]
    adaptation_cls = type(sampler.adaptation(3, sampler.init(x0, target), target, generator(0)))
    started = adaptation_cls.start
    steps: list = []

    def start(self, chosen):
        first = started(self, chosen)
        steps.append(first.step_size)
        return first

    monkeypatch.setattr(adaptation_cls, "start", start)
    genmcmc.sample(target, sampler, x0, 1, num_warmup=3, seed=22, progress=False)
    assert float(steps[0]) == pytest.approx(expected) and expected > 0.1


def test_grad_evals_count_the_step_size_heuristics_probes():
    """``Chains.num_grad_evals`` = the transitions' leapfrog steps + the heuristic's probes
    (one gradient each for HMC's one-step probe kernel), warm-up included as documented."""
    target = Gaussian(torch.zeros(2, dtype=F64), torch.ones(2, dtype=F64))
    sampler = build("hmc", step_size=1e-3, num_steps=5, adapt_mass_matrix=False)
    chains = genmcmc.sample(target, sampler, target.sample(50, generator(23)), 4, num_warmup=6)
    probes = chains.num_grad_evals - 5 * 10
    assert probes == int(probes) and probes >= 2


@pytest.mark.parametrize("name", ["mh", "mala", "hmc"])
def test_warmup_that_never_accepts_keeps_a_valid_step(name):
    """A float32 target that rejects every move: the dual averaging drives the step to 0
    (underflow); the frozen step falls back to the starting value instead."""
    x0 = torch.zeros(8, 2)

    def point_mass(x):  # log density 0 at the origin, -inf elsewhere
        lp = torch.zeros(x.shape[0], dtype=x.dtype) + 0.0 * x.sum(1)
        return torch.where((x == 0).all(1), lp, torch.full_like(lp, -math.inf))

    field = "scale" if name == "mh" else "step_size"
    sampler = build(name, **{field: 0.5}, **({} if name == "mh" else {"adapt_mass_matrix": False}))
    warmup = 3000 if name == "mh" else 800  # MH's goal 0.234 lowers the step more slowly
    chains = genmcmc.sample(
        from_log_prob(point_mass), sampler, x0, 5, num_warmup=warmup, seed=23, progress=False
    )
    step = getattr(chains.sampler, field)
    assert isinstance(step, float) and math.isfinite(step) and step > 0, step
