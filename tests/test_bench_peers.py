"""benchmarks/peers.py: the shared targets, and each peer runner's output (skipped without the
``bench`` extra: JAX, BlackJAX, NumPyro, Pyro)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from genmcmc.diagnostics import ess_bulk

PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "peers.py"
Z_MAX = 4.5  # max |z| over 100 coordinates: a false alarm has probability about 1e-3


@pytest.fixture(scope="module")
def peers():
    spec = importlib.util.spec_from_file_location("bench_peers", PATH)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    yield module
    del sys.modules[spec.name]


def test_targets_agree_across_backends(peers):
    jax = pytest.importorskip("jax")
    rng = np.random.default_rng(3)
    for target in peers.targets():
        x = rng.standard_normal((5, target.dim)).astype(np.float32)
        if target.cov is not None:
            assert np.allclose(target.cov, target.cov.T)
            assert np.allclose(np.linalg.eigvalsh(target.cov), np.logspace(-1, 1, target.dim))
            want = -0.5 * np.einsum("ci,ij,cj->c", x, np.linalg.inv(target.cov), x)
        else:
            beta, a = x.astype(np.float64), target.arrays
            eta = beta @ a["features"].T
            want = (a["labels"] * eta - np.logaddexp(0, eta)).sum(1) - 0.5 * (beta**2).sum(1)
        from_jax = np.asarray(jax.vmap(target.jax_log_density())(x))
        from_torch = target.torch_log_density()(torch.as_tensor(x)).numpy()
        for got in (from_jax, from_torch):
            np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3 * target.dim)
    assert peers.logistic_regression().dim == 31


@pytest.mark.slow
def test_mala_throughput_reports_rates(peers):
    pytest.importorskip("blackjax")
    out = peers.blackjax_mala_throughput(num_chains=64, dim=10, num_steps=10)
    assert out["chain_steps_per_s"] == pytest.approx(64 * out["steps_per_s"])
    assert out["wall_s"] > 0 and 0.3 < out["accept"] <= 1


def _max_z(draws: np.ndarray, mean: np.ndarray, sd: np.ndarray) -> float:
    """Largest |draws mean - mean| in Monte Carlo standard errors (ESS of genmcmc)."""
    ess = ess_bulk(torch.tensor(draws, dtype=torch.float64)).numpy()
    return float(np.max(np.abs(draws.mean((0, 1)) - mean) / (sd / np.sqrt(ess))))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["numpyro_nuts", "numpyro_hmc", "blackjax_nuts", "blackjax_chees"])
def test_jax_runner_samples_the_gaussian(peers, name):
    pytest.importorskip("blackjax")
    pytest.importorskip("numpyro")
    target = peers.gaussian_100d(rotated=False)
    out = peers.RUNNERS[name](target, num_chains=8, num_warmup=200, num_samples=200)
    check_result(out, target, chains=8, draws=200)


@pytest.mark.slow
def test_pyro_runner_samples_the_gaussian(peers):
    pytest.importorskip("pyro")
    target = peers.gaussian_100d(rotated=False)
    out = peers.run_pyro_nuts(target, num_chains=2, num_warmup=100, num_samples=100)
    check_result(out, target, chains=2, draws=100)


def check_result(out, target, chains, draws):
    assert out["draws"].shape == (draws, chains, target.dim)
    assert np.isfinite(out["draws"]).all() and out["wall_s"] > 0
    assert out["num_grad_evals"] > out["num_grad_evals_warmup"] > 0
    assert out["num_grad_evals_lockstep"] >= out["num_grad_evals"]
    assert 0.5 < out["accept"] <= 1 and out["step_size"] > 0
    sd = np.sqrt(np.diag(target.cov))
    assert _max_z(out["draws"], target.mean, sd) < Z_MAX
    assert _max_z(out["draws"], target.mean + 0.5 * sd, sd) > Z_MAX  # the check can fail
    variance = out["draws"].var((0, 1)) / sd**2
    assert 0.6 < np.median(variance) < 1.4


@pytest.mark.slow
def test_numpyro_runner_matches_mcmc_vectorized(peers):
    jax = pytest.importorskip("jax")
    pytest.importorskip("numpyro")
    from numpyro.infer import MCMC, NUTS

    # the diagonal target: the rotated one's matrix product rounds differently inside
    # NumPyro's loop, and NUTS trajectories amplify that to different chains within ~10 steps
    target, chains, steps = peers.gaussian_100d(rotated=False), 4, 30
    run, (key, x0), _ = peers.numpyro_vectorized("NUTS", target, chains, steps, steps, 0, None)
    ours = jax.jit(run)(key, x0)[1].z
    log_density = target.jax_log_density()
    mcmc = MCMC(
        NUTS(potential_fn=lambda x: -log_density(x)),
        num_warmup=steps,
        num_samples=steps,
        num_chains=chains,
        chain_method="vectorized",
        progress_bar=False,
    )
    key_warmup, key_sample = jax.random.split(key)
    mcmc.warmup(key_warmup, init_params=x0)
    mcmc.run(key_sample)
    theirs = np.swapaxes(np.asarray(mcmc.get_samples(group_by_chain=True)), 0, 1)
    np.testing.assert_allclose(np.asarray(ours), theirs, atol=1e-5)
