"""Statistical correctness of the registry samplers: ``mh``, ``mala``, ``hmc``, ``nuts``,
``chees``, ``ula`` and ``annealed_langevin``.

How the checks are built (DESIGN.md, "Tests"):

- **Tolerances are Monte Carlo standard errors.** A mean is compared with the truth through
  ``z = (estimate - truth) / mcse``, where ``mcse = genmcmc.diagnostics.mcse_mean`` (sd over
  the square root of the multi-chain ESS of the draws). A variance is the mean of
  ``(x - mu)**2`` with the *exact* mean ``mu``, so its expectation is exactly the variance and
  its MCSE is ``mcse_mean`` of ``(x - mu)**2``, from that quantity's own ESS. Mixture weights
  are the means of the exact responsibilities ``p(k | x)`` (their expectation under the
  target is exactly ``w_k``), again with ``mcse_mean``.
- **Aggregation: every statistic is tested on its own at 4 MCSE** (``Z_TOL``). The two-sided
  false-alarm probability of one statistic is 6.3e-5; a test makes at most ~30 comparisons,
  so by Bonferroni its family-wise false-alarm probability is below 2e-3. Seeds are fixed,
  so a pass is reproducible, and it is not the result of tuning a tolerance to one run.
- **Every check family has a negative control that must fail** (max |z| > ``Z_TOL``): the
  same draws against the moments of a deliberately wrong target; the sampler run on a wrong
  target (from the true target's exact draws) and checked against the true moments; ULA
  without its bias correction; a ULA kernel with the wrong noise scale; Langevin without
  annealing on a well-separated mixture.
- Chains start from exact draws of the target (``target.sample``), so the draws are
  stationary from the first step and the MCSE z-tests are valid without a burn-in bias; the
  wrong-target controls prove that the chains move far enough in the run to reveal a
  kernel that targets the wrong distribution (a sampler that never moved would pass the
  positive check but fail those controls).

Everything is float64 and single-threaded (tiny batched tensors are faster on one thread,
and the fast tier has 2 cores). Heavier variants are ``@pytest.mark.slow``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import pytest
import torch
from torch import Tensor

import genmcmc
import genmcmc.samplers.ula as ula_module
from genmcmc import diagnostics
from genmcmc.samplers import build
from genmcmc.samplers.base import per_chain
from genmcmc.targets import Banana, Funnel, Gaussian, GaussianMixture

F64 = torch.float64
Z_TOL = 4.0  # every statistic within 4 MCSE (see the module docstring for the aggregation)


def t64(value) -> Tensor:
    return torch.as_tensor(value, dtype=F64)


def generator(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# --- targets -------------------------------------------------------------------------------


class Shifted:
    """``p(x - shift)``: a wrong target with a moved mean (log_prob and score)."""

    def __init__(self, base, shift: Tensor):
        self.base, self.shift = base, shift
        self.event_shape = base.event_shape

    def log_prob(self, x: Tensor) -> Tensor:
        return self.base.log_prob(x - self.shift.to(x))

    def score(self, x: Tensor) -> Tensor:
        return self.base.score(x - self.shift.to(x))

    @property
    def mean(self) -> Tensor:
        return self.base.mean + self.shift

    @property
    def variance(self) -> Tensor:
        return self.base.variance


class Tempered:
    """``p^(1/T)`` (log_prob and score divided by T): a wrong target for tempered annealing,
    i.e. what the chains would see if the schedule stopped at temperature T."""

    def __init__(self, base, temperature: float):
        self.base, self.temperature = base, temperature
        self.event_shape = base.event_shape

    def log_prob(self, x: Tensor) -> Tensor:
        return self.base.log_prob(x) / self.temperature

    def score(self, x: Tensor) -> Tensor:
        return self.base.score(x) / self.temperature


def correlated_gaussian(mean, sd, rho: float) -> Gaussian:
    """``N(mean, D R D)`` with ``R_ij = rho^|i-j|`` (AR(1) correlation), ``D = diag(sd)``."""
    sd = t64(sd)
    index = torch.arange(len(sd), dtype=F64)
    corr = rho ** (index[:, None] - index[None]).abs()
    return Gaussian(t64(mean), sd[:, None] * corr * sd[None])


def gauss2() -> Gaussian:
    return correlated_gaussian([1.0, -0.5], [1.0, 0.5], 0.8)


def gauss10() -> Gaussian:
    return correlated_gaussian(torch.linspace(-1, 1, 10), torch.linspace(0.8, 1.25, 10), 0.5)


def mixture() -> GaussianMixture:
    """Two overlapping-but-bimodal components, unequal weights and shapes: every sampler can
    cross between the modes, so the weights are a property of the chain, not of x0."""
    return GaussianMixture(
        t64([0.3, 0.7]), t64([[-1.5, 0.0], [1.5, 0.5]]), t64([[1.0, 0.5], [0.6, 1.0]])
    )


def banana() -> Banana:
    """A moderately twisted banana (Var x2 = 1 + 2 b^2 var1^2 = 3) that the fast tier can mix;
    Haario's original b=0.1, var1=100 is in the slow tier."""
    return Banana(2, b=0.25, var1=4.0, dtype=F64)


def wrong_gaussian(target: Gaussian) -> Gaussian:
    """Mean moved by 0.2 sd, covariance scaled by 1.2."""
    return Gaussian(target.mean + 0.2 * target.variance.sqrt(), 1.2 * target.cov)


def wrong_mixture(target: GaussianMixture) -> GaussianMixture:
    """Weights 0.3/0.7 -> 0.4/0.6, component covariances scaled by 1.2."""
    return GaussianMixture(t64([0.4, 0.6]), target.means, 1.2 * target.covs)


def wrong_banana(target: Banana) -> Shifted:
    """var1 scaled by 1.5 (Var x1 +50%, Var x2 +125%) and the mean moved by 0.2 sd. (The
    banana's squared deviations are heavy-tailed, so its variance MCSE is a few percent.)"""
    base = Banana(target.dim, b=target.b, var1=1.5 * target.var1, dtype=F64)
    return Shifted(base, 0.2 * target.variance.sqrt())


@dataclass(frozen=True)
class Case:
    name: str
    make: Callable[[], object]
    make_wrong: Callable[[object], object]
    ula_step: float  # ULA step size (its bias is accounted for, see sampler_estimates)
    ula_chains: int = 1000  # Richardson needs more chains (sqrt(5) x the MCSE of one group)
    ula_warmup: int = 500  # burn-in: > 5 relaxation times of the slowest mode at ula_step
    chains: int = 1000  # for mh, mala, hmc
    ula_bias_control: bool = True  # test_moments: uncorrected ULA must fail the variances


CASES = {
    "gauss2": Case("gauss2", gauss2, wrong_gaussian, ula_step=0.05),
    "gauss10": Case("gauss10", gauss10, wrong_gaussian, ula_step=0.1),
    # The mixture's score costs ~10x a Gaussian's per chain: fewer chains for mh/mala/hmc;
    # ULA's mode switching takes ~220 steps at eps = 0.05, hence its longer burn-in.
    "mixture": Case(
        "mixture",
        mixture,
        wrong_mixture,
        ula_step=0.05,
        ula_chains=2000,
        ula_warmup=1000,
        chains=500,
    ),
    # On the banana ULA's bias at 2 eps = 0.1 is only ~3-5 MCSE (a larger step is unstable
    # in the tails), too close to the resolution to serve as the uncorrected-ULA control;
    # that control runs on the three other targets, where it fails by 15-30 MCSE.
    "banana": Case(
        "banana", banana, wrong_banana, ula_step=0.05, ula_chains=4000, ula_bias_control=False
    ),
}


# --- running and z-scores ------------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    """How a sampler is run in the moment tests: ``chains`` chains from exact draws,
    ``warmup`` adaptation (or burn-in) steps, ``draws`` kept draws every ``thin`` steps."""

    params: dict = field(default_factory=dict)
    chains: int = 1000  # set per case (run_config)
    warmup: int = 300
    draws: int = 1000
    thin: int = 2


# The z-tests need an honest MCSE from many short stationary chains. For independent
# chains started at exact draws, sd(chain means) / sqrt(C) is an unbiased standard error of
# the grand mean; moments() asserts that the ESS-based MCSE is never much smaller than it
# (measured ratios 0.89 .. 1.3 for these runs). HMC uses 10 leapfrog steps: with 5 its
# fixed-length trajectories are antithetic on some Gaussian coordinates, and the short-chain
# ESS then overestimates by up to 30%. Thinning keeps the MCSE computation cheap.
RUNS = {
    "mh": Run(warmup=200, draws=300, thin=5),
    "mala": Run(warmup=200, draws=300, thin=5),
    "hmc": Run({"num_steps": 10}, warmup=200, draws=150, thin=2),
    # NUTS's draws are nearly independent: fewer, unthinned; its trees cost 2^depth steps.
    "nuts": Run(warmup=150, draws=100, thin=1),
    "chees": Run(warmup=200, draws=150, thin=2),
    "ula": Run(draws=300, thin=5),  # chains and burn-in per case
}
MCSE_RATIO_MIN = 0.75  # ESS-based MCSE / between-chain standard error, lowest accepted


def run_config(name: str, case: Case) -> Run:
    if name == "ula":
        return replace(RUNS["ula"], chains=case.ula_chains, warmup=case.ula_warmup)
    return replace(RUNS[name], chains=case.chains)


def run_chains(sampler, target, x0: Tensor, run: Run, seed: int) -> Tensor:
    chains = genmcmc.sample(
        target,
        sampler,
        x0,
        run.draws,
        num_warmup=run.warmup,
        thin=run.thin,
        seed=seed,
        progress=False,
    )
    return chains.samples


def mcse(values: Tensor) -> Tensor:
    """``genmcmc.diagnostics.mcse_mean`` of ``values [draws, chains, k]``, checked against the
    between-chain standard error (see ``MCSE_RATIO_MIN``)."""
    se = diagnostics.mcse_mean(values)
    between = values.mean(0).std(0) / math.sqrt(values.shape[1])
    ratio = se / between
    assert bool((ratio >= MCSE_RATIO_MIN).all()), (
        f"the ESS-based MCSE is {ratio.min().item():.2f}x the between-chain standard error: "
        "the chains are too short for the ESS estimate"
    )
    return se


def moments(draws: Tensor, target) -> dict[str, tuple[Tensor, Tensor]]:
    """``{family: (estimate, mcse)}`` for the mean, the variance (mean of ``(x - mu)**2`` with
    the true target's exact ``mu``) and, for a mixture, the weights (mean responsibility)."""
    out = {"mean": (draws.mean((0, 1)), mcse(draws))}
    squared = (draws - target.mean) ** 2
    out["variance"] = (squared.mean((0, 1)), mcse(squared))
    if isinstance(target, GaussianMixture):
        resp = target.responsibilities(draws.reshape(-1, draws.shape[-1]))
        resp = resp.reshape(*draws.shape[:2], -1)[..., :1]  # r_1 = 1 - r_0 carries nothing new
        out["weights"] = (resp.mean((0, 1)), mcse(resp))
    return out


def truth(target) -> dict[str, Tensor]:
    out = {"mean": target.mean, "variance": target.variance}
    if isinstance(target, GaussianMixture):
        out["weights"] = target.weights[:1]
    return out


def z_scores(estimates: dict, expected: dict) -> dict[str, Tensor]:
    return {k: (est - expected[k]) / se for k, (est, se) in estimates.items()}


def richardson(first: dict, second: dict) -> dict[str, tuple[Tensor, Tensor]]:
    """Richardson extrapolation ``2 m(eps) - m(2 eps)`` of two independent chain groups,
    with MCSE ``sqrt(4 se(eps)^2 + se(2 eps)^2)``: removes the O(eps) bias of an unadjusted
    Langevin chain (Talay & Tubaro 1990, https://doi.org/10.1080/07362999008809220), leaving
    O(eps^2)."""
    return {
        k: (2 * first[k][0] - second[k][0], (4 * first[k][1] ** 2 + second[k][1] ** 2).sqrt())
        for k in first
    }


def ula_gaussian_cov(target: Gaussian, step: float) -> Tensor:
    """Exact stationary covariance of ULA ``x + eps grad log p + sqrt(2 eps) xi`` on
    ``N(mu, Sigma)``: with ``Sigma^-1 = U diag(lam) U^T``, ``S = U diag(1 / (lam (1 - eps lam
    / 2))) U^T`` (the fixed point of ``S = (I - eps P) S (I - eps P) + 2 eps I``); in 1-d,
    ``sigma^2 / (1 - eps / (2 sigma^2))``. The mean is unbiased."""
    lam, u = torch.linalg.eigh(target.precision)
    return u @ torch.diag(1.0 / (lam * (1.0 - step * lam / 2.0))) @ u.T


def expected_moments(name: str, case: Case, target) -> dict[str, Tensor]:
    """What sampler ``name``'s draws estimate: the exact moments, except for ULA on a
    Gaussian, whose stationary covariance is known exactly (:func:`ula_gaussian_cov`)."""
    expected = truth(target)
    if name == "ula" and isinstance(target, Gaussian):
        expected["variance"] = ula_gaussian_cov(target, case.ula_step).diagonal()
    return expected


def sampler_estimates(
    name: str, case: Case, target, reference, seed: int, draws: int | None = None
) -> tuple[dict, dict]:
    """Run sampler ``name`` on ``target`` from exact draws of ``reference`` (the true target);
    return ``({family: (estimate, mcse)}, uncorrected)`` of ``reference``'s moment functions.

    ULA on a non-Gaussian target runs two chain groups with steps eps and 2 eps (a ``[C]``
    step tensor); the estimates are their Richardson extrapolation, which removes the O(eps)
    bias, and ``uncorrected`` are the 2 eps group's plain estimates. Otherwise ``uncorrected``
    is the estimates themselves (for ULA on a Gaussian the bias is accounted for in
    :func:`expected_moments` instead). ``draws`` shortens the run (negative controls)."""
    run = run_config(name, case)
    if draws is not None:
        run = replace(run, draws=draws)
    x0 = reference.sample(run.chains, generator(seed))
    if name == "ula" and not isinstance(reference, Gaussian):
        half = run.chains // 2
        steps = torch.cat(
            [
                torch.full((half,), case.ula_step),
                torch.full((run.chains - half,), 2 * case.ula_step),
            ]
        )
        out = run_chains(build("ula", step_size=steps.to(F64)), target, x0, run, seed + 1)
        fine, coarse = moments(out[:, :half], reference), moments(out[:, half:], reference)
        return richardson(fine, coarse), coarse
    params = {"step_size": case.ula_step} if name == "ula" else run.params
    estimates = moments(run_chains(build(name, **params), target, x0, run, seed + 1), reference)
    return estimates, estimates


def max_abs(z: dict[str, Tensor]) -> dict[str, float]:
    return {k: float(v.abs().max()) for k, v in z.items()}


def assert_within(z: dict[str, Tensor], label: str) -> None:
    worst = max_abs(z)
    bad = {k: v for k, v in worst.items() if not v <= Z_TOL}
    assert not bad, f"{label}: max |z| per family {worst} exceeds {Z_TOL} MCSE"


def assert_all_fail(z: dict[str, Tensor], label: str, families=None) -> None:
    worst = max_abs(z)
    families = families or list(worst)
    missed = {k: worst[k] for k in families if not worst[k] > Z_TOL}
    assert not missed, (
        f"negative control {label} should fail every family {families} "
        f"(max |z| > {Z_TOL}); these passed: {missed} (all: {worst})"
    )


SAMPLER_NAMES = ["mh", "mala", "hmc", "nuts", "chees", "ula"]
# The fast tier keeps gauss2 for every sampler (with its wrong-target control) and banana for
# the cheap ones; gauss10 and the mixture, and NUTS and ChEES beyond gauss2 (their trees and
# trajectories cost several times HMC's steps), run in the slow tier.
SLOW = {(name, case) for name in SAMPLER_NAMES for case in ("gauss10", "mixture")} | {
    (name, "banana") for name in ("nuts", "chees")
}


def combinations(names: list[str], cases) -> list:
    """``(name, case_name)`` parameters, the SLOW ones marked slow."""
    return [
        pytest.param(name, case, marks=[pytest.mark.slow] if (name, case) in SLOW else [])
        for name in names
        for case in cases
    ]


# --- moments per sampler and target --------------------------------------------------------


@pytest.mark.parametrize(("name", "case_name"), combinations(SAMPLER_NAMES, CASES))
def test_moments(name, case_name):
    """Means, variances (and mixture weights) within 4 MCSE of the truth (ULA: of its
    bias-corrected truth). Negative controls: the same estimates against the moments of the
    wrong target (mean + 0.2 sd, variance x1.2 (banana: var1 x1.5), weight 0.3 -> 0.4) fail
    every family; for ULA, the uncorrected check (exact moments; for Richardson, the 2 eps
    group alone) fails the variance family, so the bias is real and the test resolves it."""
    case = CASES[case_name]
    target = case.make()
    estimates, uncorrected = sampler_estimates(name, case, target, target, seed=11)
    assert_within(
        z_scores(estimates, expected_moments(name, case, target)), f"{name} on {case_name}"
    )
    wrong = expected_moments(name, case, case.make_wrong(target))
    assert_all_fail(z_scores(estimates, wrong), f"{name}/{case_name} vs the wrong moments")
    if name == "ula" and case.ula_bias_control:
        assert_all_fail(
            z_scores(uncorrected, truth(target)),
            f"ULA on {case_name} without its bias correction",
            ["variance"],
        )


def _wrong_target_case(name, case_name):
    case = CASES[case_name]
    target = case.make()
    # Half-length runs suffice: these controls fail by > 12 MCSE (ULA with Richardson's
    # larger MCSE, on the mixture and banana: by > 5).
    draws = None if name == "ula" else RUNS[name].draws // 2
    estimates, _ = sampler_estimates(
        name, case, case.make_wrong(target), target, seed=21, draws=draws
    )
    z = z_scores(estimates, expected_moments(name, case, target))
    families = ["mean", "variance"] + (["weights"] if case_name == "mixture" else [])
    assert_all_fail(z, f"{name} targeting the wrong {case_name}", families)


@pytest.mark.parametrize(("name", "case_name"), combinations(SAMPLER_NAMES, ["gauss2", "mixture"]))
def test_moments_wrong_target_fails(name, case_name):
    """Negative control: the sampler run on a wrong target (mean + 0.2 sd, covariance x1.2;
    mixture weights 0.4/0.6), started from the TRUE target's exact draws, fails the moment
    check against the true target in every family. It proves the chains move far enough to
    reveal a kernel with the wrong invariant law."""
    _wrong_target_case(name, case_name)


@pytest.mark.slow
@pytest.mark.parametrize("case_name", ["gauss10", "banana"])
@pytest.mark.parametrize("name", SAMPLER_NAMES)
def test_moments_wrong_target_fails_slow(name, case_name):
    _wrong_target_case(name, case_name)


# --- hard targets (slow tier) --------------------------------------------------------------


HARD = {
    # Haario et al.'s banana (Var x1 = 100, Var x2 = 201) and a 5-d funnel of scale 1.
    "banana_haario": lambda: Banana(2, b=0.1, var1=100.0, dtype=F64),
    "funnel": lambda: Funnel(5, scale=1.0, dtype=F64),
}
HARD_RUNS = {
    "mh": Run(chains=2000, warmup=1000, draws=2000, thin=5),
    "mala": Run(chains=2000, warmup=1000, draws=2000, thin=5),
    "hmc": Run({"num_steps": 10}, chains=2000, warmup=1000, draws=1000, thin=1),
    "nuts": Run(chains=1000, warmup=1000, draws=500, thin=1),
    "chees": Run(chains=2000, warmup=1000, draws=1000, thin=1),
}


@pytest.mark.slow
@pytest.mark.parametrize("target_name", list(HARD))
@pytest.mark.parametrize("name", list(HARD_RUNS))
def test_moments_hard_targets(name, target_name):
    target = HARD[target_name]()
    run = HARD_RUNS[name]
    x0 = target.sample(run.chains, generator(5))
    draws = run_chains(build(name, **run.params), target, x0, run, 6)
    assert_within(z_scores(moments(draws, target), truth(target)), f"{name} on {target_name}")
    # Negative control: the same draws against moments 1.2x the variance and + 0.2 sd.
    wrong = {"mean": target.mean + 0.2 * target.variance.sqrt(), "variance": 1.2 * target.variance}
    assert_all_fail(z_scores(moments(draws, target), wrong), f"{name}/{target_name} vs wrong")


# --- one-step invariance -------------------------------------------------------------------


INVARIANCE_CHAINS = 20000
# Fixed (not adapted) parameters near the warm-up optimum, and the number of transitions.
INVARIANCE = {
    "gauss2": {
        "mh": ({"scale": 1.0}, 5),
        "mala": ({"step_size": 0.1}, 3),
        "hmc": ({"step_size": 0.5, "num_steps": 5}, 1),
        "nuts": ({"step_size": 0.5, "max_tree_depth": 6}, 1),
        "chees": ({"step_size": 0.5, "trajectory_length": 2.5}, 2),
    },
    "banana": {
        "mh": ({"scale": 2.5}, 5),
        "mala": ({"step_size": 0.5}, 3),
        "hmc": ({"step_size": 0.4, "num_steps": 5}, 1),
        "nuts": ({"step_size": 0.4, "max_tree_depth": 6}, 1),
        "chees": ({"step_size": 0.4, "trajectory_length": 2.0}, 2),
    },
    "mixture": {
        "mh": ({"scale": 2.5}, 5),
        "mala": ({"step_size": 0.5}, 3),
        "hmc": ({"step_size": 0.5, "num_steps": 5}, 1),
        "nuts": ({"step_size": 0.5, "max_tree_depth": 6}, 1),
        "chees": ({"step_size": 0.5, "trajectory_length": 2.5}, 2),
    },
}
INVARIANCE_WRONG = {
    # variance x1.5 for the Gaussian, the mean moved by 0.5 sd for the banana
    "gauss2": lambda t: Gaussian(t.mean, 1.5 * t.cov),
    "banana": lambda t: Shifted(t, 0.5 * t.variance.sqrt()),
    "mixture": wrong_mixture,  # weights 0.4 / 0.6, covariances x1.2
}


def two_sample_z(a: Tensor, b: Tensor, mean: Tensor) -> Tensor:
    """Two-sample z-statistics of the means of the features ``x``, ``(x - mu)^2`` and
    ``(x_i - mu_i)(x_j - mu_j)`` (i < j) between iid samples ``a [N, d]`` and ``b [M, d]``."""

    def features(x):
        c = x - mean
        i, j = torch.triu_indices(x.shape[1], x.shape[1], 1)
        return torch.cat([x, c**2, c[:, i] * c[:, j]], dim=1)

    fa, fb = features(a), features(b)
    se = (fa.var(0) / fa.shape[0] + fb.var(0) / fb.shape[0]).sqrt()
    return (fa.mean(0) - fb.mean(0)) / se


def invariance_z(sampler, target, reference, steps: int, seed: int) -> Tensor:
    """Start ``INVARIANCE_CHAINS`` chains at exact draws of ``reference``, apply ``steps``
    transitions of ``sampler`` targeting ``target``, compare with fresh exact draws."""
    x0 = reference.sample(INVARIANCE_CHAINS, generator(seed))
    fresh = reference.sample(INVARIANCE_CHAINS, generator(seed + 1))
    chains = genmcmc.sample(target, sampler, x0, steps, seed=seed + 2, progress=False)
    return two_sample_z(chains.samples[-1], fresh, reference.mean)


@pytest.mark.parametrize("case_name", list(INVARIANCE))
@pytest.mark.parametrize("name", ["mh", "mala", "hmc", "nuts", "chees"])
def test_one_step_invariance(name, case_name):
    """Exact draws pushed through a few transitions stay exact draws: every feature's
    two-sample z within 4 (the chains are independent, so these are plain z-tests). The
    SAME test with the kernel targeting a wrong target (Gaussian: variance x1.5; banana:
    mean + 0.5 sd; mixture: weights 0.4/0.6 and covariances x1.2) while
    starting from the true target's draws fails."""
    target = CASES[case_name].make()
    params, steps = INVARIANCE[case_name][name]
    sampler = build(name, **params)
    z = invariance_z(sampler, target, target, steps, seed=31)
    assert float(z.abs().max()) <= Z_TOL, f"{name} breaks invariance on {case_name}: z={z}"

    wrong = INVARIANCE_WRONG[case_name](target)
    z_wrong = invariance_z(sampler, wrong, target, steps, seed=31)
    assert float(z_wrong.abs().max()) > Z_TOL, (
        f"negative control: {name} targeting the wrong {case_name} passed the invariance "
        f"test (z={z_wrong})"
    )


def test_invariance_detects_missing_metropolis_correction():
    """Negative control of the invariance test on a kernel bug rather than a wrong target:
    MALA's proposal without its accept/reject step (= ULA with MALA's step size) is caught."""
    target = gauss2()
    params, steps = INVARIANCE["gauss2"]["mala"]
    z = invariance_z(build("ula", **params), target, target, steps, seed=31)
    assert float(z.abs().max()) > Z_TOL, f"unadjusted MALA passed invariance: z={z}"


# --- ULA's stationary variance -------------------------------------------------------------


ULA_SIGMA2 = 2.0
ULA_STEPS = (0.1, 0.4, 1.0)  # eps / (2 sigma^2) = 0.025, 0.1, 0.25
ULA_GROUP = 1000  # chains per step size


def ula_variance_z(monkeypatch=None, sqrt_eps_noise: bool = False) -> tuple[Tensor, Tensor]:
    """Run ULA on ``N(0, sigma^2)`` with three step sizes at once (a ``[C]`` step tensor);
    return per step size the z of the variance against ``sigma^2 / (1 - eps / (2 sigma^2))``
    and against the naive ``sigma^2``."""
    target = Gaussian(t64([0.0]), t64([[ULA_SIGMA2]]))
    if sqrt_eps_noise:

        def wrong_noise(x, score_x, step_size, noise):  # x + eps s + sqrt(eps) xi
            eps = per_chain(step_size, x)
            return x + eps * score_x + eps.sqrt() * noise

        monkeypatch.setattr(ula_module, "langevin_step", wrong_noise)
    steps = t64(ULA_STEPS).repeat_interleave(ULA_GROUP)
    x0 = target.sample(len(steps), generator(41))
    # Variance relaxes like (1 - eps/sigma^2)^(2n): 200 burn-in steps are > 10 relaxation
    # times even for the smallest step.
    draws = genmcmc.sample(
        target, build("ula", step_size=steps), x0, 1000, num_warmup=200, seed=42, progress=False
    ).samples
    squared = draws.reshape(draws.shape[0], len(ULA_STEPS), ULA_GROUP) ** 2  # exact mean 0
    estimate = squared.mean((0, 2))
    se = torch.stack(
        [diagnostics.mcse_mean(squared[:, g, :, None])[0] for g in range(len(ULA_STEPS))]
    )
    steps_t = t64(ULA_STEPS)
    expected = ULA_SIGMA2 / (1.0 - steps_t / (2.0 * ULA_SIGMA2))
    return (estimate - expected) / se, (estimate - ULA_SIGMA2) / se


def test_ula_stationary_variance():
    """ULA's stationary variance on N(0, sigma^2) is sigma^2 / (1 - eps / (2 sigma^2)) within
    4 MCSE for every step size; the naive sigma^2 fails for the large steps (negative control:
    the bias is real and resolved)."""
    z, z_naive = ula_variance_z()
    assert bool((z.abs() <= Z_TOL).all()), f"ULA variance z vs the formula: {z.tolist()}"
    assert bool((z_naive[1:].abs() > Z_TOL).all()), (
        f"the naive variance should fail for eps >= 0.4: z={z_naive.tolist()}"
    )


def test_ula_variance_check_catches_wrong_noise_scale(monkeypatch):
    """Negative control: the same check with a ULA whose noise is sqrt(eps) instead of
    sqrt(2 eps) (stationary variance about half) fails for every step size."""
    z, _ = ula_variance_z(monkeypatch, sqrt_eps_noise=True)
    assert bool((z.abs() > Z_TOL).all()), f"sqrt(eps) noise passed: z={z.tolist()}"


# --- annealed Langevin ---------------------------------------------------------------------


def separated_mixture() -> GaussianMixture:
    """Weights 0.8 / 0.2, unit components 8 sd apart: Langevin at sigma = 0 cannot cross
    (the barrier is ~8 nats) in any affordable number of steps."""
    return GaussianMixture(t64([0.8, 0.2]), t64([[-4.0, 0.0], [4.0, 0.0]]), t64(1.0))


# sigma_max = 8 is the largest distance between modes (Song & Ermon 2019, technique 1): the
# first level is unimodal. The step at level i is step_size (sigma_i / sigma_min)^2 =
# 0.1 sigma_i^2, i.e. 0.1 / (1 + 1 / sigma_i^2) of the noised components' variance.
ANNEAL = {
    "sigma_max": 8.0,
    "sigma_min": 0.4,
    "num_levels": 8,
    "steps_per_level": 400,
    "step_size": 0.1 * 0.4**2,
}


def annealed_weight(chains: int, seed: int, sampler=None) -> tuple[float, float]:
    """Fraction of chains in the heavy component after the schedule, and its binomial MCSE."""
    target = separated_mixture()
    sampler = sampler or build("annealed_langevin", **ANNEAL)
    schedule = ANNEAL["num_levels"] * ANNEAL["steps_per_level"]
    x0 = ANNEAL["sigma_max"] * torch.randn(chains, 2, generator=generator(seed), dtype=F64)
    x = genmcmc.sample(
        target, sampler, x0, 1, num_warmup=schedule, seed=seed + 1, progress=False
    ).samples[-1]
    # The exact responsibilities of the sigma_min-noised mixture: the chains end at the last
    # level, whose law is the mixture convolved with N(0, sigma_min^2 I); convolution keeps
    # the weights, so E[r_0(x; sigma_min)] = 0.8 exactly there.
    weight = float(target.responsibilities(x, ANNEAL["sigma_min"])[:, 0].mean())
    # Chains are independent and 0 <= r_0 <= 1, so sd(r_0) <= sqrt(w (1 - w)).
    return weight, math.sqrt(0.8 * 0.2 / chains)


def test_annealed_langevin_recovers_mixture_weights():
    """Noise-conditional annealed Langevin with the exact noised score puts 0.8 of the chains
    in the heavy mode, within 4 binomial MCSE.

    Why the tolerance holds: annealed Langevin is approximate. Its weight error comes from the
    level where mode switching freezes while the noised components still overlap (the basin
    of the light mode then keeps a share of the heavy one's tail), plus the ULA step bias.
    With 400 steps per level, switching stays in equilibrium down to sigma ~ 1, where the
    overlap is ~0.2%; a 20000-chain run of this schedule (test_annealed_langevin_weights_
    precise, slow tier) measures 0.8009 +- 0.0028 (an independent run: 0.7990), so the bias
    is < 0.006, under half this test's MCSE (0.013 with 1000 chains). (Schedules with 100
    steps per level measured 0.787 .. 0.791 at 20000 chains: the frozen overlap is real.)
    The final step, 0.016, is 1.4% of the final noised variance.

    Negative control: plain ULA at sigma = 0 with the same number of steps, from the same
    broad start, splits the chains by basin of attraction (weight ~0.51) and fails by ~15
    MCSE: the reason to anneal.
    """
    weight, se = annealed_weight(1000, seed=51)
    assert abs(weight - 0.8) <= Z_TOL * se, f"annealed weight {weight:.4f} (MCSE {se:.4f})"

    plain = build("ula", step_size=0.05)
    weight_plain, se_plain = annealed_weight(400, seed=51, sampler=plain)
    assert abs(weight_plain - 0.8) > Z_TOL * se_plain, (
        f"negative control: ULA without annealing found weight {weight_plain:.4f}"
    )


@pytest.mark.slow
def test_annealed_langevin_weights_precise():
    weight, se = annealed_weight(20000, seed=52)
    assert abs(weight - 0.8) <= Z_TOL * se, f"annealed weight {weight:.4f} (MCSE {se:.4f})"


TEMPERED = {"initial_temperature": 10.0, "num_levels": 10, "steps_per_level": 50}
TEMPERED_STEP = 0.05  # the T = 1 step; the O(eps) bias is removed by Richardson extrapolation
TEMPERED_CHAINS, TEMPERED_DRAWS = 500, 500


def tempered_moments(target, reference, seed: int) -> dict[str, Tensor]:
    """Tempered annealing (T: 10 -> 1) from a broad start, then draws at T = 1 (every 2nd
    step); two independent runs with eps and 2 eps give a Richardson estimate."""
    x0 = 3.0 * torch.randn(TEMPERED_CHAINS, 2, generator=generator(seed), dtype=F64)
    estimates = []
    for k, step in enumerate((TEMPERED_STEP, 2 * TEMPERED_STEP)):
        sampler = build("annealed_langevin", step_size=step, **TEMPERED)
        draws = genmcmc.sample(
            target,
            sampler,
            x0,
            TEMPERED_DRAWS,
            num_warmup=sampler.schedule_length,
            thin=2,
            seed=seed + k,
            progress=False,
        ).samples
        estimates.append(moments(draws, reference))
    return z_scores(richardson(*estimates), truth(reference))


@pytest.mark.slow  # ~4 s; the mixture-weights test keeps annealed Langevin in the fast tier
def test_annealed_langevin_tempered_mode():
    """Tempered mode on the (bimodal) mixture: after annealing from T = 10 the chains sample
    the mixture: mean, variance and weights within 4 MCSE (ULA bias removed by Richardson
    extrapolation).

    Negative control: the same run on p^(1/2), i.e. a schedule that stopped at T = 2, fails
    the variance check (z ~ 14). Its mean and weights move by less than this test resolves
    (weight 0.3 -> ~0.34, z ~ 3.6); the weight family's controls are in test_moments and
    test_moments_wrong_target_fails.
    """
    target = mixture()
    assert_within(tempered_moments(target, target, seed=61), "tempered annealing")
    z_wrong = tempered_moments(Tempered(target, 2.0), target, seed=61)
    assert_all_fail(z_wrong, "tempered annealing stopped at T=2", ["variance"])
