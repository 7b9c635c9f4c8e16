"""Metropolis–Hastings proposals: kernels, Hastings corrections, mixtures, the unit torus.

Statistical checks use many independent draws and tolerances in Monte Carlo standard errors
with fixed seeds; each invariance check has a negative control that must fail it.
"""

from __future__ import annotations

import math

import pytest
import torch

from genmcmc import diagnostics
from genmcmc.samplers import (
    MH,
    ExponentialPerturbation,
    GaussianRandomWalk,
    Independence,
    Mixture,
    Proposal,
    sample,
)
from genmcmc.samplers.proposals import Proposed, wrap_unit
from genmcmc.targets import Gaussian, Uniform, from_log_prob

f32, f64 = torch.float32, torch.float64
Z = 4.0  # tolerance in Monte Carlo standard errors


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def normal_quantile(p: float) -> float:
    """Φ⁻¹(p) by bisection on erf (no scipy needed)."""
    lo, hi = -40.0, 40.0
    for _ in range(200):
        mid = (lo + hi) / 2
        if 0.5 * (1 + math.erf(mid / math.sqrt(2))) < p:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def chi2_quantile(p: float, df: int) -> float:
    """Wilson–Hilferty approximation of the chi-square quantile (accurate for df ≳ 10)."""
    z = normal_quantile(p)
    return df * (1 - 2 / (9 * df) + z * math.sqrt(2 / (9 * df))) ** 3


# ---------------------------------------------------------------------------------------------
# GaussianRandomWalk
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [f32, f64])
def test_random_walk_scalar_scale(dtype):
    n, scale = 40_000, 0.3
    x = torch.randn(n, 2, generator=gen(1), dtype=dtype)
    proposed = GaussianRandomWalk(scale).propose(x, gen(2))
    assert isinstance(proposed, Proposed)
    assert proposed.position.shape == x.shape and proposed.position.dtype == dtype
    assert torch.equal(proposed.log_correction, torch.zeros(n, dtype=dtype))
    assert torch.equal(proposed.component, torch.zeros(n, dtype=torch.long))
    step = (proposed.position - x).double()
    # mean 0 (se scale/√n) and variance scale² (se scale²·√(2/n)) per coordinate
    assert bool((step.mean(0).abs() < Z * scale / math.sqrt(n)).all())
    assert bool(((step.var(0) - scale**2).abs() < Z * scale**2 * math.sqrt(2 / n)).all())
    # same generator state -> same proposal
    again = GaussianRandomWalk(scale).propose(x, gen(2))
    assert torch.equal(again.position, proposed.position)


def test_random_walk_per_chain_scale():
    """A [C] scale: chain c moves with sd scale[c] in every coordinate of its event."""
    scale = torch.tensor([0.01, 0.1, 1.0, 3.0], dtype=f64)
    n = 20_000  # coordinates per chain
    x = torch.zeros(4, 4, n // 4, dtype=f64)
    y = GaussianRandomWalk(scale).propose(x, gen(3)).position
    sd = y.reshape(4, -1).std(1)
    assert bool(((sd / scale - 1).abs() < Z * math.sqrt(1 / (2 * n))).all()), sd
    with pytest.raises(ValueError, match="scale"):
        GaussianRandomWalk(torch.tensor([0.1, 0.0]))
    with pytest.raises(ValueError, match="entries"):
        GaussianRandomWalk(torch.tensor([0.1, 0.2, 0.3])).propose(torch.zeros(4, 2), gen())


@pytest.mark.parametrize("dtype", [f32, f64])
@pytest.mark.parametrize("scale", [0.05, 0.5, torch.tensor([0.01, 2.0, 0.3, 5.0])])
def test_random_walk_wrap_stays_on_unit_torus(dtype, scale):
    x = torch.rand(4, 3, 1000, generator=gen(4), dtype=dtype)
    x[:, :, :10] = 0.0
    x[:, :, 10:20] = torch.nextafter(torch.ones((), dtype=dtype), torch.zeros((), dtype=dtype))
    wrapped = GaussianRandomWalk(scale, wrap=True).propose(x, gen(5)).position
    plain = GaussianRandomWalk(scale, wrap=False).propose(x, gen(5)).position
    assert bool(((wrapped >= 0) & (wrapped < 1)).all())
    # the wrapped move is the plain move modulo 1 (up to rounding at the boundary)
    shift = (plain - wrapped).double()
    torch.testing.assert_close(shift, shift.round(), atol=1e-5, rtol=0)
    assert bool((shift.round() != 0).any())  # some moves did cross the boundary


# ---------------------------------------------------------------------------------------------
# ExponentialPerturbation
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("s1", "s2"), [(1 / 1024, 1 / 64), (1e-4, 0.1)])
def test_exponential_perturbation_offsets(s1, s2):
    n = 20_000
    x = torch.full((n, 2), 0.5, dtype=f64)  # no wrapping from the centre (s2 < 0.5)
    proposed = ExponentialPerturbation(s1, s2).propose(x, gen(6))
    assert torch.equal(proposed.log_correction, torch.zeros(n, dtype=f64))
    offset = proposed.position - x
    magnitude = offset.abs()
    assert bool((magnitude >= s1 * (1 - 1e-9)).all() & (magnitude <= s2 * (1 + 1e-9)).all())
    # log-uniform magnitude on [s1, s2]: the fraction along the log scale is U(0, 1)
    u = (magnitude.log() - math.log(s1)) / math.log(s2 / s1)
    assert abs(u.mean().item() - 0.5) < Z * math.sqrt(1 / 12 / u.numel())
    assert abs((u < 0.25).double().mean().item() - 0.25) < Z * math.sqrt(0.25 * 0.75 / u.numel())
    # symmetric signs, independent per coordinate
    positive = (offset > 0).double()
    assert abs(positive.mean().item() - 0.5) < Z * math.sqrt(0.25 / positive.numel())
    both = (positive[:, 0] * positive[:, 1]).mean().item()
    assert abs(both - 0.25) < Z * math.sqrt(0.25 * 0.75 / n)


@pytest.mark.parametrize("dtype", [f32, f64])
def test_exponential_perturbation_stays_on_unit_torus(dtype):
    one_minus = torch.nextafter(torch.ones((), dtype=dtype), torch.zeros((), dtype=dtype))
    x = torch.rand(5000, 2, generator=gen(7), dtype=dtype)
    x[:1000] = 0.0
    x[1000:2000] = one_minus
    x[2000:3000] = 1e-9
    y = ExponentialPerturbation().propose(x, gen(8)).position
    assert y.dtype == dtype
    assert bool(((y >= 0) & (y < 1)).all())
    # the circular distance moved is still within [s1, s2]
    d = (y - x).double().abs()
    circular = torch.minimum(d, 1 - d)
    tol = 1e-6 if dtype == f32 else 1e-12
    assert bool((circular >= 1 / 1024 - tol).all() & (circular <= 1 / 64 + tol).all())


def test_exponential_perturbation_validates():
    with pytest.raises(ValueError, match="s1 < s2"):
        ExponentialPerturbation(0.1, 0.01)
    with pytest.raises(ValueError, match="s1"):
        ExponentialPerturbation(0.0, 0.01)


# ---------------------------------------------------------------------------------------------
# wrap_unit
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, f32, f64])
def test_wrap_unit_never_returns_one(dtype):
    tiny = [-1e-9, -1e-30, -1e-45, -0.0, 0.0, 1.0, 2.0, -1.0, -2.0, 3.5, -3.5, 1e-9]
    x = torch.tensor(tiny, dtype=dtype)
    x = torch.cat(
        [
            x,
            -torch.rand(10_000, generator=gen(9)).to(dtype) * 1e-6,
            torch.randn(10_000, generator=gen(10)).to(dtype) * 10,
        ]
    )
    y = wrap_unit(x)
    assert y.dtype == dtype
    assert bool(((y >= 0) & (y < 1)).all()), y[(y < 0) | (y >= 1)]
    assert wrap_unit(torch.tensor([-1e-9], dtype=f32)).item() < 1.0


def test_wrap_unit_is_modulo_one():
    x = torch.linspace(-5, 5, 1001, dtype=f64)
    shift = x - wrap_unit(x)
    torch.testing.assert_close(shift, shift.round(), atol=1e-12, rtol=0)


# ---------------------------------------------------------------------------------------------
# Independence
# ---------------------------------------------------------------------------------------------


def test_independence_hastings_correction():
    mean, var = torch.tensor([0.5, -1.0], dtype=f64), torch.tensor([2.0, 0.5], dtype=f64)
    q = Gaussian(mean, var)

    def log_q(z):  # closed form, independent of Gaussian.log_prob
        return (-0.5 * ((z - mean) ** 2 / var + torch.log(2 * math.pi * var))).sum(1)

    x = 3 * torch.randn(500, 2, generator=gen(11), dtype=f64)
    proposed = Independence(q).propose(x, gen(12))
    y = proposed.position
    torch.testing.assert_close(proposed.log_correction, log_q(x) - log_q(y))
    assert torch.equal(proposed.component, torch.zeros(500, dtype=torch.long))
    assert not Independence(q).symmetric
    # the draw is q's own draw with the same generator, whatever x is
    torch.testing.assert_close(y, q.sample(500, generator=gen(12)))
    torch.testing.assert_close(Independence(q).propose(x + 100, gen(12)).position, y)


def test_independence_zero_density_is_rejected():
    q = Uniform(0.0, 1.0, event_shape=(2,))
    x = torch.tensor([[0.5, 0.5], [2.0, 0.5]], dtype=f64)
    proposed = Independence(q).propose(x, gen(13))
    assert proposed.log_correction[0].item() == 0.0
    # q(x) = 0: the move away can never be reversed, the Hastings ratio is 0
    assert proposed.log_correction[1].exp().item() == 0.0
    assert (proposed.log_correction[1] + 1e300).exp().item() == 0.0


@pytest.mark.parametrize("dtype", [f32, f64])
def test_independence_zero_density_correction_is_minus_inf(dtype):
    """log q(x) − log q(x') is −inf when q(x) = 0, as documented (not a finite stand-in)."""
    q = Uniform(0.0, 1.0, event_shape=(2,))
    x = torch.tensor([[2.0, 0.5], [-1.0, -1.0]], dtype=dtype)
    proposed = Independence(q).propose(x, gen(13))
    assert bool((proposed.log_correction == -math.inf).all()), proposed.log_correction


def test_independence_validation():
    q = Uniform(0.0, 1.0, event_shape=(2,))
    with pytest.raises(TypeError, match="sample"):
        Independence(from_log_prob(lambda z: z.sum(1)))
    with pytest.raises(ValueError, match="shape"):
        Independence(q).propose(torch.zeros(3, 5), gen())


class DropCorrection(Proposal):
    """Negative control: an asymmetric proposal whose Hastings correction is ignored."""

    def __init__(self, inner: Proposal):
        self.inner = inner

    def propose(self, x, generator):
        proposed = self.inner.propose(x, generator)
        return self._symmetric(proposed.position)


def moments_within_mcse(draws: torch.Tensor, mean: float, var: float) -> tuple[bool, dict]:
    """Mean and variance of ``draws [draws, chains, 1]`` within Z MCSE of the truth."""
    d = draws.double()
    est_mean = d.mean().item()
    mcse_mean = diagnostics.mcse_mean(d).item()
    squared = (d - mean) ** 2
    est_var = squared.mean().item()
    mcse_var = (squared.std() / diagnostics.ess(squared, "mean").sqrt()).item()
    report = {"mean": est_mean, "mcse_mean": mcse_mean, "var": est_var, "mcse_var": mcse_var}
    ok = abs(est_mean - mean) < Z * mcse_mean and abs(est_var - var) < Z * mcse_var
    return ok, report


class Normal1D:
    """N(mean, sd²) on ``[C, 1]`` in closed form (sample + log_prob), float64."""

    def __init__(self, mean, sd):
        self.mean, self.sd, self.event_shape = mean, sd, torch.Size([1])

    def sample(self, num, generator=None):
        return self.mean + self.sd * torch.randn(num, 1, generator=generator, dtype=f64)

    def log_prob(self, x):
        z = (x[:, 0] - self.mean) / self.sd
        return -0.5 * z**2 - math.log(self.sd) - 0.5 * math.log(2 * math.pi)


@pytest.mark.parametrize("correct", [True, False], ids=["hastings", "negative_control"])
def test_independence_mh_samples_gaussian(correct):
    mean, var = 1.0, 2.25
    target = Normal1D(mean, math.sqrt(var))
    proposal = Independence(Normal1D(0.0, 2.0))
    proposal = proposal if correct else DropCorrection(proposal)
    x0 = target.sample(256, generator=gen(14))  # exact start: no burn-in needed
    chains = sample(target, MH(proposal=proposal), x0, num_samples=100, seed=15, progress=False)
    ok, report = moments_within_mcse(chains.samples, mean, var)
    assert 0.3 < chains.info["accept_prob"].mean().item() < 0.95
    # Without the correction the chain samples p·q ∝ N(0.64, 1.44): the check must fail.
    assert ok is correct, report


# ---------------------------------------------------------------------------------------------
# Mixture
# ---------------------------------------------------------------------------------------------


def test_mixture_component_frequencies():
    probs = [0.2, 0.5, 0.3]
    kernels = [GaussianRandomWalk(0.1), GaussianRandomWalk(1.0), ExponentialPerturbation()]
    n = 40_000
    proposed = Mixture(kernels, probs).propose(torch.rand(n, 2, generator=gen(16)), gen(17))
    assert proposed.component.dtype == torch.long and proposed.component.shape == (n,)
    counts = torch.bincount(proposed.component, minlength=3).double() / n
    for k, p in enumerate(probs):
        assert abs(counts[k].item() - p) < Z * math.sqrt(p * (1 - p) / n), (k, counts)
    # a probability-one component is always chosen, a zero one never
    only = Mixture(kernels, [0.0, 1.0, 0.0]).propose(torch.rand(1000, 2), gen(18)).component
    assert bool((only == 1).all())


class CountingWalk(GaussianRandomWalk):
    """Records the number of chains each call proposes for."""

    def __init__(self, scale):
        super().__init__(scale)
        self.calls = []

    def propose(self, x, generator):
        self.calls.append(x.shape[0])
        return super().propose(x, generator)


def test_mixture_components_propose_only_for_their_chains():
    kernels = [CountingWalk(0.1), CountingWalk(1.0)]
    proposed = Mixture(kernels, [0.3, 0.7]).propose(torch.zeros(1000, 2, dtype=f64), gen(24))
    counts = torch.bincount(proposed.component, minlength=2).tolist()
    assert [k.calls for k in kernels] == [[counts[0]], [counts[1]]]
    never = CountingWalk(0.1)
    Mixture([never, CountingWalk(1.0)], [0.0, 1.0]).propose(torch.zeros(10, 2), gen(25))
    assert never.calls == []
    with pytest.raises(ValueError, match="per-chain parameters"):
        Mixture([GaussianRandomWalk(torch.ones(10)), ExponentialPerturbation()], [0.5, 0.5])


class FarAway:
    """An independence distribution centred at 100 on any event shape."""

    def __init__(self, event_shape):
        self.event_shape = torch.Size(event_shape)

    def sample(self, num, generator=None):
        return 100 + torch.randn((num, *self.event_shape), generator=generator, dtype=f64)

    def log_prob(self, x):
        return -0.5 * ((x - 100) ** 2).reshape(x.shape[0], -1).sum(1)


@pytest.mark.parametrize("event_shape", [(2,), (1, 4, 4), ()], ids=["2", "1x4x4", "scalar"])
def test_mixture_component_matches_kernel(event_shape):
    """Component 0 (a tiny random walk) stays near x; component 1 (independence at 100)
    jumps far away and carries its own Hastings correction."""
    n = 2000
    far = FarAway(event_shape)
    mixture = Mixture([GaussianRandomWalk(1e-3), Independence(far)], [0.4, 0.6])
    x = torch.randn((n, *event_shape), generator=gen(19), dtype=f64)
    proposed = mixture.propose(x, gen(20))
    assert proposed.position.shape == x.shape
    moved = (proposed.position - x).reshape(n, -1).abs()
    component = proposed.component
    assert bool((moved[component == 0] < 0.1).all())
    assert bool((moved[component == 1] > 50).all())
    assert 0 < int((component == 0).sum()) < n
    expected = torch.where(
        component == 1, far.log_prob(x) - far.log_prob(proposed.position), torch.zeros(n, dtype=f64)
    )
    torch.testing.assert_close(proposed.log_correction, expected)
    assert not mixture.symmetric
    assert Mixture([GaussianRandomWalk(0.1), ExponentialPerturbation()], [0.5, 0.5]).symmetric


def test_mh_reports_mixture_component():
    mixture = Mixture([GaussianRandomWalk(0.1), GaussianRandomWalk(1.0)], [0.25, 0.75])
    x0 = torch.zeros(200, 2, dtype=f64)
    chains = sample(
        from_log_prob(lambda x: -0.5 * x.square().sum(1)),
        MH(proposal=mixture),
        x0,
        num_samples=20,
        seed=21,
        progress=False,
    )
    component = chains.info["proposal_component"]
    assert component.shape == (20, 200) and set(component.unique().tolist()) == {0, 1}
    frac = (component == 1).double().mean().item()
    assert abs(frac - 0.75) < Z * math.sqrt(0.75 * 0.25 / component.numel())


# ---------------------------------------------------------------------------------------------
# Invariance on the unit square (PSSMLT-style kernels), with a negative control
# ---------------------------------------------------------------------------------------------

# A smooth bump truncated to [0, 1)²: p(u) ∝ exp(−Σᵢ (uᵢ − cᵢ)² / (2 sᵢ²)).
CENTRE, WIDTH = (0.35, 0.6), (0.2, 0.25)
GRID = 6  # GRID × GRID cells


def bump_log_prob(u: torch.Tensor) -> torch.Tensor:
    c = torch.tensor(CENTRE, dtype=u.dtype)
    s = torch.tensor(WIDTH, dtype=u.dtype)
    return -0.5 * (((u - c) / s) ** 2).sum(1)


def normal_cdf(z):
    return 0.5 * (1 + math.erf(z / math.sqrt(2)))


def cell_probabilities() -> torch.Tensor:
    """Exact probabilities of the GRID × GRID cells under the normalised bump: [GRID²]."""
    edges = [i / GRID for i in range(GRID + 1)]
    marginals = []
    for c, s in zip(CENTRE, WIDTH, strict=True):
        cdf = [normal_cdf((e - c) / s) for e in edges]
        mass = torch.tensor([b - a for a, b in zip(cdf[:-1], cdf[1:], strict=True)], dtype=f64)
        marginals.append(mass / mass.sum())
    return (marginals[0][:, None] * marginals[1][None, :]).reshape(-1)


def exact_bump_draws(num: int, generator: torch.Generator) -> torch.Tensor:
    """Rejection sampling from the uniform square (the bump's maximum is 1)."""
    out = []
    while sum(len(o) for o in out) < num:
        u = torch.rand(4 * num, 2, generator=generator, dtype=f64)
        keep = torch.rand(4 * num, generator=generator, dtype=f64) < bump_log_prob(u).exp()
        out.append(u[keep])
    return torch.cat(out)[:num]


def cell_index(u: torch.Tensor) -> torch.Tensor:
    ij = (u * GRID).long().clamp(0, GRID - 1)
    return ij[..., 0] * GRID + ij[..., 1]


class DriftWalk(Proposal):
    """Negative control: a wrapped random walk with a drift, wrongly declared symmetric
    (q(x'|x) ≠ q(x|x'), Hastings correction left at 0)."""

    def __init__(self, drift=(0.15, 0.0), scale=0.05):
        self.drift, self.scale = torch.tensor(drift), scale

    def propose(self, x, generator):
        noise = torch.randn(x.shape, generator=generator, dtype=x.dtype)
        return self._symmetric(wrap_unit(x + self.drift.to(x) + self.scale * noise))


def pssmlt_mixture():
    return Mixture(
        [Independence(Uniform(low=0.0, high=1.0, event_shape=(2,))), ExponentialPerturbation()],
        [0.3, 0.7],
    )


PROPOSALS = {
    "pssmlt_mixture": pssmlt_mixture,
    "wrapped_gaussian": lambda: GaussianRandomWalk(0.15, wrap=True),
    "pssmlt_plus_wrapped_gaussian": lambda: Mixture(
        [
            Independence(Uniform(low=0.0, high=1.0, event_shape=(2,))),
            ExponentialPerturbation(),
            GaussianRandomWalk(0.1, wrap=True),
        ],
        [0.2, 0.5, 0.3],
    ),
}
NUM_CHAINS, NUM_STEPS = 4096, 32


def invariance_check(proposal: Proposal, seed: int) -> tuple[bool, dict]:
    """Start NUM_CHAINS independent chains at exact draws of the bump, run MH, and compare
    cell frequencies with the exact cell probabilities.

    Two statistics, both calibrated by Monte Carlo standard errors:
    - Pearson X² of the final states: the chains are independent and, if the kernel leaves
      the bump invariant, exactly bump-distributed at every step, so the counts are exactly
      multinomial(NUM_CHAINS, p) (ESS = NUM_CHAINS) and X² ~ χ²(GRID² − 1).
    - Over all stored draws (autocorrelated): per-cell z = (f − p) / MCSE, with the MCSE of
      the cell indicator from ``diagnostics.mcse_mean`` (ESS-aware); Σ z² is compared with a
      χ²(GRID²) quantile (the sum constraint only makes it smaller).
    Both thresholds are at a 1e-6 false-alarm level each.
    """
    g = gen(seed)
    x0 = exact_bump_draws(NUM_CHAINS, g)
    target = from_log_prob(bump_log_prob)
    chains = sample(
        target, MH(proposal=proposal), x0, num_samples=NUM_STEPS, seed=g, progress=False
    )
    draws = chains.samples
    assert bool(((draws >= 0) & (draws < 1)).all())
    p = cell_probabilities()
    cells = GRID * GRID

    final = torch.bincount(cell_index(draws[-1]), minlength=cells).double()
    expected = NUM_CHAINS * p
    pearson = ((final - expected) ** 2 / expected).sum().item()
    pearson_limit = chi2_quantile(1 - 1e-6, cells - 1)

    onehot = torch.nn.functional.one_hot(cell_index(draws), cells).double()  # [T, C, cells]
    freq = onehot.mean((0, 1))
    mcse = diagnostics.mcse_mean(onehot)
    z2 = (((freq - p) / mcse) ** 2).sum().item()
    z2_limit = chi2_quantile(1 - 1e-6, cells)

    moved = (draws[-1] != x0).any(1).double().mean().item()
    report = {
        "pearson": pearson,
        "pearson_limit": pearson_limit,
        "z2": z2,
        "z2_limit": z2_limit,
        "moved": moved,
        "accept": chains.info["accept_prob"].mean().item(),
    }
    return pearson < pearson_limit and z2 < z2_limit, report


@pytest.mark.parametrize("name", list(PROPOSALS))
def test_mh_invariance_on_unit_square(name):
    ok, report = invariance_check(PROPOSALS[name](), seed=22)
    assert report["moved"] > 0.9, report  # the chains really moved: the check has teeth
    assert ok, report


def test_mh_invariance_negative_control():
    """The same check must reject an asymmetric proposal treated as symmetric."""
    ok, report = invariance_check(DriftWalk(), seed=22)
    assert report["moved"] > 0.9, report
    assert not ok, report
    assert report["pearson"] > 3 * report["pearson_limit"], report


def test_cell_probabilities_match_exact_draws():
    """Sanity check of the reference itself: exact draws pass the Pearson test."""
    draws = exact_bump_draws(50_000, gen(23))
    p = cell_probabilities()
    counts = torch.bincount(cell_index(draws), minlength=GRID * GRID).double()
    pearson = ((counts - 50_000 * p) ** 2 / (50_000 * p)).sum().item()
    assert pearson < chi2_quantile(1 - 1e-6, GRID * GRID - 1)
    torch.testing.assert_close(p.sum(), torch.tensor(1.0, dtype=f64))
