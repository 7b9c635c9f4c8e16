"""``compile=True`` of the gradient samplers (genmcmc.compiling): the same random stream as
the eager kernels, chains equal up to rounding, and the eager fallback where compilation
fails. Real compilations take seconds each, so they run in the slow tier."""

from __future__ import annotations

import warnings

import pytest
import torch

from genmcmc.compiling import compiled
from genmcmc.samplers import build, chees, hmc, integrators, mala, nuts, sample
from genmcmc.targets import Gaussian, from_log_prob

COMPILED_KERNELS = (
    integrators.compiled_leapfrog_step,
    hmc.compiled_hmc_kernel,
    hmc.compiled_hmc_scan,
    chees.compiled_chees_scan,
    mala.compiled_mala_kernel,
    nuts.compiled_grow,
    nuts.compiled_turned_halves,
)

SAMPLERS = {
    "hmc": {"num_steps": 4},
    "hmc_jittered": {"num_steps": 4, "jitter_num_steps": True},
    "nuts": {"max_tree_depth": 4},
    "chees": {},
    "mala": {},
}


def correlated_log_prob(x):
    """A log_prob-only target (its score by autograd inside the compiled kernel)."""
    return -0.5 * (x.square().sum(-1) + 0.8 * x[:, 0] * x[:, 1]) / 0.84


def run(name: str, compile: bool, num_samples: int = 30):
    """30 warm-up steps and ``num_samples`` draws of 6 float64 chains in 3-d."""
    x0 = torch.randn(6, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    sampler = build(name.split("_")[0], compile=compile, **SAMPLERS[name])
    target = from_log_prob(correlated_log_prob)
    return sample(target, sampler, x0, num_samples, num_warmup=30, seed=4, progress=False)


@pytest.fixture
def broken_compile(monkeypatch):
    """torch.compile that fails at the first call, as without a C++ compiler."""

    def broken(fn, **options):
        def kernel(*args):
            raise RuntimeError("no C++ compiler")

        return kernel

    for make in COMPILED_KERNELS:
        make.cache_clear()
    monkeypatch.setattr(torch, "compile", broken)
    yield
    for make in COMPILED_KERNELS:
        make.cache_clear()


@pytest.mark.parametrize("name", SAMPLERS)
def test_failed_compilation_warns_and_samples_eagerly_bit_for_bit(broken_compile, name):
    with pytest.warns(RuntimeWarning, match="torch.compile of the .* failed .*no C.. compiler"):
        fallback = run(name, compile=True)
    eager = run(name, compile=False)
    assert torch.equal(fallback.samples, eager.samples)


FROZEN = {"adapt_step_size": False, "adapt_mass_matrix": False}
SCANNED = [
    ("hmc", {}, {"thin": 3}),
    ("hmc", {"metric": "dense", "jitter_num_steps": True}, {"store": False}),
    ("hmc", {"per_chain_step_size": True}, {"store_info": False}),
    ("hmc", {"adapt_mass_matrix": False}, {}),
    ("hmc", FROZEN, {"thin": 2}),
    ("chees", {}, {"thin": 3}),
    ("chees", {"metric": "dense"}, {"store": False}),
    ("chees", {"per_chain_step_size": True, "length_floor": False}, {"store_info": False}),
    ("chees", {"adapt_trajectory_length": False}, {}),
    ("chees", {"adapt_step_size": False, "step_size": 0.3}, {}),
    ("chees", FROZEN | {"adapt_trajectory_length": False}, {"thin": 2}),  # steps on the host
]


@pytest.mark.parametrize("name, params, options", SCANNED)
def test_scanned_runs_equal_step_by_step_ones_bit_for_bit(broken_compile, name, params, options):
    """hmc's and chees's compile=True run their transitions through ``scan`` (here its
    eager loop): the warm-up's segments, streamed adaptation (ChEES's trajectory length
    too), thinning and storage give what sample()'s step-by-step loop gives, draw for
    draw."""
    x0 = torch.randn(6, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    target = from_log_prob(correlated_log_prob)
    runs = []
    for compile in (True, False):
        kind = {"num_steps": 3} if name == "hmc" else {}
        sampler = build(name, compile=compile, **kind, **params)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            runs.append(
                sample(target, sampler, x0, 40, num_warmup=160, seed=2, progress=False, **options)
            )
    scanned, stepped = runs
    assert scanned.num_grad_evals == stepped.num_grad_evals
    if options.get("store", True):
        assert torch.equal(scanned.samples, stepped.samples)
    assert torch.equal(scanned.state.position, stepped.state.position)
    assert scanned.info.keys() == stepped.info.keys()
    for key, value in stepped.info.items():
        assert torch.equal(scanned.info[key], value), key
    for field in ("step_size", "trajectory_length"):
        if hasattr(stepped.sampler, field):
            values = (getattr(run.sampler, field) for run in runs)
            assert torch.equal(*map(torch.as_tensor, values)), field
    assert scanned.sampler.inverse_mass_matrix is not None or not params.get("metric")


@pytest.mark.parametrize(
    "name, one, many",
    [("hmc", "the HMC transition", "the HMC transitions"),
     ("chees", "the leapfrog step", "the ChEES transitions")],
)  # fmt: skip
def test_sample_routes_compiled_samplers_through_scan_unless_a_callback_needs_each_step(
    broken_compile, name, one, many
):
    x0 = torch.randn(6, 3, dtype=torch.float64)
    sampler = build(name, compile=True)
    with pytest.warns(RuntimeWarning, match=f"of {one} failed") as caught:
        sample(correlated_log_prob, sampler, x0, 3, callback=lambda *_: None, progress=False)
    assert len(caught) == 1
    with pytest.warns(RuntimeWarning, match=f"of {many} failed"):
        sample(correlated_log_prob, sampler, x0, 3, progress=False)


def test_an_error_of_the_kernel_itself_is_raised_as_it_is(broken_compile):
    def kernel(x):
        raise ValueError("bad target")

    with pytest.raises(ValueError, match="bad target"):
        compiled(kernel, "a kernel")(torch.zeros(2))


def test_settings_are_restored_after_a_call(broken_compile):
    config = torch._dynamo.config
    names = ("recompile_limit", "trace_autograd_ops", "capture_scalar_outputs")
    before = [getattr(config, name) for name in names]
    with pytest.warns(RuntimeWarning, match="torch.compile of sin failed"):
        assert torch.equal(compiled(torch.sin, "sin")(torch.zeros(3)), torch.zeros(3))
    assert [getattr(config, name) for name in names] == before


@pytest.mark.parametrize("name", ["hmc", "nuts", "chees", "mala"])
def test_compile_must_be_a_bool(name):
    with pytest.raises((TypeError, ValueError), match="compile"):
        build(name, compile="yes")


@pytest.mark.slow
@pytest.mark.parametrize("name", SAMPLERS)
def test_compiled_chains_equal_eager_ones_up_to_rounding(name):
    """The same seed gives the same chains (float64: fused arithmetic changes the last bits
    only), the same decisions and the same adapted step size; no kernel falls back to eager
    (a RuntimeWarning is an error here)."""
    eager = run(name, compile=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        fast = run(name, compile=True)
    assert torch.allclose(fast.samples, eager.samples, rtol=1e-9, atol=1e-9)
    assert torch.allclose(fast.info["accept_prob"], eager.info["accept_prob"], atol=1e-9)
    step = torch.as_tensor(fast.sampler.step_size), torch.as_tensor(eager.sampler.step_size)
    assert torch.allclose(*step, rtol=1e-9)


@pytest.mark.slow
def test_compiled_chains_continue_bit_for_bit():
    whole = run("hmc", compile=True, num_samples=20)
    first = run("hmc", compile=True, num_samples=10)
    rest = sample(from_log_prob(correlated_log_prob), None, first, 10, progress=False)
    assert torch.equal(torch.cat([first.samples, rest.samples]), whole.samples)


@pytest.mark.slow
def test_compiled_mala_on_the_torus_and_with_a_closed_form_score():
    x0 = torch.rand(8, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    target = from_log_prob(lambda u: torch.cos(6.2831853 * u).sum(-1))
    eager, fast = (  # no warm-up: its large trial steps make the torus map chaotic
        sample(target, build("mala", wrap=True, step_size=0.01, compile=c), x0, 20, seed=1)
        for c in (False, True)
    )
    assert torch.allclose(fast.samples, eager.samples, atol=1e-9)
    gaussian = Gaussian(torch.zeros(3, dtype=torch.float64), torch.eye(3, dtype=torch.float64))
    x0 = torch.randn(8, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    runs = [
        sample(gaussian, build("mala", compile=c), x0, 20, num_warmup=20, seed=1)
        for c in (False, True)
    ]
    assert torch.allclose(runs[0].samples, runs[1].samples, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["hmc", "nuts", "chees", "mala"])
def test_compiled_kernels_take_a_new_metric_without_falling_back(name):
    """A run that adapted the metric, then a fresh one at the identity: the kernels' graphs
    are guarded on the metric (every Metric has the same attributes), never failing over to
    eager (a RuntimeWarning is an error here)."""
    x0 = torch.randn(8, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    target = from_log_prob(correlated_log_prob)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for num_warmup in (40, 10):
            sampler = build(name, compile=True)
            sample(target, sampler, x0, 5, num_warmup=num_warmup, seed=0, progress=False)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["hmc", "chees"])
def test_compiled_scans_take_another_target_without_falling_back(name):
    """Two targets whose log densities close over different tensors, one after the other
    (as the peers benchmark runs them): the second call recompiles instead of failing over
    to eager (no two arguments may alias: dynamo fails computing why it recompiles)."""
    x0 = torch.randn(8, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    first = {"precision": torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)}
    second = {"features": torch.eye(3, dtype=torch.float64)}
    targets = (
        from_log_prob(lambda x: -0.5 * (first["precision"] * x * x).sum(-1)),
        from_log_prob(lambda x: -0.5 * (x @ second["features"]).square().sum(-1)),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for target in targets:
            sampler = build(name, compile=True)
            sample(target, sampler, x0, 5, num_warmup=30, seed=0, progress=False)
