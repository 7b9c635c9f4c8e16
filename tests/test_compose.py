"""The ``compose`` sampler: a random mixture or a cycle of registry kernels.

Statistics follow DESIGN.md's rules: many chains, fixed seeds, tolerances in Monte Carlo
standard errors (every statistic within ``Z_TOL``), and negative controls that must fail.
"""

from __future__ import annotations

import math
from collections import Counter

import pytest
import torch
from torch import Tensor

from genmcmc import diagnostics
from genmcmc.samplers import (
    HMC,
    MALA,
    MH,
    SAMPLERS,
    ULA,
    AnnealedLangevin,
    ChEES,
    Compose,
    Independence,
    build,
    sample,
)
from genmcmc.samplers.adaptation import slow_windows
from genmcmc.targets import Gaussian, from_score

F64 = torch.float64
Z_TOL = 4.0  # 5 statistics per check: a false alarm has probability < 4e-4 per check
INVARIANCE_CHAINS = 20_000


def t64(value) -> Tensor:
    return torch.as_tensor(value, dtype=F64)


def generator(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def gauss() -> Gaussian:
    """A correlated 2-D Gaussian (precision eigenvalues 0.44 and 1.39)."""
    return Gaussian(t64([0.5, -1.0]), t64([[1.0, 0.6], [0.6, 2.0]]))


def moment_z(x: Tensor, target: Gaussian) -> Tensor:
    """z of the means of ``x``, ``(x - mu)^2`` and ``(x_0 - mu_0)(x_1 - mu_1)`` over the iid
    rows of ``x [N, 2]`` against their exact values (mean, variances, covariance)."""
    mu, cov = target.mean, target.cov
    c = x - mu
    features = torch.stack([x[:, 0], x[:, 1], c[:, 0] ** 2, c[:, 1] ** 2, c[:, 0] * c[:, 1]], 1)
    exact = torch.stack([mu[0], mu[1], cov[0, 0], cov[1, 1], cov[0, 1]])
    return (features.mean(0) - exact) / (features.std(0) / math.sqrt(x.shape[0]))


class NoHastings(Independence):
    """An independence proposal that claims to be symmetric: it drops its Hastings
    correction (the bug of a negative control; MH then targets p·q, not p)."""

    def propose(self, x, generator):
        proposed = super().propose(x, generator)
        return proposed._replace(log_correction=torch.zeros_like(proposed.log_correction))


def big_steps() -> list:
    """mh, mala and hmc with deliberately large steps (acceptance ~0.3, 0.6, 0.9)."""
    return [MH(scale=2.0), MALA(step_size=1.2), HMC(step_size=1.0, num_steps=3)]


def invariance(sampler: Compose, steps: int, seed: int = 0) -> tuple[Tensor, object]:
    """Start INVARIANCE_CHAINS chains at exact draws, apply ``steps`` transitions; return the
    moment z-scores of the last states and the Chains."""
    target = gauss()
    x0 = target.sample(INVARIANCE_CHAINS, generator(seed))
    chains = sample(target, sampler, x0, steps, seed=seed + 1, progress=False)
    moved = (chains.samples[-1] != x0).any(1).double().mean()
    assert moved > 0.95, f"only {moved:.3f} of the chains moved: the check would be vacuous"
    return moment_z(chains.samples[-1], target), chains


# --- invariance from exact draws ------------------------------------------------------------


@pytest.mark.parametrize("order", ["random", "cycle"])
def test_one_step_invariance(order):
    """Exact draws stay exact draws through 6 transitions of mh + mala + hmc (every kernel
    runs and each accepts a real share of its proposals)."""
    z, chains = invariance(Compose(big_steps(), order=order), steps=6, seed=1)
    assert float(z.abs().max()) <= Z_TOL, f"{order} compose breaks invariance: z={z}"
    kernel, accepted = chains.info["kernel"], chains.info["accepted"]
    assert set(kernel[:, 0].tolist()) == {0, 1, 2}
    assert bool((kernel == kernel[:, :1]).all())  # one kernel per step for all chains
    for k in range(3):
        assert 0.2 < float(accepted[kernel == k].double().mean()) < 0.99, k


def test_invariance_detects_a_non_invariant_component_random():
    """Negative control: ULA with a large step (not invariant: it inflates the variance) in
    a random mixture with mh fails the same check."""
    z, chains = invariance(Compose([MH(scale=2.0), ULA(step_size=0.8)]), steps=6)
    assert 1 in chains.info["kernel"][:, 0].tolist()
    assert float(z.abs().max()) > Z_TOL, f"compose with ULA passed invariance: z={z}"


def test_invariance_detects_a_wrong_hastings_correction_cycle():
    """Negative control: an mh whose independence proposal drops its Hastings correction,
    cycled with a correct mala, fails the same check."""
    wrong = MH(proposal=NoHastings(Gaussian(t64([0.0, 0.0]), t64([9.0, 9.0]))))
    z, _ = invariance(Compose([MALA(step_size=1.2), wrong], order="cycle"), steps=8)
    assert float(z.abs().max()) > Z_TOL, f"compose with a wrong MH passed invariance: z={z}"


# --- convergence and warm-up ----------------------------------------------------------------


def test_converges_from_a_far_point_and_adapts_each_kernel():
    """All chains start at one far point; after warm-up the draws' means and variances are
    within 4 MCSE of the truth, and against a wrong target's (mean + 0.2 sd, variance x1.2)
    they are not. Each kernel was adapted on its own steps."""
    target = gauss()
    x0 = torch.full((100, 2), 8.0, dtype=F64)
    sampler = Compose([MH(), MALA()], weights=[0.5, 0.5])
    chains = sample(target, sampler, x0, 400, num_warmup=400, seed=3, progress=False)
    x, mu, sd = chains.samples, target.mean, target.variance.sqrt()
    squared = (x - mu) ** 2
    mean_z = (x.mean((0, 1)) - mu) / diagnostics.mcse_mean(x)
    var_z = (squared.mean((0, 1)) - target.variance) / diagnostics.mcse_mean(squared)
    assert float(torch.cat([mean_z, var_z]).abs().max()) <= Z_TOL, (mean_z, var_z)
    wrong_mean_z = (x.mean((0, 1)) - (mu + 0.2 * sd)) / diagnostics.mcse_mean(x)
    wrong_var_z = (squared.mean((0, 1)) - 1.2 * target.variance) / diagnostics.mcse_mean(squared)
    assert float(torch.cat([wrong_mean_z, wrong_var_z]).abs().min()) > Z_TOL
    mh, mala = chains.sampler.kernels
    assert mh.scale != 1.0 and mala.step_size != 0.01
    assert mala.inverse_mass_matrix is not None  # ~200 warm-up steps: Stan's windows ran
    assert type(chains.sampler) is Compose and chains.sampler.warmup_kernel is None


@pytest.mark.parametrize("order", ["random", "cycle"])
def test_each_adaptation_is_told_the_steps_it_gets(order):
    """The warm-up's kernel sequence is fixed up front and the warm-up steps follow it: each
    kernel's adaptation is built for, and fed, exactly its own steps."""
    target, num_warmup = gauss(), 120
    weights = [0.3, 0.7] if order == "random" else None
    sampler = Compose([MH(), MALA()], weights=weights, order=order)
    g = generator(0)
    state = sampler.init(torch.zeros(16, 2, dtype=F64), target)
    adaptation = sampler.adaptation(num_warmup, state, target, g)
    counts = [adaptation.schedule.count(k) for k in range(2)]
    assert min(counts) > 20 and sum(counts) == num_warmup
    if order == "cycle":
        assert adaptation.schedule == [i % 2 for i in range(num_warmup)]
    mh_adaptation, mala_adaptation = adaptation.adaptations
    assert mala_adaptation.windows == slow_windows(counts[1])
    running = adaptation.start(sampler)
    for i in range(num_warmup):
        state, info = running.step(state, target, g)
        assert int(info.kernel[0]) == adaptation.schedule[i]
        running = adaptation.update(running, state, info)
    assert mh_adaptation.dual.count == counts[0] and mala_adaptation.iteration == counts[1]
    frozen = adaptation.final(running)
    assert frozen.warmup_kernel is None and frozen.kernels[1].inverse_mass_matrix is not None


# --- continuation, costs, Info --------------------------------------------------------------


def mixed_kernels() -> list:
    """Kernels with every kind of State: (position, log_prob), (position, score), a private
    field (ChEES's iteration) and (position, log_prob, score)."""
    return [MH(scale=0.5), ULA(step_size=0.05), ChEES(step_size=0.3), MALA(step_size=0.1)]


@pytest.mark.parametrize("order", ["random", "cycle"])
def test_split_runs_equal_the_whole_run(order, tmp_path):
    """warm-up + 30 + 30 draws (also from a saved checkpoint) equal warm-up + 60 draws."""
    target, x0 = gauss(), torch.randn(6, 2, generator=generator(1), dtype=F64)
    sampler = Compose(mixed_kernels(), order=order)
    ran = []  # the kernel of every step, warm-up included
    whole = sample(
        target,
        sampler,
        x0,
        60,
        num_warmup=40,
        seed=2,
        progress=False,
        callback=lambda step, state, info: ran.append(int(info.kernel[0])),
    )
    first = sample(target, sampler, x0, 30, num_warmup=40, seed=2, progress=False)
    torch.save(first.checkpoint(), tmp_path / "run.pt")
    loaded = torch.load(tmp_path / "run.pt", weights_only=False)
    for start in (first, loaded):
        second = sample(target, None, start, 30, progress=False)
        assert torch.equal(torch.cat([first.samples, second.samples]), whole.samples)
        for key, value in whole.info.items():
            assert torch.equal(torch.cat([first.info[key], second.info[key]]), value), key
        assert second.state.step == whole.state.step == 100
        assert second.state.kernel_states == whole.state.kernel_states
    assert whole.state.kernel_states[2].iteration == ran.count(2) > 0  # ChEES's own counter
    if order == "cycle":
        assert ran == [t % 4 for t in range(100)]


class Counting(Gaussian):
    """``gauss()`` that counts its log_prob and score evaluations."""

    def __init__(self):
        reference = gauss()
        super().__init__(reference.mean, reference.cov)
        self.calls = Counter()

    def log_prob(self, x):
        self.calls["log_prob"] += 1
        return super().log_prob(x)

    def score(self, x):
        self.calls["score"] += 1
        return super().score(x)


@pytest.mark.parametrize(
    ("kernels", "per_step", "log_probs"),
    [
        # mh keeps no score: the mala after it evaluates one (1 + its own 1)
        ([MH(scale=0.5), MALA(step_size=0.1)], [0, 2, 0, 2, 0, 2], 6),
        # mala and hmc share position, log_prob and score: nothing is evaluated twice
        ([MALA(step_size=0.1), HMC(step_size=0.2, num_steps=3)], [1, 3, 1, 3, 1, 3], 12),
        # ula keeps no log_prob (the mh after it evaluates one, no gradient) and mh no score
        # (the ula after it evaluates one; the first ula has the score from init)
        ([ULA(step_size=0.05), MH(scale=0.5)], [1, 0, 2, 0, 2, 0], 6),
    ],
    ids=["mh-mala", "mala-hmc", "ula-mh"],
)
def test_num_grad_evals_counts_every_score_evaluation(kernels, per_step, log_probs):
    """In a cycle, Info's ``num_grad_evals`` per step is the kernel's plus a score its State
    lacked, and they add up to the score evaluations the target saw after ``init``; a
    log density is evaluated only where the State lacked it."""
    target, x0 = Counting(), torch.zeros(4, 2, dtype=F64)
    sampler = Compose(kernels, order="cycle")
    state = sampler.init(x0, target)
    target.calls.clear()
    g = generator(0)
    for t, expected in enumerate(per_step):
        state, info = sampler.step(state, target, g)
        assert info.num_grad_evals.tolist() == [expected] * 4, t
    assert target.calls == {"score": sum(per_step), "log_prob": log_probs}
    chains = sample(target, sampler, x0, 6, seed=0, progress=False)
    assert chains.num_grad_evals == sum(per_step)
    assert chains.info["num_grad_evals"][:, 0].tolist() == per_step


def test_num_grad_evals_include_warmup_probes_and_conversions():
    """With warm-up (mala's step-size heuristic probes) in a random mixture, ``Chains``
    counts exactly the score evaluations the target saw after ``init``."""
    target, x0 = Counting(), torch.zeros(8, 2, dtype=F64)
    sampler = Compose([MH(), MALA(), HMC(num_steps=2)])
    sampler.init(x0, target)
    init_scores = target.calls["score"]
    target.calls.clear()
    chains = sample(target, sampler, x0, 50, num_warmup=100, seed=4, progress=False)
    assert chains.num_grad_evals == target.calls["score"] - init_scores
    conversions = (chains.info["kernel"][1:, 0] > 0) & (chains.info["kernel"][:-1, 0] == 0)
    assert bool(conversions.any())  # a score was evaluated after an mh step


def test_warmup_again_from_a_state_without_a_score():
    """A run that ended on an mh step keeps no score; warming up again from it evaluates one
    for mala's adaptation, and counts it."""
    target, x0 = Counting(), torch.zeros(8, 2, dtype=F64)
    first = sample(target, Compose([MALA(), MH()], order="cycle"), x0, 4, seed=0, progress=False)
    assert first.state.score is None
    target.calls.clear()
    again = sample(target, None, first, 10, num_warmup=40, progress=False)
    assert again.num_grad_evals == target.calls["score"]
    assert again.sampler.kernels[0].step_size != first.sampler.kernels[0].step_size


def test_info_fields_and_shapes():
    target, x0 = gauss(), torch.zeros(5, 2, dtype=F64)
    chains = sample(target, Compose(big_steps()), x0, 30, num_warmup=10, seed=0, progress=False)
    assert set(chains.info) == {
        "kernel",
        "accept_prob",
        "accepted",
        "divergent",
        "num_nonfinite",
        "num_grad_evals",
    }
    for key, value in chains.info.items():
        assert value.shape == (30, 5), key
    info = chains.info
    assert info["kernel"].dtype == torch.long and info["num_grad_evals"].dtype == torch.long
    assert info["accepted"].dtype == torch.bool and info["divergent"].dtype == torch.bool
    assert bool(((info["accept_prob"] >= 0) & (info["accept_prob"] <= 1)).all())
    expected = torch.tensor([0, 1, 3])[info["kernel"]]  # mh 0, mala 1, hmc 3 (+1 after mh)
    after_mh = torch.cat([torch.zeros(1, 5, dtype=torch.bool), info["kernel"][:-1] == 0])
    assert torch.equal(info["num_grad_evals"], expected + (after_mh & (info["kernel"] > 0)))
    assert "accept_prob" in str(chains.summary())


def test_unadjusted_kernel_and_score_only_target():
    """ula in a mixture: ``adjusted`` is False (sample() checks for non-finite states),
    accept_prob is 1 and accepted means the chain moved; a score-only target works with
    score-only kernels."""
    sampler = Compose([ULA(step_size=0.05), ULA(step_size=0.1)])
    assert sampler.requires == {"score"} and not sampler.adjusted
    chains = sample(from_score(lambda x: -x), sampler, torch.zeros(4, 2), 5, progress=False)
    assert bool((chains.info["accept_prob"] == 1).all() & chains.info["accepted"].all())
    mixed = Compose([MH(), ULA()])
    assert mixed.requires == {"log_prob", "score"} and not mixed.adjusted
    assert Compose([MH(), HMC()]).adjusted
    with pytest.raises(TypeError, match="'mh' needs the target's log_prob"):
        sample(from_score(lambda x: -x), mixed, torch.zeros(4, 2), 5, progress=False)


def test_nested_compose_warms_up_and_continues():
    """A cycle of (a random mixture of mh and mala) and hmc: each level adapts its kernels."""
    target, x0 = gauss(), torch.randn(6, 2, generator=generator(1), dtype=F64)
    sampler = Compose([Compose([MH(), MALA()], weights=[1, 3]), HMC(num_steps=3)], order="cycle")
    whole = sample(target, sampler, x0, 20, num_warmup=60, seed=1, progress=False)
    first = sample(target, sampler, x0, 10, num_warmup=60, seed=1, progress=False)
    second = sample(target, None, first, 10, progress=False)
    assert torch.equal(torch.cat([first.samples, second.samples]), whole.samples)
    assert whole.params["kernels.0.kernels.1.step_size"] != 0.01
    assert whole.params["kernels.1.step_size"] != 0.1


# --- construction and errors ----------------------------------------------------------------


def test_build_and_params():
    sampler = build("compose", kernels=[MH(), MALA()], weights=[1, 3])
    assert type(sampler) is SAMPLERS["compose"] is Compose
    assert sampler.kernels == (MH(), MALA()) and sampler.weights == (0.25, 0.75)
    params = sampler.params()
    assert params["order"] == "random" and params["kernels.1.step_size"] == 0.01
    assert Compose([MH(), MALA()], order="cycle").weights is None


@pytest.mark.parametrize(
    ("params", "error", "match"),
    [
        ({"kernels": []}, ValueError, r"non-empty sequence of registry samplers.*got \[\]"),
        ({"kernels": MH()}, ValueError, "non-empty sequence"),
        ({"kernels": [MH(), "mala"]}, TypeError, r"kernels\[1\] must be a registry sampler"),
        (
            {"kernels": [MH(), AnnealedLangevin(initial_temperature=4.0)]},
            ValueError,
            r"kernels\[1\] is annealed_langevin.*time-inhomogeneous",
        ),
        ({"kernels": [MH(), MALA()], "weights": [1.0]}, ValueError, "2 numbers, one per kernel"),
        ({"kernels": [MH(), MALA()], "weights": [1.0, -0.5]}, ValueError, r"weights\[1\].*>= 0"),
        ({"kernels": [MH(), MALA()], "weights": [1.0, math.nan]}, ValueError, r"weights\[1\]"),
        ({"kernels": [MH(), MALA()], "weights": [0.0, 0.0]}, ValueError, "positive sum"),
        ({"kernels": [MH(), MALA()], "order": "shuffle"}, ValueError, "order must be one of"),
        (
            {"kernels": [MH(), MALA()], "weights": [0.5, 0.5], "order": "cycle"},
            ValueError,
            "order='cycle' runs the kernels in turn, so weights must be None",
        ),
    ],
    ids=[
        "empty",
        "not-a-sequence",
        "not-a-sampler",
        "annealed",
        "weights-length",
        "weights-negative",
        "weights-nan",
        "weights-zero-sum",
        "order",
        "cycle-weights",
    ],
)
def test_bad_input_is_named(params, error, match):
    with pytest.raises(error, match=match):
        build("compose", **params)


def test_zero_weight_kernel_never_runs():
    sampler = Compose([MH(), MALA(), HMC()], weights=[0.5, 0.5, 0.0])
    assert set(sampler.draw_kernels(2000, generator(0))) == {0, 1}
    assert set(Compose([MH(), MALA()], weights=[0, 1]).draw_kernels(100, generator(0))) == {1}
