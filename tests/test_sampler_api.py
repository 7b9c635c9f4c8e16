"""Contract tests of the sampler registry and the ``sample()`` driver (DESIGN.md, "Samplers").

Every registry sampler is run on tiny chains over several event shapes; the checks are about
the API (shapes, dtypes, seeding, purity, errors), not statistics — those live elsewhere.
"""

from __future__ import annotations

import csv
import math
import re

import pytest
import torch
from torch import nn

import genmcmc
from genmcmc.samplers import (
    HMC,
    MALA,
    MH,
    SAMPLERS,
    AnnealedLangevin,
    Chains,
    ExponentialPerturbation,
    GaussianRandomWalk,
    Mixture,
    build,
    sample,
)
from genmcmc.targets import Gaussian, from_log_prob, from_score

f32, f64 = torch.float32, torch.float64
CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(not CUDA, reason="CUDA is not available")

# ---------------------------------------------------------------------------------------------
# Sampler specs and small targets
# ---------------------------------------------------------------------------------------------

# key -> (registry name, parameters). annealed_langevin runs in both modes.
SPECS: dict[str, tuple[str, dict]] = {
    "mh": ("mh", {"scale": 0.2}),
    "ula": ("ula", {"step_size": 0.05}),
    "mala": ("mala", {"step_size": 0.05}),
    "annealed_tempered": (
        "annealed_langevin",
        {"step_size": 0.05, "num_levels": 3, "steps_per_level": 3, "initial_temperature": 4.0},
    ),
    "annealed_noise": (
        "annealed_langevin",
        {
            "step_size": 0.01,
            "num_levels": 3,
            "steps_per_level": 3,
            "sigma_max": 1.0,
            "sigma_min": 0.1,
        },
    ),
    "hmc": ("hmc", {"step_size": 0.2, "num_steps": 3}),
    "hmc_jitter": ("hmc", {"step_size": 0.2, "num_steps": 3, "jitter_num_steps": True}),
    "hmc_dense": ("hmc", {"step_size": 0.2, "num_steps": 3, "metric": "dense"}),
    "nuts": ("nuts", {"step_size": 0.2, "max_tree_depth": 4}),
    "chees": ("chees", {"step_size": 0.2, "trajectory_length": 0.6}),
    "compose": ("compose", {"kernels": (MH(scale=0.2), MALA(step_size=0.05))}),
}
KEYS = list(SPECS)
STEP_PARAM = {"mh": "scale"}  # the step-size-like parameter of each sampler
EVENT_SHAPES = [(2,), (1, 8, 8), ()]
EVENT_IDS = ["event2", "event1x8x8", "scalar"]
# Samplers that need a score while the default target below only has a log_prob (autograd).
SCORE_FROM_AUTOGRAD = ["ula", "mala", "annealed_tempered", "hmc", "nuts", "chees"]
# Samplers whose number of steps (and so of random draws) per transition is variable.
VARIABLE_LENGTH = ["nuts", "chees", "hmc_jitter"]
# Samplers whose warm-up starts with Stan's step-size heuristic (adaptation.step_size_heuristic).
HEURISTIC = {"mala", "hmc", "hmc_dense"}


def flat(x: torch.Tensor) -> torch.Tensor:
    return x.reshape(x.shape[0], -1)


class StdNormal:
    """N(0, I) on ``[C, *event]`` by its log density only (the score comes from autograd)."""

    def __init__(self, event_shape=(2,)):
        self.event_shape = torch.Size(event_shape)

    def log_prob(self, x):
        return -0.5 * flat(x).square().sum(1)


class NoisedStdNormal:
    """Noise-conditional target: N(0, I) convolved with N(0, σ² I); only ``score(x, sigma)``."""

    def __init__(self, event_shape=(2,)):
        self.event_shape = torch.Size(event_shape)

    def score(self, x, sigma):
        assert sigma.shape == x.shape[:1]
        return -x / (1.0 + sigma.reshape(sigma.shape + (1,) * (x.ndim - 1)) ** 2)


def make_sampler(key: str, **override):
    name, params = SPECS[key]
    return build(name, **{**params, **override})


def make_target(key: str, event_shape=(2,)):
    return NoisedStdNormal(event_shape) if key == "annealed_noise" else StdNormal(event_shape)


def make_x0(event_shape=(2,), chains=4, dtype=f64, device="cpu"):
    g = torch.Generator().manual_seed(1234)
    return (0.5 * torch.randn((chains, *event_shape), generator=g, dtype=dtype)).to(device)


def run(
    key,
    event_shape=(2,),
    *,
    chains=4,
    draws=6,
    warmup=4,
    thin=1,
    seed=0,
    dtype=f64,
    target=None,
    x0=None,
    sampler=None,
    **kwargs,
) -> Chains:
    target = make_target(key, event_shape) if target is None else target
    x0 = make_x0(event_shape, chains, dtype) if x0 is None else x0
    sampler = make_sampler(key) if sampler is None else sampler
    return sample(
        target,
        sampler,
        x0,
        num_samples=draws,
        num_warmup=warmup,
        thin=thin,
        seed=seed,
        progress=False,
        **kwargs,
    )


def assert_chains_equal(a: Chains, b: Chains) -> None:
    assert torch.equal(a.samples, b.samples)
    assert sorted(a.info) == sorted(b.info)
    for k in a.info:
        assert torch.equal(a.info[k], b.info[k]), k


# ---------------------------------------------------------------------------------------------
# Registry and parameter validation
# ---------------------------------------------------------------------------------------------


def test_registry_names():
    assert set(SAMPLERS) == {
        "mh",
        "ula",
        "mala",
        "annealed_langevin",
        "hmc",
        "nuts",
        "chees",
        "compose",
    }
    for name, cls in SAMPLERS.items():
        assert cls.name == name
        if name != "compose":  # compose requires what its kernels do
            assert cls.requires in ({"log_prob"}, {"score"})


def test_sample_is_exported_at_top_level():
    assert genmcmc.sample is sample
    assert genmcmc.build is build and genmcmc.SAMPLERS is SAMPLERS


@pytest.mark.parametrize("key", KEYS)
def test_build_returns_registry_class(key):
    name, _ = SPECS[key]
    sampler = make_sampler(key)
    assert type(sampler) is SAMPLERS[name]


def test_build_unknown_name_lists_names():
    with pytest.raises(ValueError, match="slice") as err:
        build("slice")
    for name in SAMPLERS:
        assert name in str(err.value)


@pytest.mark.parametrize("key", KEYS)
def test_build_unknown_parameter_named_and_valid_listed(key):
    name, params = SPECS[key]
    with pytest.raises(ValueError) as err:
        build(name, **params, stepsize=0.1)
    msg = str(err.value)
    assert "stepsize" in msg
    valid = {"mh": "scale", "compose": "kernels"}.get(name, "step_size")
    assert valid in msg


BAD_VALUES = [
    # (registry key, overriding parameters, parameter that must be named)
    *[
        (k, {STEP_PARAM.get(k, "step_size"): v}, STEP_PARAM.get(k, "step_size"))
        for k in ["mh", "ula", "mala", "annealed_tempered", "hmc", "nuts", "chees"]
        for v in (0.0, -0.1, math.nan, math.inf)
    ],
    *[
        (k, {STEP_PARAM.get(k, "step_size"): v}, STEP_PARAM.get(k, "step_size"))
        for k in ["mh", "ula", "mala", "hmc", "nuts"]
        for v in (
            torch.tensor([0.1, 0.0, 0.2]),
            torch.tensor([0.1, -1.0]),
            torch.tensor([0.1, math.nan]),
        )
    ],
    ("hmc", {"num_steps": 0}, "num_steps"),
    ("hmc", {"num_steps": -3}, "num_steps"),
    ("hmc", {"target_accept": 1.5}, "target_accept"),
    ("hmc", {"target_accept": -0.1}, "target_accept"),
    ("hmc", {"target_accept": math.nan}, "target_accept"),
    ("mala", {"target_accept": 1.01}, "target_accept"),
    ("mh", {"target_accept": 2.0}, "target_accept"),
    ("hmc", {"inverse_mass_matrix": torch.tensor([1.0, -1.0])}, "inverse_mass_matrix"),
    ("hmc", {"metric": "full"}, "metric"),
    ("mala", {"metric": "dense", "inverse_mass_matrix": torch.ones(2, 3)}, "square"),
    (
        "nuts",
        {"metric": "dense", "inverse_mass_matrix": torch.tensor([[1.0, 2.0], [2.0, 1.0]])},
        "positive-definite",
    ),
    (
        "nuts",
        {"metric": "dense", "inverse_mass_matrix": torch.tensor([[1.0, 0.5], [0.0, 1.0]])},
        "symmetric",
    ),
    ("nuts", {"max_tree_depth": 0}, "max_tree_depth"),
    ("nuts", {"adapt_step_size": "yes"}, "adapt_step_size"),
    ("chees", {"trajectory_length": -1.0}, "trajectory_length"),
    ("chees", {"trajectory_length": torch.ones(3)}, "trajectory_length"),
    ("chees", {"max_num_steps": 0}, "max_num_steps"),
    ("chees", {"learning_rate": 0.0}, "learning_rate"),
    ("annealed_noise", {"sigma_max": 0.05, "sigma_min": 1.0}, "sigma_max"),
    ("annealed_noise", {"sigma_min": 0.0}, "sigma_min"),
    ("annealed_tempered", {"num_levels": 0}, "num_levels"),
    ("annealed_tempered", {"steps_per_level": 0}, "steps_per_level"),
    ("annealed_tempered", {"initial_temperature": 0.5}, "initial_temperature"),
]


@pytest.mark.parametrize(
    ("key", "params", "named"),
    BAD_VALUES,
    ids=[f"{k}-{n}-{i}" for i, (k, _, n) in enumerate(BAD_VALUES)],
)
def test_invalid_values_raise_naming_the_parameter(key, params, named):
    with pytest.raises(ValueError, match=named):
        make_sampler(key, **params)


def test_annealed_needs_exactly_one_mode():
    with pytest.raises(ValueError, match="both"):
        build("annealed_langevin", initial_temperature=2.0, sigma_max=1.0, sigma_min=0.1)
    with pytest.raises(ValueError, match="neither"):
        build("annealed_langevin")
    with pytest.raises(ValueError, match="sigma_min"):
        build("annealed_langevin", sigma_max=1.0)


def test_mixture_probabilities_validated():
    walks = [GaussianRandomWalk(0.1), ExponentialPerturbation()]
    with pytest.raises(ValueError, match="probabilit"):
        Mixture(walks, [1.2, -0.2])
    with pytest.raises(ValueError, match="sum to 1"):
        Mixture(walks, [0.5, 0.2])
    with pytest.raises(ValueError, match="one probability per proposal"):
        Mixture(walks, [1.0])


def test_sampler_is_frozen_and_replace_validates():
    sampler = make_sampler("hmc")
    with pytest.raises(AttributeError):
        sampler.step_size = 1.0
    with pytest.raises(ValueError, match="step_size"):
        sampler.replace(step_size=-1.0)
    assert sampler.replace(step_size=0.3).step_size == 0.3 and sampler.step_size == 0.2


# ---------------------------------------------------------------------------------------------
# Every sampler x event shape: shapes, seeding, purity
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("event_shape", EVENT_SHAPES, ids=EVENT_IDS)
@pytest.mark.parametrize("key", KEYS)
def test_output_shapes_and_metadata(key, event_shape):
    chains = run(key, event_shape, chains=3, draws=5, warmup=4)
    assert chains.samples.shape == (5, 3, *event_shape)
    assert chains.samples.dtype == f64
    assert bool(torch.isfinite(chains.samples).all())
    assert "num_nonfinite" in chains.info
    for k, v in chains.info.items():
        assert v.shape == (5, 3), k
    if make_sampler(key).adjusted:
        # NUTS draws from its trajectory: no single proposal is accepted or not
        assert {"accept_prob", "accepted"} - ({"accepted"} if key == "nuts" else set()) <= set(
            chains.info
        )
        if key == "nuts":
            assert {"tree_depth", "num_leapfrog", "divergent", "energy"} <= set(chains.info)
        else:
            assert chains.info["accepted"].dtype == torch.bool
        ap = chains.info["accept_prob"]
        assert bool(((ap >= 0) & (ap <= 1)).all())
    assert chains.num_steps == 4 + 5
    if key in VARIABLE_LENGTH:  # the mean over chains of the leapfrog steps each took
        assert isinstance(chains.num_grad_evals, float) and chains.num_grad_evals >= 9
        steps = chains.info.get("num_leapfrog", chains.info.get("num_integration_steps"))
        assert bool((steps >= 1).all())
    elif key == "mh":
        assert chains.num_grad_evals == 0
    elif key == "compose":  # its draws' per-step counts, plus warm-up (tests/test_compose.py)
        drawn = chains.info["num_grad_evals"].sum(0).double().mean()
        assert isinstance(chains.num_grad_evals, float) and chains.num_grad_evals >= drawn
    else:  # per transition: num_steps leapfrog steps (hmc) or one score (mala, ula, ...)
        per_transition = 3 if key.startswith("hmc") else 1
        probes = chains.num_grad_evals - 9 * per_transition
        if key in HEURISTIC:  # + the step-size heuristic's one-step probes at warm-up
            assert probes >= 1 and probes == int(probes), chains.num_grad_evals
        else:
            assert probes == 0
    assert isinstance(chains.wall_time, float) and chains.wall_time >= 0
    assert chains.thin == 1 and chains.num_warmup == 4
    assert isinstance(chains.params, dict)
    assert "Chains(" in repr(chains)


@pytest.mark.parametrize("event_shape", EVENT_SHAPES, ids=EVENT_IDS)
@pytest.mark.parametrize("key", KEYS)
def test_seed_determinism(key, event_shape):
    a = run(key, event_shape, seed=7)
    b = run(key, event_shape, seed=7)
    c = run(key, event_shape, seed=8)
    assert_chains_equal(a, b)
    assert not torch.equal(a.samples, c.samples)
    # A generator seeded alike gives the same chains as the int seed.
    d = run(key, event_shape, seed=torch.Generator().manual_seed(7))
    assert_chains_equal(a, d)


@pytest.mark.parametrize("event_shape", EVENT_SHAPES, ids=EVENT_IDS)
@pytest.mark.parametrize("key", KEYS)
def test_x0_unchanged(key, event_shape):
    x0 = make_x0(event_shape)
    copy = x0.clone()
    chains = run(key, event_shape, x0=x0)
    assert torch.equal(x0, copy)
    assert chains.samples.data_ptr() != x0.data_ptr()
    assert not x0.requires_grad


@pytest.mark.parametrize("event_shape", EVENT_SHAPES, ids=EVENT_IDS)
@pytest.mark.parametrize("key", KEYS)
def test_step_does_not_mutate_its_input_state(key, event_shape):
    sampler, target = make_sampler(key), make_target(key, event_shape)
    x0 = make_x0(event_shape)
    state = sampler.init(x0, target)
    before = [v.clone() if isinstance(v, torch.Tensor) else v for v in state]
    generator = torch.Generator().manual_seed(0)
    for _ in range(3):
        new_state, info = sampler.step(state, target, generator)
        for old, value in zip(before, state, strict=True):
            if isinstance(old, torch.Tensor):
                assert torch.equal(old, value)
            else:
                assert old == value
        assert type(new_state) is type(state)
        assert new_state.position.shape == x0.shape
    assert torch.equal(x0, make_x0(event_shape))


class EnergyNet(nn.Module):
    """A small energy with parameters: E(x) = ½|x|² + 0.1 Σ tanh(W x + b)."""

    def __init__(self, dim):
        super().__init__()
        self.lin = nn.Linear(dim, 3).double()

    def forward(self, x):
        h = flat(x)
        return 0.5 * h.square().sum(1) + 0.1 * torch.tanh(self.lin(h)).sum(1)


class ScoreNet(nn.Module):
    """A small noise-conditional score network with parameters."""

    def __init__(self, dim):
        super().__init__()
        self.lin = nn.Linear(dim + 1, dim).double()

    def forward(self, x, sigma):
        h = torch.cat([flat(x), sigma[:, None]], dim=1)
        return (-flat(x) + 0.01 * torch.tanh(self.lin(h))).reshape(x.shape)


@pytest.mark.parametrize("event_shape", EVENT_SHAPES, ids=EVENT_IDS)
@pytest.mark.parametrize("key", KEYS)
def test_model_parameters_get_no_grad(key, event_shape):
    dim = math.prod(event_shape)
    if key == "annealed_noise":
        net = ScoreNet(dim)
        target = from_score(net)
    else:
        net = EnergyNet(dim)
        target = from_log_prob(lambda x: -net(x))
    chains = run(key, event_shape, target=target)
    for p in net.parameters():
        assert p.grad is None
    assert not chains.samples.requires_grad
    assert chains.samples.grad_fn is None
    for v in chains.info.values():
        assert not v.requires_grad


@pytest.mark.parametrize("key", KEYS)
def test_x0_requiring_grad(key):
    x0 = make_x0().requires_grad_(True)
    chains = run(key, x0=x0)
    assert x0.grad is None
    assert not chains.samples.requires_grad
    assert torch.equal(x0.detach(), make_x0())


@pytest.mark.parametrize("key", KEYS)
def test_works_under_no_grad(key):
    reference = run(key)
    with torch.no_grad():
        chains = run(key)
    assert_chains_equal(reference, chains)


@pytest.mark.parametrize("key", SCORE_FROM_AUTOGRAD)
def test_inference_mode_error_names_mode_and_fix(key):
    with torch.inference_mode(), pytest.raises(RuntimeError) as err:
        run(key)
    msg = str(err.value)
    assert "inference_mode" in msg
    assert "no_grad" in msg  # the fix


@pytest.mark.parametrize("key", ["mh", "ula", "annealed_noise"])
def test_inference_mode_fine_without_autograd(key):
    """mh needs no score; a target with its own score needs no autograd."""
    target = Gaussian(torch.zeros(2, dtype=f64), torch.ones(2, dtype=f64))
    target = NoisedStdNormal() if key == "annealed_noise" else target
    reference = run(key, target=target)
    with torch.inference_mode():
        chains = run(key, target=target)
    assert_chains_equal(reference, chains)


@pytest.mark.parametrize("dtype", [f32, f64], ids=["float32", "float64"])
@pytest.mark.parametrize("key", KEYS)
def test_output_dtype_follows_input(key, dtype):
    chains = run(key, dtype=dtype)
    assert chains.samples.dtype == dtype
    assert bool(torch.isfinite(chains.samples).all())
    for k in ("accept_prob", "energy_error"):
        if k in chains.info:
            assert chains.info[k].dtype == dtype, k


@pytest.mark.parametrize("dtype", [f32, f64], ids=["float32", "float64"])
@pytest.mark.parametrize("key", ["mh", "ula", "mala", "hmc"])
def test_analytic_target_any_dtype(key, dtype):
    """An analytic target (float32 parameters, own score) follows the chains' dtype."""
    chains = run(key, target=Gaussian(torch.zeros(2), torch.tensor([1.0, 2.0])), dtype=dtype)
    assert chains.samples.dtype == dtype
    assert bool(torch.isfinite(chains.samples).all())


@pytest.mark.parametrize("key", [k for k in KEYS if k not in ("nuts", "compose")])
def test_per_chain_step_size(key):
    """A [C] step size runs every chain at its own step: chains with the scalar's value
    reproduce the scalar run, the others differ. (NUTS draws random numbers per doubling of
    the deepest tree, so other chains' steps change a chain's stream; it has its own test.)"""
    param = STEP_PARAM.get(key, "step_size")
    scalar = SPECS[key][1][param]
    per_chain = torch.tensor([scalar, 3 * scalar, scalar, 3 * scalar], dtype=f64)
    a = run(key, warmup=0, sampler=make_sampler(key, **{param: scalar}))
    b = run(key, warmup=0, sampler=make_sampler(key, **{param: per_chain}))
    assert b.samples.shape == a.samples.shape
    torch.testing.assert_close(b.samples[:, [0, 2]], a.samples[:, [0, 2]], rtol=1e-9, atol=1e-12)
    assert not torch.allclose(b.samples[:, [1, 3]], a.samples[:, [1, 3]])


def test_nuts_per_chain_step_size():
    """Each chain integrates with its own step: a chain with a tiny step barely moves."""
    sampler = make_sampler("nuts", step_size=torch.tensor([0.3, 1e-4, 0.3, 0.3], dtype=f64))
    chains = run("nuts", warmup=0, draws=20, sampler=sampler)
    moved = (chains.samples[-1] - make_x0()).abs().amax(1)
    assert float(moved[1]) < 0.05 and bool((moved[[0, 2, 3]] > 0.05).all()), moved
    assert int(chains.info["tree_depth"][:, 1].min()) == 4  # no U-turn at a tiny step


@pytest.mark.parametrize("key", ["mh", "mala", "hmc", "nuts", "chees"])
def test_per_chain_step_size_with_warmup(key):
    param = STEP_PARAM.get(key, "step_size")
    per_chain = torch.tensor([0.05, 0.1, 0.2, 0.4], dtype=f64)
    chains = run(key, warmup=30, sampler=make_sampler(key, **{param: per_chain}))
    assert bool(torch.isfinite(chains.samples).all())
    adapted = torch.as_tensor(chains.params[param])
    assert bool(torch.isfinite(adapted).all() & (adapted > 0).all())


@pytest.mark.parametrize("key", KEYS)
def test_callback_streams_running_mean(key):
    warmup, draws, thin = 3, 5, 2
    reference = run(key, warmup=warmup, draws=draws, thin=thin)
    calls, total, kept = [], torch.zeros(4, 2, dtype=f64), 0

    def callback(step, state, info):
        nonlocal total, kept
        calls.append(step)
        assert state.position.shape == (4, 2)
        assert hasattr(info, "num_nonfinite")
        if step >= warmup and (step - warmup + 1) % thin == 0:
            total = total + state.position
            kept += 1

    chains = run(key, warmup=warmup, draws=draws, thin=thin, callback=callback, store=False)
    assert calls == list(range(warmup + draws * thin))
    assert chains.samples is None
    assert kept == draws
    torch.testing.assert_close(total / kept, reference.samples.mean(0), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="store=False"):
        chains.summary()


@pytest.mark.parametrize("key", KEYS)
def test_callback_returning_true_stops_after_that_step(key):
    warmup, draws, thin, stop_at = 3, 6, 2, 8  # step 8 ends kept draw (8 - 3 + 1) // 2 = 3
    full = run(key, warmup=warmup, draws=draws, thin=thin)
    calls = []

    def callback(step, state, info):
        calls.append(step)
        return step == stop_at

    chains = run(key, warmup=warmup, draws=draws, thin=thin, callback=callback)
    assert calls == list(range(stop_at + 1))
    assert chains.num_steps == stop_at + 1
    assert chains.samples.shape[0] == 3
    torch.testing.assert_close(chains.samples, full.samples[:3], rtol=0, atol=0)
    assert all(v.shape[0] == 3 for v in chains.info.values())
    stopped_in_warmup = run(key, warmup=warmup, draws=draws, callback=lambda s, *_: s == 1)
    assert stopped_in_warmup.num_steps == 2 and stopped_in_warmup.samples.shape[0] == 0


def test_store_info_false_keeps_no_info():
    chains = run("mh", draws=5, store=False, store_info=False)
    assert chains.samples is None and chains.info == {}
    assert chains.num_steps == 4 + 5


@pytest.mark.parametrize("key", KEYS)
def test_thin_keeps_every_thin_th_draw(key):
    thin, draws = 3, 4
    full = run(key, warmup=4, draws=draws * thin, thin=1)
    thinned = run(key, warmup=4, draws=draws, thin=thin)
    assert thinned.samples.shape[0] == draws
    assert thinned.thin == thin
    assert torch.equal(thinned.samples, full.samples[thin - 1 :: thin])
    for k, v in thinned.info.items():
        assert torch.equal(v, full.info[k][thin - 1 :: thin]), k


def test_driver_argument_validation():
    sampler, target, x0 = make_sampler("mh"), StdNormal(), make_x0()
    with pytest.raises(ValueError, match="thin"):
        sample(target, sampler, x0, 5, thin=0, progress=False)
    with pytest.raises(ValueError, match="num_samples"):
        sample(target, sampler, x0, -1, progress=False)
    with pytest.raises(ValueError, match="num_warmup"):
        sample(target, sampler, x0, 5, num_warmup=-2, progress=False)
    with pytest.raises(ValueError, match="seed"):
        sample(target, sampler, x0, 5, seed="zero", progress=False)
    with pytest.raises(TypeError, match="build"):
        sample(target, "mh", x0, 5, progress=False)


@pytest.mark.parametrize("event_shape", EVENT_SHAPES, ids=EVENT_IDS)
def test_hmc_windowed_warmup_any_event_shape(event_shape):
    """Enough warm-up for Stan's mass-matrix windows (>= 20 steps) on every event shape."""
    chains = run("hmc", event_shape, warmup=60, draws=5)
    m = chains.params["inverse_mass_matrix"]
    assert m is not None and m.shape == event_shape
    assert bool(torch.isfinite(m).all() & (m > 0).all())
    assert 0 < float(chains.params["step_size"]) < 10
    assert bool(torch.isfinite(chains.samples).all())


def test_hmc_inverse_mass_matrix_shapes():
    per_chain = torch.tensor([[1.0, 2.0], [0.5, 0.5], [1.0, 1.0], [3.0, 0.1]], dtype=f64)
    for m in (torch.tensor([1.0, 2.0]), per_chain):
        sampler = make_sampler("hmc", inverse_mass_matrix=m, adapt_mass_matrix=False)
        chains = run("hmc", sampler=sampler)
        assert bool(torch.isfinite(chains.samples).all())
    with pytest.raises(ValueError, match="inverse_mass_matrix"):
        run("hmc", sampler=make_sampler("hmc", inverse_mass_matrix=torch.ones(3)))


def test_plain_callable_is_a_log_prob_target():
    a = run("mala", target=lambda x: -0.5 * x.square().sum(1))
    b = run("mala", target=StdNormal())
    assert_chains_equal(a, b)


@pytest.mark.parametrize("event_shape", EVENT_SHAPES, ids=EVENT_IDS)
def test_summary_table_and_csv(event_shape, tmp_path, capsys):
    chains = run("hmc", event_shape, chains=3, draws=12, warmup=10)
    summary = chains.summary()
    print(summary)
    out = capsys.readouterr().out
    for column in ("mean", "sd", "ess_bulk", "ess_tail", "rhat", "mcse_mean"):
        assert column in out
    assert "accept_prob" in out and "grad_evals" in out
    num_coords = math.prod(event_shape)
    path = tmp_path / "summary.csv"
    summary.to_csv(path)
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert len(rows) == 1 + num_coords
    header = rows[0]
    assert header[0] == "name" and "ess_bulk" in header and "rhat" in header
    expected = "x" if event_shape == () else "x[" + ",".join(["0"] * len(event_shape)) + "]"
    assert rows[1][0] == expected
    column = header.index("mean")
    means = torch.tensor([float(row[column]) for row in rows[1:]], dtype=f64)
    torch.testing.assert_close(means, chains.samples.mean((0, 1)).reshape(-1))


@pytest.mark.parametrize("event_shape", EVENT_SHAPES, ids=EVENT_IDS)
def test_to_arviz_is_chain_first(event_shape):
    pytest.importorskip("arviz")
    chains = run("mala", event_shape, chains=3, draws=7)
    idata = chains.to_arviz()
    posterior = idata.posterior["x"]
    assert posterior.shape == (3, 7, *event_shape)
    torch.testing.assert_close(torch.as_tensor(posterior.values), chains.samples.transpose(0, 1))
    assert idata.sample_stats["accept_prob"].shape == (3, 7)


# ---------------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("key", ["mh", "mala", "hmc"])
def test_score_only_target_rejected_by_log_prob_samplers(key):
    target = from_score(lambda x: -x)
    with pytest.raises(TypeError) as err:
        run(key, target=target)
    msg = str(err.value)
    assert "log_prob" in msg and "provides" in msg and "score" in msg


def test_noise_conditional_annealing_needs_a_level():
    """score(x, sigma), or a noise-conditional energy log_prob(x, sigma) (score by autograd,
    the same chains); a log_prob without a level is refused before any step."""
    with pytest.raises(TypeError, match="noise level"):
        run("annealed_noise", target=StdNormal())

    def noised_log_prob(x, sigma):  # log N(0, (1 + σ²) I)
        return -0.5 * flat(x).square().sum(1) / (1.0 + sigma**2)

    by_score = run("annealed_noise")
    by_energy = run("annealed_noise", target=from_log_prob(noised_log_prob))
    torch.testing.assert_close(by_energy.samples, by_score.samples, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("key", KEYS)
def test_x0_wrong_event_shape(key):
    with pytest.raises(ValueError, match=re.escape("[C, 2]")):
        run(key, target=make_target(key, (2,)), x0=make_x0((3,)))


@pytest.mark.parametrize("key", KEYS)
def test_x0_integer_dtype(key):
    with pytest.raises(ValueError, match="floating"):
        run(key, x0=torch.zeros(4, 2, dtype=torch.long))


@pytest.mark.parametrize("key", KEYS)
def test_x0_nan_names_chains(key):
    x0 = make_x0()
    x0[1, 0] = math.nan
    x0[3, 1] = math.inf
    with pytest.raises(ValueError, match=re.escape("[1, 3]")):
        run(key, x0=x0)


@pytest.mark.parametrize("key", ["mh", "mala", "hmc"])
def test_initial_log_prob_minus_inf(key):
    def half_normal(x):
        lp = -0.5 * x.square().sum(1)
        return torch.where(x[:, 0] > 0, lp, torch.full_like(lp, -math.inf))

    x0 = make_x0().abs()
    x0[2, 0] = -1.0
    with pytest.raises(ValueError, match=re.escape("[2]")):
        run(key, target=from_log_prob(half_normal), x0=x0)


class BadRegion:
    """N(0, I) in 2-D whose log density (or score) is NaN/+inf where x₀ > 0.5."""

    def __init__(self, kind):
        self.kind = kind

    def bad(self, x):
        return x[:, 0] > 0.5

    def log_prob(self, x):
        lp = -0.5 * x.square().sum(1)
        if self.kind == "nan_log_prob":
            return torch.where(self.bad(x), torch.full_like(lp, math.nan), lp)
        if self.kind == "inf_log_prob":
            return torch.where(self.bad(x), torch.full_like(lp, math.inf), lp)
        return lp

    @property
    def score(self):
        if self.kind != "nan_score":
            return None  # log_prob only: score by autograd (NaN flows through torch.where)

        def score(x):
            return torch.where(self.bad(x)[:, None], torch.full_like(x, math.nan), -x)

        return score


NONFINITE_CASES = [
    ("mh", "nan_log_prob"),
    ("mh", "inf_log_prob"),
    ("mala", "nan_log_prob"),
    ("mala", "inf_log_prob"),
    ("mala", "nan_score"),
    ("hmc", "nan_log_prob"),
    ("hmc", "inf_log_prob"),
    ("hmc", "nan_score"),
    ("nuts", "nan_log_prob"),
    ("nuts", "inf_log_prob"),
    ("nuts", "nan_score"),
    ("chees", "nan_log_prob"),
    ("chees", "inf_log_prob"),
    ("chees", "nan_score"),
]


BIG_STEPS = {
    "mh": {"scale": 1.0},
    "mala": {"step_size": 0.5},
    "hmc": {"step_size": 0.5, "num_steps": 3},
    "nuts": {"step_size": 0.5, "max_tree_depth": 4},
    "chees": {"step_size": 0.5, "trajectory_length": 1.5},
}


def check_nonfinite_rejected(chains: Chains, key: str) -> None:
    nonfinite = chains.info["num_nonfinite"]
    assert int(nonfinite.sum()) > 0, "the proposals never reached the bad region"
    assert bool(torch.isfinite(chains.samples).all())
    assert bool((chains.samples[..., 0] <= 0.5).all())
    bad = nonfinite.bool()
    if key == "nuts":  # a non-finite leaf is a divergence; the draw comes from before it
        assert bool(chains.info["divergent"][bad].all())
        assert float((chains.samples[1:] != chains.samples[:-1]).any(-1).double().mean()) > 0.1
        assert "num_nonfinite" in str(chains.summary())
        return
    assert not bool(chains.info["accepted"][bad].any())
    assert bool((chains.info["accept_prob"][bad] == 0).all())
    assert chains.info["accepted"].double().mean() > 0.1  # the chains still move elsewhere
    if key.startswith("hmc") or key == "chees":
        assert bool(chains.info["divergent"][bad].all())
    assert "num_nonfinite" in str(chains.summary())


@pytest.mark.parametrize("warmup", [0, 10], ids=["sampling", "warmup"])
@pytest.mark.parametrize(("key", "kind"), NONFINITE_CASES)
def test_nonfinite_proposals_rejected_and_counted(key, kind, warmup):
    """Rejected and counted; warm-up adaptation is not derailed by them either."""
    x0 = torch.full((16, 2), -0.5, dtype=f64)
    chains = run(
        key,
        target=BadRegion(kind),
        x0=x0,
        chains=16,
        draws=40,
        warmup=warmup,
        sampler=make_sampler(key, **BIG_STEPS[key]),
    )
    check_nonfinite_rejected(chains, key)
    if warmup:
        step = torch.as_tensor(chains.params[STEP_PARAM.get(key, "step_size")])
        assert 1e-3 < float(step.max()) < 5


def test_minus_inf_proposal_is_rejected_not_counted():
    """A zero density (−inf) is legitimate: rejected but not counted as non-finite."""

    def positive(x):
        lp = -0.5 * x.square().sum(1)
        return torch.where(x[:, 0] > 0, lp, torch.full_like(lp, -math.inf))

    x0 = torch.full((16, 2), 0.3, dtype=f64)
    chains = run(
        "mh",
        target=from_log_prob(positive),
        x0=x0,
        chains=16,
        draws=40,
        warmup=0,
        sampler=make_sampler("mh", scale=1.0),
    )
    assert int(chains.info["num_nonfinite"].sum()) == 0
    assert bool((chains.samples[..., 0] > 0).all())


@pytest.mark.parametrize("key", ["ula", "annealed_tempered"])
def test_unadjusted_nonfinite_raises_naming_chains_and_step(key):
    """A huge step on a steep Gaussian (variance 1e-2) overflows float32 within ~20 steps:
    x ← x(1 − ε/σ²) + noise with ε/σ² = 100 for chains 0 and 2 only."""
    steep = from_log_prob(lambda x: -50.0 * x.square().sum(1))
    step = torch.tensor([1.0, 1e-4, 1.0, 1e-4])
    sampler = make_sampler(key, step_size=step)
    with pytest.raises(FloatingPointError) as err:
        run(key, target=steep, sampler=sampler, dtype=f32, warmup=0, draws=60)
    msg = str(err.value)
    assert re.search(r"chains \[0, 2\]", msg), msg
    match = re.search(r"step (\d+)", msg)
    assert match, msg
    assert 10 <= int(match.group(1)) <= 30
    assert "step_size" in msg


@needs_cuda
def test_generator_device_mismatch():
    x0 = make_x0(device="cuda")
    with pytest.raises(ValueError, match="generator"):
        run("mh", x0=x0, seed=torch.Generator())
    with pytest.raises(ValueError, match="generator"):
        run("mh", seed=torch.Generator(device="cuda"))


# ---------------------------------------------------------------------------------------------
# CUDA
# ---------------------------------------------------------------------------------------------


@needs_cuda
@pytest.mark.parametrize("dtype", [f32, f64], ids=["float32", "float64"])
@pytest.mark.parametrize("key", KEYS)
def test_cuda(key, dtype):
    event_shape = (1, 8, 8)
    x0 = make_x0(event_shape, chains=8, dtype=dtype, device="cuda")
    chains = run(key, event_shape, x0=x0, chains=8, draws=5, warmup=25, seed=3)
    assert chains.samples.shape == (5, 8, *event_shape)
    assert chains.samples.device.type == "cuda" and chains.samples.dtype == dtype
    assert bool(torch.isfinite(chains.samples).all())
    for v in chains.info.values():
        assert v.shape == (5, 8) and v.device.type == "cuda"
    again = run(key, event_shape, x0=x0, chains=8, draws=5, warmup=25, seed=3)
    assert_chains_equal(chains, again)
    print(chains.summary())


@needs_cuda
def test_cuda_pssmlt_mixture():
    from genmcmc.samplers import Independence
    from genmcmc.targets import Uniform

    proposal = Mixture(
        [Independence(Uniform(0.0, 1.0, event_shape=(2,)).to("cuda")), ExponentialPerturbation()],
        [0.3, 0.7],
    )
    x0 = torch.rand(64, 2, device="cuda")
    chains = sample(
        from_log_prob(lambda u: -((u - 0.5) ** 2).sum(1)),
        MH(proposal=proposal),
        x0,
        20,
        seed=0,
        progress=False,
    )
    assert chains.samples.device.type == "cuda"
    assert bool(((chains.samples >= 0) & (chains.samples < 1)).all())


def test_public_classes():
    assert SAMPLERS["hmc"] is HMC and SAMPLERS["annealed_langevin"] is AnnealedLangevin
