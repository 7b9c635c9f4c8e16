"""``mala`` and ``hmc`` with ``wrap=True``: gradient samplers on the unit torus ``[0, 1)^d``.

The target is a product of von Mises laws ``p(u) ∝ exp(Σ κ_i cos 2π(u_i − μ_i))`` with two
means next to a face (0.02 and 0.97), so the law straddles the wrap and chains cross the
faces often. Its circular moments are known: ``E cos θ_i = I1(κ_i)/I0(κ_i)``,
``E cos 2θ_i = I2/I0 = 1 − 2 I1/(κ_i I0)`` and ``E sin θ_i = E sin 2θ_i = 0`` for
``θ_i = 2π(u_i − μ_i)``; the checks use ``cos θ, sin θ, cos 2θ`` per coordinate.

- Convergence: all chains start at one point far from μ and warm up with the default
  adaptation; the moments of the draws are within 4 MCSE (``genmcmc.diagnostics``), and the
  same run on a wrong target fails.
- One-step invariance: 20000 exact draws (NumPy's von Mises sampler), a few fixed-step
  transitions, z-scores of the moments from the independent final states. The steps are
  large enough that a large fraction of the moves cross a face. Negative controls that must
  fail: wrong targets (κ scaled, μ moved), and MALA whose Hastings ratio ignores the wrap —
  the Gaussian density of the minimum-image difference (the other images dropped, which
  matters at σ ≈ 0.3) or of the raw difference of wrapped positions.
- Zero density: a slab of ``-inf`` log_prob (score 0) is never entered, nothing non-finite
  reaches the state, and the truncated law stays invariant.
- Errors: ``x0`` outside ``[0, 1]``; ``mala`` with ``wrap=True`` and a dense metric.

(Not a negative control: MALA's usual closed-form ratio of the *unwrapped* move, with the
result wrapped, is itself exact — it is MALA on the periodic lift of the target, which
commutes with integer shifts — so it cannot serve to show the wrap matters.)

Everything is float64 and single-threaded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import Tensor

import genmcmc
import genmcmc.samplers.mala as mala_module
from genmcmc import diagnostics
from genmcmc.samplers import HMC, MALA, build
from genmcmc.samplers.integrators import leapfrog
from genmcmc.samplers.metric import Metric
from genmcmc.samplers.proposals import wrap_unit
from genmcmc.targets import log_prob_and_score

F64 = torch.float64
TWO_PI = 2.0 * math.pi
Z_TOL = 4.0  # every statistic within 4 standard errors (9 statistics per check)
MU = (0.02, 0.97, 0.5)
KAPPA = (1.0, 1.0, 2.0)


def generator(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


class VonMises:
    """``p(u) ∝ exp(Σ κ_i cos 2π(u_i − μ_i))`` on ``[0, 1)^d``; ``slab=(a, b)`` sets the
    density of ``a ≤ u_0 ≤ b`` to zero (log_prob ``-inf``, score 0)."""

    def __init__(self, mu=MU, kappa=KAPPA, slab: tuple[float, float] | None = None):
        self.mu, self.kappa = torch.tensor(mu, dtype=F64), torch.tensor(kappa, dtype=F64)
        self.event_shape, self.slab = self.mu.shape, slab

    def outside_support(self, u: Tensor) -> Tensor:
        if self.slab is None:
            return torch.zeros(u.shape[:-1], dtype=torch.bool)
        return (u[..., 0] >= self.slab[0]) & (u[..., 0] <= self.slab[1])

    def log_prob(self, u: Tensor) -> Tensor:
        lp = (self.kappa * torch.cos(TWO_PI * (u - self.mu))).sum(-1)
        return torch.where(self.outside_support(u), -torch.inf, lp)

    def score(self, u: Tensor) -> Tensor:
        s = -TWO_PI * self.kappa * torch.sin(TWO_PI * (u - self.mu))
        return torch.where(self.outside_support(u)[..., None], 0.0, s)

    def sample(self, num: int, seed: int) -> Tensor:
        """Exact draws (NumPy's von Mises sampler; rejection from the slab)."""
        rng = np.random.default_rng(seed)
        draws = []
        while sum(len(d) for d in draws) < num:
            theta = rng.vonmises(0.0, self.kappa.numpy(), size=(num, len(self.mu)))
            u = wrap_unit(self.mu + torch.from_numpy(theta) / TWO_PI)
            draws.append(u[~self.outside_support(u)])
        return torch.cat(draws)[:num]


def statistics(u: Tensor, mu: Tensor) -> Tensor:
    """``[..., 3d]``: ``cos θ, sin θ, cos 2θ`` of ``θ = 2π(u − μ)`` per coordinate."""
    theta = TWO_PI * (u - mu)
    return torch.cat([theta.cos(), theta.sin(), (2 * theta).cos()], dim=-1)


def exact_moments() -> Tensor:
    k = torch.tensor(KAPPA, dtype=F64)
    a1 = torch.special.i1(k) / torch.special.i0(k)
    return torch.cat([a1, torch.zeros_like(k), 1.0 - 2.0 * a1 / k])


def crossed_a_face(old: Tensor, new: Tensor) -> Tensor:
    """``[C]``: the move ``old -> new`` (its minimum image) left ``[0, 1)`` in a coordinate."""
    d = new - old
    moved = old + d - torch.round(d)
    return ((moved < 0) | (moved >= 1)).any(-1)


# --- convergence from a far start ----------------------------------------------------------

CONVERGENCE = {"mala": {}, "hmc": {"num_steps": 5}}


def converged_z(name: str, target, seed: int) -> Tensor:
    """z-scores of the true moments from 100 chains started at ``μ + 0.45`` (one point)
    after 300 warm-up steps: 500 draws, MCSE from the multi-chain ESS (checked against the
    between-chain standard error)."""
    true = VonMises()
    start = wrap_unit(true.mu + 0.45).expand(100, -1).clone()
    sampler = build(name, wrap=True, **CONVERGENCE[name])
    chains = genmcmc.sample(target, sampler, start, 500, num_warmup=300, seed=seed, progress=False)
    draws = chains.samples
    assert bool(((draws >= 0) & (draws < 1)).all())
    crossed = crossed_a_face(draws[:-1], draws[1:]).double().mean()
    assert crossed > 0.05, f"only {crossed:.3f} of the moves crossed a face"
    values = statistics(draws, true.mu)
    mcse = diagnostics.mcse_mean(values)
    between = values.mean(0).std(0) / math.sqrt(values.shape[1])
    assert bool((mcse >= 0.75 * between).all()), "the ESS-based MCSE is too small"
    return (values.mean((0, 1)) - exact_moments()) / mcse


@pytest.mark.parametrize("name", list(CONVERGENCE))
def test_converges_from_a_far_start(name):
    """Moments within 4 MCSE after warm-up; the same run on a wrong target (κ x 1.3) fails."""
    z = converged_z(name, VonMises(), seed=0)
    assert z.abs().max() < Z_TOL, z
    z = converged_z(name, VonMises(kappa=[1.3 * k for k in KAPPA]), seed=0)
    assert z.abs().max() > Z_TOL, z


# --- invariance from exact draws -----------------------------------------------------------

NUM_EXACT = 20000
EXACT = VonMises().sample(NUM_EXACT, seed=0)
# MALA: per-chain step sizes 0.035..0.06 and a diagonal metric, so that σ = √(2ε Σ_ii)
# is 0.26..0.35 on the coordinates at a face (where the images ±1 matter).
MALA_STEP = torch.linspace(0.035, 0.06, NUM_EXACT, dtype=F64)
INVERSE_MASS = torch.tensor([1.0, 1.0, 0.5], dtype=F64)
INVARIANCE = {
    "mala": lambda: MALA(
        step_size=MALA_STEP, inverse_mass_matrix=INVERSE_MASS, wrap=True, adapt_step_size=False
    ),
    "hmc": lambda: HMC(
        step_size=0.12,
        num_steps=3,
        inverse_mass_matrix=INVERSE_MASS,
        wrap=True,
        adapt_step_size=False,
    ),
}


def invariance_z(sampler, target, num_steps: int = 5, seed: int = 1) -> tuple[Tensor, float]:
    """z-scores of the true moments after ``num_steps`` transitions from exact draws (the
    final states are independent), and the fraction of transitions that crossed a face."""
    gen = generator(seed)
    state = sampler.init(EXACT, target)
    crossed = 0.0
    for _ in range(num_steps):
        new, _ = sampler.step(state, target, gen)
        crossed += float(crossed_a_face(state.position, new.position).double().mean())
        state = new
    values = statistics(state.position, VonMises().mu)
    se = values.std(0) / math.sqrt(NUM_EXACT)
    return (values.mean(0) - exact_moments()) / se, crossed / num_steps


@pytest.mark.parametrize("name", list(INVARIANCE))
def test_one_step_invariance(name):
    """Exact draws stay exact (9 moments within 4 standard errors) while 25-80% of the
    transitions cross a face; wrong targets (κ x 1.3, μ + 0.03) fail."""
    sampler = INVARIANCE[name]()
    z, crossed = invariance_z(sampler, VonMises())
    assert crossed > 0.25, f"only {crossed:.3f} of the transitions crossed a face"
    assert z.abs().max() < Z_TOL, z
    for wrong in (VonMises(kappa=[1.3 * k for k in KAPPA]), VonMises(mu=[m + 0.03 for m in MU])):
        z, _ = invariance_z(sampler, wrong)
        assert z.abs().max() > Z_TOL, z


def minimum_image_only(difference: Tensor, variance) -> Tensor:
    d = difference - torch.round(difference)
    return -d.square() / (2 * variance)


def raw_difference(difference: Tensor, variance) -> Tensor:
    return -difference.square() / (2 * variance)


@pytest.mark.parametrize("kernel", [minimum_image_only, raw_difference])
def test_mala_ratio_that_ignores_the_wrap_fails(kernel, monkeypatch):
    """Negative control: MALA's proposal wrapped but its Hastings ratio taken with the plain
    Gaussian density (of the minimum-image difference, or of the raw difference of the
    wrapped positions) is not invariant: the same check fails."""
    monkeypatch.setattr(mala_module, "wrapped_normal_log_kernel", kernel)
    z, _ = invariance_z(INVARIANCE["mala"](), VonMises())
    assert z.abs().max() > Z_TOL, z


def test_wrapped_leapfrog_is_the_unwrapped_one_mod_1_and_reversible():
    """On a periodic target the wrapped leapfrog equals the unwrapped one taken mod 1, and
    forward, momentum flip, back returns to the start (to 1e-10)."""
    target = VonMises()
    x0 = EXACT[:200]
    p0 = torch.randn(x0.shape, generator=generator(3), dtype=F64)
    metric = Metric(INVERSE_MASS, "diag", x0)
    _, score = log_prob_and_score(target, x0)
    wrapped = leapfrog(target, x0, p0, score, 0.1, metric, 20, wrap=True)
    plain = leapfrog(target, x0, p0, score, 0.1, metric, 20)
    assert bool(((wrapped.position >= 0) & (wrapped.position < 1)).all())
    assert bool((plain.position.amax() > 1) | (plain.position.amin() < 0))
    gap = wrapped.position - plain.position
    torch.testing.assert_close(gap, torch.round(gap), rtol=0, atol=1e-10)
    torch.testing.assert_close(wrapped.momentum, plain.momentum, rtol=0, atol=1e-10)
    back = leapfrog(
        target, wrapped.position, -wrapped.momentum, wrapped.score, 0.1, metric, 20, wrap=True
    )
    gap = back.position - x0
    torch.testing.assert_close(gap - torch.round(gap), torch.zeros_like(gap), rtol=0, atol=1e-10)


# --- zero density --------------------------------------------------------------------------


def truncated_moments(target: VonMises) -> Tensor:
    """The moments with coordinate 0's law truncated to outside the slab (quadrature)."""
    moments = exact_moments()
    u = (torch.arange(200_000, dtype=F64) + 0.5) / 200_000
    weight = torch.exp(target.kappa[0] * torch.cos(TWO_PI * (u - target.mu[0])))
    weight = torch.where((u >= target.slab[0]) & (u <= target.slab[1]), 0.0, weight)
    theta = TWO_PI * (u - target.mu[0])
    d = len(MU)
    for i, f in enumerate((theta.cos(), theta.sin(), (2 * theta).cos())):
        moments[i * d] = (weight * f).sum() / weight.sum()
    return moments


@pytest.mark.parametrize("name", list(INVARIANCE))
def test_zero_density_region_is_rejected(name):
    """A slab 0.3 ≤ u_0 ≤ 0.7 of zero density (log_prob -inf, score 0): proposals into it
    (> 5% of them) are rejected, never counted as non-finite, the state stays finite and
    outside it, and the truncated law is invariant (moments within 4 standard errors)."""
    target = VonMises(slab=(0.3, 0.7))
    sampler = INVARIANCE[name]()
    gen = generator(4)
    state = sampler.init(target.sample(NUM_EXACT, seed=5), target)
    into_slab = 0.0  # proposals of acceptance exactly 0: those into the slab
    for _ in range(5):
        state, info = sampler.step(state, target, gen)
        for value in state:
            assert bool(torch.isfinite(value).all())
        assert not bool(target.outside_support(state.position).any())
        assert int(info.num_nonfinite.sum()) == 0
        into_slab += float((info.accept_prob == 0).double().mean())
    assert into_slab / 5 > 0.05
    values = statistics(state.position, target.mu)
    z = (values.mean(0) - truncated_moments(target)) / (values.std(0) / math.sqrt(NUM_EXACT))
    assert z.abs().max() < Z_TOL, z


# --- errors --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(INVARIANCE))
def test_x0_outside_the_unit_cube_is_an_error(name):
    x0 = EXACT[:4].clone()
    x0[2, 1] = 1.25
    with pytest.raises(ValueError, match=r"x0 must lie in \[0, 1\].*chains \[2\].*1\.25"):
        build(name, wrap=True).init(x0, VonMises())
    x0[2, 1] = 1.0  # the face itself is the point 0
    state = build(name, wrap=True).init(x0, VonMises())
    assert float(state.position[2, 1]) == 0.0


def test_mala_wrap_needs_a_diagonal_metric():
    with pytest.raises(ValueError, match=r"wrap=True needs metric='diag'.*metric='dense'"):
        MALA(wrap=True, metric="dense")
