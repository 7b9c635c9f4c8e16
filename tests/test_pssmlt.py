"""PSSMLT (genmcmc.render.pssmlt): the primary-sample target, Kelemen's mixture in detailed
balance on the unit cube, the bootstrap, expected-value splatting, the furnace and agreement
with the path tracer on a small scene — each statistical check with a negative control."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch
from scipy import stats

from genmcmc.render import (
    BOOTSTRAP_PER_CHAIN,
    ExpectedValueSplatter,
    PathTracer,
    PrimarySampleTarget,
    bootstrap,
    caustic,
    furnace,
    get_scene,
    gradient_mutations,
    large_step_component,
    large_steps,
    luminance,
    num_dims,
    pssmlt_proposal,
    pssmlt_sampler,
    render,
    render_pssmlt,
    smallpt,
)
from genmcmc.render import pssmlt as pssmlt_module
from genmcmc.samplers import HMC, MALA, MH, NUTS, Compose, Sampler, sample
from genmcmc.samplers.proposals import (
    ExponentialPerturbation,
    Independence,
    Mixture,
    Proposal,
    wrap_unit,
)
from genmcmc.targets import Uniform, from_log_prob

F64 = torch.float64


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


class CountingTracer(PathTracer):
    """A path tracer that counts the paths it traces."""

    traced = 0

    def __call__(self, u):
        self.traced += u.shape[0]
        return super().__call__(u)


def small_target(method="pt", max_depth=4, width=4, height=3) -> PrimarySampleTarget:
    return PrimarySampleTarget(CountingTracer(smallpt(), width, height, method, max_depth))


# ----------------------------------------------------------------------------- the target


def test_target_log_prob_is_log_luminance():
    target = small_target()
    u = torch.rand(4096, target.tracer.dim, generator=gen(0), dtype=F64)
    assert target.event_shape == (target.tracer.dim,)
    _, rgb = PathTracer(smallpt(), 4, 3, "pt", 4)(u)
    lp = target.log_prob(u)
    lum = luminance(rgb)
    assert bool((lum == 0).any()) and bool((lum > 0).any())  # both kinds of path occur
    assert bool(torch.isneginf(lp[lum == 0]).all())
    torch.testing.assert_close(lp[lum > 0], lum[lum > 0].log())


def test_target_memo_hits_only_the_unmodified_last_tensor():
    target = small_target()
    u = torch.rand(64, target.tracer.dim, generator=gen(1), dtype=F64)
    target.log_prob(u)
    assert target.tracer.traced == 64
    assert target.evaluate(u) is target.last and target.evaluate(u.detach()) is target.last
    assert target.tracer.traced == 64  # MH's proposal is not traced twice
    target.evaluate(u.clone())
    assert target.tracer.traced == 128  # another tensor: traced
    v = target.last.u
    v[0, 0] = 0.5  # written in place: the memo is stale
    assert target.evaluate(v).pos[0, 0] == 0.5 and target.tracer.traced == 192


def gradient_check(target: PrimarySampleTarget, score=None, seed: int = 0) -> dict:
    """``score(u)`` (default the target's) against central finite differences of
    ``log_prob`` along a random direction, on the rows where Ψ is smooth: lit paths whose
    difference quotients at h and h/8 agree to 1e-6 (a row whose path changes branch within
    h of u is not smooth there). Returns the fraction of smooth rows and the worst relative
    error on them."""
    g = gen(seed)
    u = 0.02 + 0.96 * torch.rand(400, target.tracer.dim, generator=g, dtype=F64)
    v = torch.randn(u.shape, generator=g, dtype=F64)

    def quotient(h):
        return (target.log_prob(u + h * v) - target.log_prob(u - h * v)) / (2 * h)

    coarse, fine = quotient(1e-5), quotient(1e-5 / 8)
    smooth = torch.isfinite(coarse) & torch.isfinite(fine)
    smooth &= (coarse - fine).abs() <= 1e-6 * (1 + fine.abs())
    directional = ((score or target.score)(u) * v).sum(-1)
    error = (directional - fine).abs() / (1 + fine.abs())
    return {"smooth": smooth.double().mean().item(), "error": error[smooth].max().item()}


@pytest.mark.parametrize(("scene", "method"), [("furnace", "pt_mis"), ("caustic", "pt_mis")])
def test_score_matches_finite_differences(scene, method):
    """∇ᵤ log I by autograd through Ψ equals the finite-difference derivative on smooth
    paths, to 1e-5 (the quotients' own error is ~1e-8); dark paths get a zero score."""
    target = PrimarySampleTarget(PathTracer(get_scene(scene), 8, 6, method, 4))
    report = gradient_check(target)
    assert report["smooth"] > 0.5 and report["error"] < 1e-5, report
    u = torch.rand(256, target.tracer.dim, generator=gen(1), dtype=F64)
    lp, score = target.log_prob_and_score(u)
    assert bool((score[~torch.isfinite(lp)] == 0).all()) and bool(torch.isfinite(score).all())
    assert target.score(u) is score  # memoised with the log density


def test_score_negative_control():
    """The gradient of I instead of log I fails the same check."""
    target = PrimarySampleTarget(PathTracer(caustic(), 8, 6, "pt_mis", 4))

    def wrong(u):
        lp, score = target.log_prob_and_score(u)
        return score * lp.exp().unsqueeze(-1).nan_to_num(0.0)

    report = gradient_check(target, wrong)
    assert report["error"] > 1e-2, report


def test_target_errors():
    with pytest.raises(TypeError, match="PathTracer"):
        PrimarySampleTarget(smallpt())
    target = small_target()
    with pytest.raises(ValueError, match=r"u must lie in \[0, 1\]"):
        target.log_prob(torch.full((2, target.tracer.dim), 1.5, dtype=F64))


# ----------------------------------------------------------------------------- the proposal


def test_pssmlt_proposal_is_kelemens_mixture():
    proposal = pssmlt_proposal(7)
    assert isinstance(proposal, Mixture) and proposal.probs == [0.3, 0.7]
    large, small = proposal.proposals
    assert large.distribution.event_shape == (7,)
    assert isinstance(small, ExponentialPerturbation)
    assert (small.s1, small.s2) == (1 / 1024, 1 / 64)
    gaussian = pssmlt_proposal(3, large_step_prob=0.1, small_step="gaussian", sigma=0.02)
    assert gaussian.probs == [0.1, 0.9] and gaussian.proposals[1].scale == 0.02
    assert gaussian.proposals[1].wrap
    with pytest.raises(ValueError, match="small_step must be one of"):
        pssmlt_proposal(3, small_step="lazy")
    with pytest.raises(ValueError, match="dim"):
        pssmlt_proposal(0)
    with pytest.raises(ValueError, match="probability"):
        pssmlt_proposal(3, large_step_prob=1.5)


# Detailed balance, directly: start chains at exact draws of a known density on [0, 1), take
# one MH step and count the moves between bins. Detailed balance says the expected flow
# π_i P_ij equals π_j P_ji, so N_ij − N_ji has mean 0 and variance E[N_ij + N_ji] (the
# counts are multinomial with small cell probabilities): Σ_{i<j} (N_ij − N_ji)² / (N_ij + N_ji)
# is χ² with one degree of freedom per pair of bins that exchanged chains.
BINS = 16


def toy_log_prob(u):  # a bump plus a ripple, p(u) ∝ exp(2 sin(2πu) − 8 (u − .4)²)
    u = u[:, 0]
    return 2 * torch.sin(2 * math.pi * u) - 8 * (u - 0.4) ** 2


def exact_toy_draws(num: int, generator) -> torch.Tensor:
    """Rejection sampling from the uniform (log p ≤ 2)."""
    out, have = [], 0
    while have < num:
        u = torch.rand(4 * num, 1, generator=generator, dtype=F64)
        keep = torch.rand(4 * num, generator=generator, dtype=F64).log() < toy_log_prob(u) - 2
        out.append(u[keep])
        have += out[-1].shape[0]
    return torch.cat(out)[:num]


class OneSidedPerturbation(Proposal):
    """Negative control: Kelemen's perturbation whose sign is always +, declared symmetric."""

    def propose(self, x, generator):
        u = torch.rand(x.shape, generator=generator, dtype=x.dtype)
        offset = (1 / 64) * torch.exp(-math.log(16) * u)
        return self._symmetric(wrap_unit(x + offset))


def flow_statistic(proposal: Proposal, seed: int, num_chains: int = 400_000) -> dict:
    g = gen(seed)
    x0 = exact_toy_draws(num_chains, g)
    chains = sample(
        from_log_prob(toy_log_prob), MH(proposal=proposal), x0, 1, seed=g, progress=False
    )
    start = (x0[:, 0] * BINS).long()
    end = (chains.samples[0, :, 0] * BINS).long()
    counts = torch.zeros(BINS * BINS, dtype=F64).index_add_(
        0, start * BINS + end, torch.ones(num_chains, dtype=F64)
    )
    counts = counts.view(BINS, BINS)
    upper = torch.triu(torch.ones(BINS, BINS, dtype=torch.bool), diagonal=1)
    n_ij, n_ji = counts[upper], counts.T[upper]
    pairs = (n_ij + n_ji) > 0
    chi2 = ((n_ij - n_ji)[pairs] ** 2 / (n_ij + n_ji)[pairs]).sum().item()
    df = int(pairs.sum())
    return {
        "chi2": chi2,
        "limit": stats.chi2.ppf(1 - 1e-4, df),
        "df": df,
        "moved": (start != end).double().mean().item(),
        "accept": chains.info["accept_prob"].mean().item(),
    }


@pytest.mark.parametrize("small_step", ["kelemen", "gaussian"])
def test_pssmlt_proposal_satisfies_detailed_balance(small_step):
    report = flow_statistic(pssmlt_proposal(1, small_step=small_step), seed=3)
    assert report["moved"] > 0.1 and report["df"] > 40, report  # many chains crossed bins
    assert report["chi2"] < report["limit"], report


def test_detailed_balance_negative_control():
    proposal = Mixture([pssmlt_proposal(1).proposals[0], OneSidedPerturbation()], [0.3, 0.7])
    report = flow_statistic(proposal, seed=3)
    assert report["moved"] > 0.1, report
    assert report["chi2"] > 3 * report["limit"], report


# ----------------------------------------------------------------------------- bootstrap


def test_bootstrap_normalisation_and_starts():
    """b̂ and its standard error are the traced paths' mean and sem; the streaming resampling
    picks every start among them with probability ∝ luminance (z-tests on the brightest)."""
    target = small_target()
    num, chains = 3000, 50_000
    seen = []
    boot = bootstrap(
        target, num, chains, gen(4), batch_paths=1024, on_batch=lambda i, e: seen.append(e)
    )
    assert [e.u.shape[0] for e in seen] == [1024, 1024, 952]
    u = torch.cat([e.u for e in seen])
    lum = torch.cat([e.luminance for e in seen])
    torch.testing.assert_close(boot.normalization, lum.mean())
    torch.testing.assert_close(boot.stderr, lum.std() / math.sqrt(num))
    assert boot.num_paths == num and boot.starts.shape == (chains, target.tracer.dim)
    index = torch.cdist(boot.starts, u).argmin(1)
    torch.testing.assert_close(boot.starts, u[index], rtol=0, atol=0)
    counts = torch.bincount(index, minlength=num).double()
    p = lum / lum.sum()
    assert counts[p == 0].sum() == 0
    top = p.argsort(descending=True)[:20]  # the brightest paths: enough draws for a z-test
    z = (counts[top] - chains * p[top]) / (chains * p[top] * (1 - p[top])).sqrt()
    assert z.abs().max() < 4.5, z
    # Each batch's share of the starts is its share of the luminance.
    batch_of = torch.div(index, 1024, rounding_mode="floor")
    share = torch.stack([lum[k * 1024 : (k + 1) * 1024].sum() for k in range(3)]) / lum.sum()
    freq = torch.bincount(batch_of, minlength=3).double() / chains
    assert ((freq - share).abs() < 4.5 * (share * (1 - share) / chains).sqrt()).all()


def test_bootstrap_time_limit():
    target = small_target()
    boot = bootstrap(target, 1 << 20, 4, gen(0), batch_paths=256, time_limit_s=1e-9)
    assert boot.num_paths == 256  # one batch, then the limit


def test_bootstrap_without_light_is_an_error():
    dark = furnace(emission=0.0)
    target = PrimarySampleTarget(PathTracer(dark, 2, 2, "pt", 2))
    with pytest.raises(ValueError, match="none of the 100 bootstrap paths carries light"):
        bootstrap(target, 100, 4, gen(0))


# ----------------------------------------------------------------------------- splatting


class FixedProposal(Proposal):
    def __init__(self, y):
        self.y = y

    def propose(self, x, generator):
        return self._symmetric(self.y.clone())


@pytest.mark.parametrize("k", [0.0, 0.5])
def test_expected_value_splat_of_one_step(k):
    target = small_target()
    dim = target.tracer.dim
    pool = torch.rand(4096, dim, generator=gen(5), dtype=F64)
    ev = target.evaluate(pool)
    light = ev.luminance > 0
    x, y = pool[light][:8], torch.cat([pool[light][8:14], pool[~light][:2]])
    splatter = ExpectedValueSplatter(target, k=k, large_step=None)
    splatter.start(x)
    sample(target, MH(proposal=FixedProposal(y)), x, 1, seed=0, progress=False, callback=splatter)
    fx, fy = target.evaluate(x), target.evaluate(y)
    a = (fy.luminance / fx.luminance).clamp(max=1)
    assert bool((a[-2:] == 0).all())  # the two dark proposals are rejected
    expected = torch.zeros(12, 3, dtype=F64)
    pixel = pssmlt_module.pixel_index
    expected.index_add_(0, pixel(fx.pos, 4, 3), fx.rgb * ((1 - a) / (fx.luminance + k))[:, None])
    w_y = torch.where(a > 0, a / (fy.luminance + k).clamp(min=1e-300), 0.0)
    expected.index_add_(0, pixel(fy.pos, 4, 3), fy.rgb * w_y[:, None])
    torch.testing.assert_close(splatter.chain_splat, expected)
    assert splatter.num_steps == 1 and splatter.num_large.item() == 0
    torch.testing.assert_close(splatter.accept_sum, a.sum())
    torch.testing.assert_close(splatter.image(2.0), (expected * 2.0 * 12 / 8).view(3, 4, 3))
    # Uniform samples: weight k / (I + k), normalised by their number.
    splatter.add_uniform(ev.pos, ev.rgb, ev.luminance)
    if k == 0:
        assert splatter.uniform_splat is None  # plain PSSMLT: the chains alone
        return
    uniform = torch.zeros(12, 3, dtype=F64)
    uniform.index_add_(0, pixel(ev.pos, 4, 3), ev.rgb * (k / (ev.luminance + k))[:, None])
    image = expected * 2.0 / 8 + uniform / 4096
    torch.testing.assert_close(splatter.image(2.0), (image * 12).view(3, 4, 3))


def test_splatter_time_limit_and_errors():
    target = small_target()
    x = bootstrap(target, 1024, 4, gen(6)).starts
    splatter = ExpectedValueSplatter(target, time_limit_s=1e-9)
    splatter.start(x)
    time.sleep(0.01)
    proposal = pssmlt_proposal(target.tracer.dim)
    chains = sample(target, MH(proposal=proposal), x, 50, seed=0, progress=False, callback=splatter)
    assert chains.num_steps == 1 and splatter.num_steps == 1
    with pytest.raises(ValueError, match="time_limit_s must be a finite number > 0; got 0"):
        ExpectedValueSplatter(target, time_limit_s=0)
    with pytest.raises(ValueError, match="k must be a finite number >= 0"):
        ExpectedValueSplatter(target, k=-1.0)
    with pytest.raises(RuntimeError, match="start"):
        ExpectedValueSplatter(target)(0, None, None)
    pool = torch.rand(256, target.tracer.dim, generator=gen(7), dtype=F64)
    dark = pool[target.evaluate(pool).luminance == 0][:1]
    with pytest.raises(ValueError, match="light-carrying"):
        ExpectedValueSplatter(target).start(dark)


def test_large_step_component():
    assert large_step_component(pssmlt_proposal(3)) == 0
    swapped = Mixture(pssmlt_proposal(3).proposals[::-1], [0.7, 0.3])
    assert large_step_component(swapped) == 1
    assert large_step_component(pssmlt_proposal(3).proposals[0]) == 0
    assert large_step_component(ExponentialPerturbation()) is None
    other_box = Independence(Uniform(0.0, 2.0, event_shape=3))
    assert large_step_component(Mixture([other_box, ExponentialPerturbation()], [0.5, 0.5])) is None


def test_small_steps_alone_leave_b_to_the_bootstrap():
    result = render_pssmlt(
        smallpt(),
        4,
        3,
        64,
        "pt",
        3,
        sampler=MH(proposal=ExponentialPerturbation()),
        num_chains=256,
        num_bootstrap=2048,
        seed=7,
    )
    torch.testing.assert_close(result.normalization, result.bootstrap_normalization)
    assert math.isnan(result.large_step_acceptance)


def test_render_pssmlt_errors():
    scene = smallpt()
    with pytest.raises(TypeError, match="mh"):
        render_pssmlt(scene, 2, 2, 1, "pt", 2, sampler=object())
    with pytest.raises(ValueError, match="small_step must be one of"):
        render_pssmlt(scene, 2, 2, 1, "pt", 2, proposal_options={"small_step": "lazy"})
    with pytest.raises(ValueError, match="mutation must be one of"):
        render_pssmlt(scene, 2, 2, 1, "pt", 2, mutation="langevin")
    with pytest.raises(ValueError, match="not both"):
        render_pssmlt(scene, 2, 2, 1, "pt", 2, mutation="mala", sampler=MH())
    with pytest.raises(ValueError, match="needs wrap=True"):
        render_pssmlt(scene, 2, 2, 1, "pt", 2, sampler=MALA())
    with pytest.raises(TypeError, match="mh, mala or hmc"):
        render_pssmlt(scene, 2, 2, 1, "pt", 2, sampler=Compose([MH(), NUTS()]))
    with pytest.raises(ValueError, match="bootstrap_fraction"):
        render_pssmlt(scene, 2, 2, 1, "pt", 2, bootstrap_fraction=1.0)
    with pytest.raises(ValueError, match="time_limit_s"):
        render_pssmlt(scene, 2, 2, 1, "pt", 2, time_limit_s=0)


def test_pssmlt_sampler_gives_an_mh_without_proposal_kelemens_mixture():
    own = MH(proposal=ExponentialPerturbation())
    assert pssmlt_sampler(5, own) is own
    default = pssmlt_sampler(5, MH(scale=0.3), large_step_prob=0.2)
    assert default.scale == 0.3 and default.proposal.probs == [0.2, 0.8]
    assert default.proposal.proposals[0].distribution.event_shape == (5,)
    assert pssmlt_sampler(5).proposal.probs == [0.3, 0.7]


def test_pssmlt_sampler_for_gradient_mutations():
    """``mutation="mala"`` is a compose of the large step and a wrapped ``mala``; the large
    steps are that kernel's steps; a given compose gets Kelemen's mixture for its bare ``mh``."""
    sampler = pssmlt_sampler(5, mutation="mala", large_step_prob=0.2)
    assert isinstance(sampler, Compose) and sampler.weights == pytest.approx((0.2, 0.8))
    assert isinstance(sampler.kernels[1], MALA) and sampler.kernels[1].wrap
    mask, prob = large_steps(sampler)
    assert prob == pytest.approx(0.2)
    info = type("Info", (), {"kernel": torch.tensor([0, 0, 1])})()
    assert mask(info).tolist() == [True, True, False]
    filled = pssmlt_sampler(5, Compose([MH(), HMC(wrap=True)]))
    assert isinstance(filled.kernels[0].proposal, Mixture)
    assert large_steps(filled) == (None, 0.0)  # a mixture inside a compose is not told apart


def test_render_pssmlt_with_gradient_mutations_warms_up_then_splats():
    """The warm-up (unsplatted), then the continued chains: the furnace's radiance, the
    large steps recognised, and the same seed gives the same image."""
    kw = dict(mutation="mala", num_chains=128, num_bootstrap=2048, seed=3)
    a = render_pssmlt(furnace(), 4, 4, 128, "pt_mis", 2, **kw)
    b = render_pssmlt(furnace(), 4, 4, 128, "pt_mis", 2, **kw)
    torch.testing.assert_close(a.image, b.image, rtol=0, atol=0)
    assert a.num_mutations == 128 * 16 and 0 < a.large_step_acceptance <= 1
    assert abs(a.image.mean().item() / (1 - 0.5**3) - 1) < 0.02


def test_render_pssmlt_time_limit():
    """A budget spent by the first bootstrap batch still gives one step of every chain; the
    default bootstrap is BOOTSTRAP_PER_CHAIN paths per chain."""
    kw = dict(num_chains=64, batch_paths=512, seed=0)
    short = render_pssmlt(smallpt(), 4, 3, 1 << 20, "pt", 2, time_limit_s=1e-6, **kw)
    assert short.num_bootstrap == 512 and short.num_mutations == 64
    assert bool(torch.isfinite(short.image).all())
    full = render_pssmlt(smallpt(), 4, 3, 16, "pt", 2, **kw)
    assert full.num_bootstrap == BOOTSTRAP_PER_CHAIN * 64 and full.mutations_per_pixel == 16


def test_render_pssmlt_is_reproducible_and_records_acceptance():
    kw = dict(num_chains=256, num_bootstrap=2048, seed=7)
    a = render_pssmlt(smallpt(), 4, 3, 64, "pt_mis", 3, **kw)
    b = render_pssmlt(smallpt(), 4, 3, 64, "pt_mis", 3, **kw)
    torch.testing.assert_close(a.image, b.image, rtol=0, atol=0)
    assert a.num_mutations == 256 * 3 and a.mutations_per_pixel == 64
    assert 0 < a.large_step_acceptance < a.acceptance < 1


# ----------------------------------------------------------------------------- furnace


FURNACE_SIZE, FURNACE_DEPTH, FURNACE_CHAINS, BURN_IN, FURNACE_STEPS = 4, 16, 1024, 32, 24
FURNACE_Z = stats.t.isf(1e-4 / (2 * FURNACE_SIZE**2), df=FURNACE_CHAINS - 1)  # ≈ 4.5


class AlwaysRejected(Proposal):
    """Negative control: ``proposal``'s draws with Hastings correction −inf, so ``mh`` traces
    every proposal and rejects it."""

    def __init__(self, proposal: Proposal):
        self.proposal = proposal

    def propose(self, x, generator):
        draw = self.proposal.propose(x, generator)
        return draw._replace(log_correction=torch.full_like(draw.log_correction, -math.inf))


class PerChainSplats:
    """``sample()`` callback: runs ``splatter`` and keeps each chain's own expected-value splat
    weights per pixel, ``weight [C, W·H]`` (``1 − a`` at x, ``a`` at y)."""

    def __init__(self, splatter: ExpectedValueSplatter):
        self.splatter = splatter
        self.weight = torch.zeros(splatter.num_chains, splatter.width * splatter.height, dtype=F64)

    def __call__(self, step, state, info) -> bool:
        s, a = self.splatter, info.accept_prob
        for pos, weight in ((s.pos, 1 - a), (s.target.last.pos, a)):
            pixel = pssmlt_module.pixel_index(pos, s.width, s.height)
            self.weight.scatter_add_(1, pixel[:, None], weight[:, None])
        return s(step, state, info)


def furnace_check(
    method: str,
    proposal: Proposal | None = None,
    seed: int = 0,
    sampler: Sampler | None = None,
    depth: int = FURNACE_DEPTH,
) -> dict:
    """PSSMLT's chains alone (``k = 0``), all started at one primary sample, render the
    furnace: each pixel's error in standard errors of the mean of the independent chains.
    ``sampler`` (default ``mh`` with ``proposal``, default Kelemen's) runs with its
    parameters as given (no warm-up)."""
    tracer = PathTracer(furnace(), FURNACE_SIZE, FURNACE_SIZE, method, depth)
    target = PrimarySampleTarget(tracer)
    if sampler is None:
        sampler = MH(proposal=proposal or pssmlt_proposal(tracer.dim))
    g = gen(seed)
    x0 = torch.full((FURNACE_CHAINS, tracer.dim), 0.3, dtype=F64)  # pixel (1, 1), I = 74/64
    x = sample(target, sampler, x0, 1, thin=BURN_IN, seed=g, progress=False).samples[0]
    splatter = ExpectedValueSplatter(target, large_step=large_steps(sampler)[0])
    splatter.start(x)
    splats = PerChainSplats(splatter)
    sample(target, sampler, x, FURNACE_STEPS, seed=g, progress=False, callback=splats, store=False)
    exact = 1 - 0.5 ** (depth + 1)  # depth + 1 emitting vertices (17 by default)
    image = splatter.image(exact)[..., 0].flatten()  # grey, f/I = 1: b·W·H · weight / M
    per_chain = exact * FURNACE_SIZE**2 * splats.weight / FURNACE_STEPS  # [C, W·H]
    torch.testing.assert_close(per_chain.mean(0), image)
    sem = per_chain.std(0) / math.sqrt(FURNACE_CHAINS)
    return {
        "z": ((image - exact) / sem).abs().max().item(),
        "limit": FURNACE_Z,
        "rel_error": ((image - exact).abs().max() / exact).item(),
        "rel_sem": (sem.max() / exact).item(),
    }


@pytest.mark.parametrize("method", ["pt", "pt_mis"])
def test_furnace_chains_forget_their_start(method):
    """Radiance ``1 − 0.5^17`` in every pixel of the furnace (albedo .5, emission .5, depth 16),
    from 1024 chains that all start at one path in pixel (1, 1) of 4×4.

    Only the chains are checked, pixel by pixel: in the furnace ``f/I = 1``, so the image's
    mean is ``b̂`` whatever the chains do, and the uniform samples (``k > 0``) would fill the
    pixels that stuck chains miss. So ``k = 0``, the exact ``b``, and each pixel.

    Burn-in: ``I ∈ [63/64, 74/64]`` (roulette), and a large step ``y`` is accepted with
    probability ``≥ I(y) / max I``, so every step's law holds at least ``p_L · b / max I >
    0.259`` of the target (Doeblin): after 32 steps the chains are within total variation
    ``0.741^32 < 1e-4`` of it, and a pixel (1/16 of the image) is biased by less than 0.16%,
    under 0.05 standard errors. Tolerance: the chains are independent and equally distributed,
    so a pixel's error over the standard error of its 1024 per-chain values is ``t`` with 1023
    degrees of freedom (CLT); ``|z| < 4.5`` in all 16 pixels has a false alarm probability
    below 1e-4 (Bonferroni). The standard error is about 5% of a pixel (1% would take 25× the
    mutations), so chains that stay near their start show as a z of tens."""
    report = furnace_check(method)
    assert report["z"] < report["limit"], report


@pytest.mark.parametrize(
    "kernel",
    [
        "mala",
        pytest.param("hmc", marks=pytest.mark.slow),
        pytest.param("compose_mala", marks=pytest.mark.slow),
        pytest.param("compose_hmc", marks=pytest.mark.slow),
    ],
)
def test_furnace_with_gradient_mutations(kernel):
    """The same furnace check, chains again all started at one path, for the registry's
    ``mala`` and ``hmc`` on the unit torus alone (no large steps: their moves must carry the
    chains over the whole image) and mixed with Kelemen's large steps
    (:func:`gradient_mutations`). ``I`` is nearly constant here, so the drift is small and
    the small steps are a wrapped random walk of σ = √(2ε) = 0.2 per coordinate (ε = 0.02;
    ``hmc``: 2 leapfrog steps of 0.25): in 32 steps ≥ 1.1 per coordinate, so the chains
    forget their start; a sampler that never moves fails (the negative control below)."""
    depth = 8  # half the gradient's cost; paths of up to 9 vertices
    dim = num_dims(depth, "pt_mis")
    small = {
        "mala": MALA(step_size=0.02, wrap=True, adapt_mass_matrix=False),
        "hmc": HMC(step_size=0.25, num_steps=2, wrap=True, adapt_mass_matrix=False),
    }
    base = kernel.removeprefix("compose_")
    if kernel.startswith("compose"):
        options = {"num_steps": 2} if base == "hmc" else {}
        sampler = gradient_mutations(dim, base, step_size=small[base].step_size, **options)
        assert isinstance(sampler, Compose) and sampler.kernels[1].wrap
    else:
        sampler = small[base]
    report = furnace_check("pt_mis", sampler=sampler, depth=depth)
    assert report["z"] < report["limit"], report


def test_furnace_negative_control():
    """An ``mh`` that rejects every proposal keeps all chains on their start: pixel (1, 1)
    holds the whole image, 16× its radiance, the others nothing — the same check fails."""
    report = furnace_check("pt", AlwaysRejected(pssmlt_proposal(num_dims(FURNACE_DEPTH, "pt"))))
    assert report["z"] > report["limit"], report
    assert report["rel_error"] == pytest.approx(FURNACE_SIZE**2 - 1), report


# ----------------------------------------------------------------------------- vs the path tracer

WIDTH, HEIGHT, DEPTH, RUNS = 4, 3, 4, 16


def tempered(beta: float):
    """Negative control: a target ∝ I^beta while the splats still weigh by 1/I."""

    class Tempered(PrimarySampleTarget):
        def log_prob(self, u):
            lp = super().log_prob(u)
            return torch.where(torch.isfinite(lp), beta * lp, lp)

    return Tempered


@pytest.fixture(scope="module")
def path_traced():
    image, stderr = render(
        smallpt(), WIDTH, HEIGHT, 20_000, "pt", DEPTH, seed=1, return_stderr=True
    )
    return luminance(image), luminance(stderr)  # a sum of sds bounds the luminance's sd


def agreement(monkeypatch, path_traced, beta=None) -> dict:
    """PSSMLT's per-pixel luminance over RUNS independent renders against the path tracer:
    Σ z² over pixels, z = (mean − PT) / √(sem² + PT's stderr²). Each z² is about F(1, RUNS−1)
    (the sem has RUNS − 1 degrees of freedom); the limit is the 1 − 1e-4 quantile of a sum
    of independent ones, simulated."""
    if beta is not None:
        monkeypatch.setattr(pssmlt_module, "PrimarySampleTarget", tempered(beta))
    runs = torch.stack(
        [
            luminance(
                render_pssmlt(
                    smallpt(),
                    WIDTH,
                    HEIGHT,
                    2000,
                    "pt",
                    DEPTH,
                    num_chains=1024,
                    num_bootstrap=1 << 14,
                    seed=100 + s,
                ).image
            )
            for s in range(RUNS)
        ]
    )
    pt, pt_stderr = path_traced
    sem = runs.std(0) / math.sqrt(RUNS)
    z2 = ((runs.mean(0) - pt) ** 2 / (sem**2 + pt_stderr**2)).sum().item()
    rng = np.random.default_rng(0)
    null = rng.f(1, RUNS - 1, size=(100_000, pt.numel())).sum(1)
    return {"z2": z2, "limit": float(np.quantile(null, 1 - 1e-4))}


@pytest.mark.slow  # with its negative control: ~20 s of the fast tier's 5 min
def test_pssmlt_image_equals_path_tracing(monkeypatch, path_traced):
    report = agreement(monkeypatch, path_traced)
    assert report["z2"] < report["limit"], report


@pytest.mark.slow  # with its negative control: ~20 s of the fast tier's 5 min
def test_pssmlt_agreement_negative_control(monkeypatch, path_traced):
    report = agreement(monkeypatch, path_traced, beta=0.0)  # uniform on lit paths
    assert report["z2"] > report["limit"], report


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_pssmlt_on_cuda():
    result = render_pssmlt(
        furnace(),
        8,
        8,
        64,
        "pt_mis",
        4,
        num_chains=256,
        num_bootstrap=2048,
        seed=0,
        device="cuda",
    )
    assert result.image.device.type == "cuda"
    assert abs(result.image.mean().item() / (1 - 0.5**5) - 1) < 0.02
