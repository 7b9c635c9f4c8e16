"""Peer samplers for the side-by-side benchmark: NumPyro, BlackJAX and Pyro on shared targets.

    python benchmarks/peers.py --quick     # every peer on every target, tiny settings
    python benchmarks/peers.py             # the default settings (long: 64 chains x 1000 + 1000)

Importing this module imports only numpy; JAX, BlackJAX, NumPyro, Pyro and torch are imported
inside the functions that need them (``pip install -e '.[bench]'``). JAX runs on the CPU
(``JAX_PLATFORMS=cpu`` unless set), float32, one device: the chains are vectorised with
``vmap``, and XLA's CPU client uses the usable cores for intra-op work (no ``pmap``).

Targets (:func:`gaussian_100d`, :func:`logistic_regression`) are defined once in numpy and turned
into a JAX log density (one position ``[d]`` -> scalar) and a torch one (``[..., d]`` -> ``[...]``,
also usable for the genmcmc side); log densities are up to an additive constant.

Every runner returns the same dict (see :func:`run_numpyro_nuts`):

- ``draws``: float32 ``[num_samples, num_chains, d]`` (genmcmc's layout);
- ``wall_s``: the whole run, initialisation and warm-up included, compilation excluded (how:
  ``timing``);
- ``num_grad_evals``: gradient evaluations (leapfrog steps) summed over all chains, warm-up
  included, from the sampler's own per-transition counts (``num_grad_evals_warmup`` the warm-up
  part); ``num_grad_evals_lockstep``: what vectorised chains actually execute, where each
  transition of a ``vmap`` ed NUTS runs as long as its longest chain (= num_chains x the sum over
  transitions of the per-transition maximum);
- ``accept`` (mean acceptance statistic of the draws), ``divergences`` (in the draws),
  ``divergences_warmup`` (None for Pyro, which counts only the draws'), ``step_size`` (mean
  over chains), ``step_size_range`` (min, max);
- ``library``, ``sampler``, ``target``, ``num_chains``, ``num_warmup``, ``num_samples``,
  ``settings`` (what was run, incl. how warm-up adapts across chains), ``versions``.

Timing: the JAX peers run as one ``jax.jit``'ed function (initialisation, warm-up and
sampling) compiled ahead of time, then one call of the executable is timed. NumPyro's own
``MCMC`` driver cannot be timed that way (0.22 recompiles its loop on every ``warmup()`` /
``run()`` call with ``progress_bar=False``), so its kernels are driven by
:func:`numpyro_vectorized`, which reproduces ``MCMC(chain_method="vectorized")`` random
number for random number (checked in ``tests/test_bench_peers.py``).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

DIM = 100
NUM_CHAINS = 64
ROTATION_SEED = 1  # Q of the rotated Gaussian: QR of a seeded standard normal d x d matrix
PRIOR_SCALE = 1.0  # logistic regression: beta_j ~ N(0, PRIOR_SCALE^2), intercept included
PACKAGES = ("jax", "jaxlib", "blackjax", "numpyro", "optax", "pyro-ppl", "torch", "numpy")


# --- targets -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Target:
    """A log density defined by numpy arrays, with JAX and torch versions of the same formula.

    ``kind`` is ``"gaussian_diagonal"`` (``precision``: ``[d]``), ``"gaussian_dense"``
    (``precision``: ``[d, d]``) or ``"logistic"`` (``features`` ``[n, d]``, ``labels`` ``[n]``,
    ``prior_scale``). ``mean`` / ``cov`` (float64) are the exact moments, None when unknown.
    """

    name: str
    kind: str
    dim: int
    mean: np.ndarray | None
    cov: np.ndarray | None
    arrays: dict = field(repr=False)

    def jax_log_density(self) -> Callable:
        """``x [d] -> scalar`` in JAX, float32 (vmap it for chains)."""
        jnp = _jax().numpy
        a = {k: jnp.asarray(v, jnp.float32) for k, v in self.arrays.items()}
        if self.kind == "gaussian_diagonal":
            return lambda x: -0.5 * jnp.sum(a["precision"] * x * x)
        if self.kind == "gaussian_dense":
            return lambda x: -0.5 * x @ (a["precision"] @ x)

        def logistic(beta):
            eta = a["features"] @ beta
            log_lik = jnp.sum(a["labels"] * eta - jnp.logaddexp(0.0, eta))
            return log_lik - 0.5 * jnp.sum(beta * beta) / a["prior_scale"] ** 2

        return logistic

    def torch_log_density(self, dtype=None, device=None) -> Callable:
        """``x [..., d] -> [...]`` in torch (float32 by default)."""
        import torch

        dtype = dtype or torch.float32
        a = {k: torch.as_tensor(v, dtype=dtype, device=device) for k, v in self.arrays.items()}
        if self.kind == "gaussian_diagonal":
            return lambda x: -0.5 * (a["precision"] * x * x).sum(-1)
        if self.kind == "gaussian_dense":
            return lambda x: -0.5 * ((x @ a["precision"]) * x).sum(-1)

        def logistic(beta):
            eta = beta @ a["features"].T
            log_lik = (a["labels"] * eta - torch.nn.functional.softplus(eta)).sum(-1)
            return log_lik - 0.5 * (beta * beta).sum(-1) / a["prior_scale"] ** 2

        return logistic


def gaussian_100d(rotated: bool, dim: int = DIM) -> Target:
    """N(0, Sigma), eigenvalues (variances) ``np.logspace(-1, 1, dim)`` (0.1..10, condition
    number 100): Sigma = diag(v), or Q diag(v) Q^T with Q the QR factor (signs fixed so that
    diag(R) > 0, a Haar draw) of a standard normal matrix from ``default_rng(ROTATION_SEED)``."""
    variances = np.logspace(-1, 1, dim)
    mean = np.zeros(dim)
    if not rotated:
        arrays = {"precision": 1.0 / variances}
        return Target(
            "gaussian_diagonal", "gaussian_diagonal", dim, mean, np.diag(variances), arrays
        )
    noise = np.random.default_rng(ROTATION_SEED).standard_normal((dim, dim))
    q, r = np.linalg.qr(noise)
    q = q * np.sign(np.diag(r))
    cov = (q * variances) @ q.T
    precision = (q / variances) @ q.T
    cov, precision = (cov + cov.T) / 2, (precision + precision.T) / 2  # exactly symmetric
    return Target("gaussian_rotated", "gaussian_dense", dim, mean, cov, {"precision": precision})


def logistic_regression(prior_scale: float = PRIOR_SCALE) -> Target:
    """Bayesian logistic regression on scikit-learn's breast-cancer data (569 x 30, offline):
    features standardised (mean 0, sd 1, ddof 0), an intercept column of ones first (d = 31),
    labels 0/1 as shipped, ``beta_j ~ N(0, prior_scale^2)`` for every coefficient.

    ``prior_scale=1`` (default): a posterior of condition number about 85 at its Laplace
    approximation, coefficients' sds 0.4..0.9. ``prior_scale=10`` (the "weakly informative"
    choice) is much harder on this nearly separable data: condition number about 4700, sds up
    to about 8. Moments are not known in closed form (``mean``/``cov`` None)."""
    from sklearn.datasets import load_breast_cancer

    features, labels = load_breast_cancer(return_X_y=True)
    features = (features - features.mean(0)) / features.std(0)
    features = np.hstack([np.ones((len(features), 1)), features])
    arrays = {"features": features, "labels": labels.astype(np.float64)}
    arrays["prior_scale"] = np.float64(prior_scale)
    name = "logistic_regression" + ("" if prior_scale == PRIOR_SCALE else f"_s{prior_scale:g}")
    return Target(name, "logistic", features.shape[1], None, None, arrays)


def targets() -> list[Target]:
    """The benchmark's targets: diagonal and rotated 100-d Gaussians, logistic regression."""
    return [gaussian_100d(False), gaussian_100d(True), logistic_regression()]


def initial_positions(num_chains: int, dim: int, seed: int = 0) -> np.ndarray:
    """Shared starting points: float32 ``[num_chains, dim]`` ~ N(0, I), ``default_rng(seed)``."""
    return np.random.default_rng(seed).standard_normal((num_chains, dim)).astype(np.float32)


# --- helpers -------------------------------------------------------------------------------


def versions() -> dict:
    """Installed versions of the peer libraries (None where not installed)."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def _jax():
    """JAX on the CPU (``JAX_PLATFORMS=cpu`` unless already set), float32."""
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import jax

    return jax


def _result(library, sampler, target, draws, wall_s, timing, steps_warmup, steps_draws, **kw):
    """The common result dict; ``steps_*`` are per-transition leapfrog counts ``[T, C]``;
    ``lockstep=False`` for chains run one after another."""
    steps_warmup = np.asarray(steps_warmup, dtype=np.int64).reshape(-1, draws.shape[1])
    steps_draws = np.asarray(steps_draws, dtype=np.int64).reshape(-1, draws.shape[1])
    step_size = np.atleast_1d(np.asarray(kw.pop("step_size"), dtype=np.float64))
    both = np.concatenate([steps_warmup, steps_draws])
    lockstep = both.max(1).sum() * draws.shape[1] if kw.pop("lockstep", True) else both.sum()
    divergent_warmup = kw.pop("divergent_warmup")
    return {
        "library": library,
        "sampler": sampler,
        "target": target.name,
        "draws": np.asarray(draws, dtype=np.float32),
        "wall_s": float(wall_s),
        "timing": timing,
        "num_grad_evals": int(both.sum()),
        "num_grad_evals_warmup": int(steps_warmup.sum()),
        "num_grad_evals_lockstep": int(lockstep),
        "accept": float(np.mean(kw.pop("accept"))),
        "divergences": int(np.sum(kw.pop("divergent"))),
        "divergences_warmup": None if divergent_warmup is None else int(np.sum(divergent_warmup)),
        "step_size": float(step_size.mean()),
        "step_size_range": (float(step_size.min()), float(step_size.max())),
        "num_chains": int(draws.shape[1]),
        "num_warmup": int(steps_warmup.shape[0]),
        "num_samples": int(draws.shape[0]),
        "versions": versions(),
        **kw,
    }


def _start(target: Target, num_chains: int, x0, seed: int) -> np.ndarray:
    x0 = initial_positions(num_chains, target.dim, seed) if x0 is None else np.asarray(x0)
    if x0.shape != (num_chains, target.dim):
        raise ValueError(f"x0 has shape {x0.shape}, expected ({num_chains}, {target.dim})")
    return x0.astype(np.float32)


REPEATS = 1  # timed calls of each compiled run; wall_s is their median (the draws are equal)
AOT_TIMING = (
    "one jax.jit'ed function (warm-up + sampling) compiled ahead of time "
    "(jit(...).lower(...).compile()), then the median of REPEATS timed calls of the compiled "
    "executable, results blocked on"
)


def _compile_and_time(fn, *args):
    """Compile ``jax.jit(fn)`` ahead of time; return (outputs as numpy, median seconds of
    ``REPEATS`` calls, a function that runs the compiled executable again and blocks)."""
    jax = _jax()
    compiled = jax.jit(fn).lower(*args).compile()

    def rerun():
        return jax.block_until_ready(compiled(*args))

    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        out = rerun()
        times.append(time.perf_counter() - start)
    return jax.tree.map(np.asarray, out), float(np.median(times)), rerun


# --- NumPyro -------------------------------------------------------------------------------


NUMPYRO_TIMING = AOT_TIMING + (
    "; NumPyro's own driver, MCMC(chain_method='vectorized'), is not timed: in NumPyro 0.22 "
    "with progress_bar=False it re-traces and recompiles its sampling loop on every "
    "warmup()/run() call, so no call of it runs without compilation"
)


def _numpyro_functions(algo: str, target: Target, num_warmup: int, **opts):
    """NumPyro's ``hmc`` kernels, configured as ``MCMC(NUTS/HMC(potential_fn=...))`` does."""
    from numpyro.infer.hmc import hmc

    log_density = target.jax_log_density()
    init_kernel, sample_kernel = hmc(potential_fn=lambda x: -log_density(x), algo=algo)
    config = {
        "num_warmup": num_warmup,
        "adapt_step_size": True,
        "adapt_mass_matrix": True,
        "dense_mass": False,
        "target_accept_prob": 0.8,
        **opts,
    }
    return (lambda x, key: init_kernel(x, rng_key=key, **config)), sample_kernel, config


def numpyro_vectorized(
    algo, target, num_chains, num_warmup, num_samples, seed, x0, record=None, **opts
):
    """NumPyro's vectorised chains as one jittable function ``run(key, x0) -> (warm-up,
    draws)``, each ``record(state)`` of every transition stacked ``[T, C, ...]`` (default: the
    whole ``HMCState``), drawing the random numbers of ``MCMC(chain_method="vectorized")``:
    ``mcmc.warmup(k1, init_params=x0)`` then ``mcmc.run(k2)``, ``k1, k2 = split(key(seed))``.
    Returns ``run``, its arguments and the kernel's configuration."""
    jax = _jax()
    init, sample_kernel, config = _numpyro_functions(algo, target, num_warmup, **opts)
    sample = jax.vmap(sample_kernel)

    def run(key, x0):
        key_warmup, key_sample = jax.random.split(key)
        keys = jax.vmap(jax.random.split)(jax.random.split(key_warmup, num_chains))
        state = jax.vmap(init)(x0, keys[:, 0])  # HMC.init's split; [:, 1] inits the model
        sample_keys = jax.random.split(key_sample, num_chains)

        def one_step(state, i):  # one scan, so the kernel is compiled once, not twice
            rng_key = jax.lax.cond(i == num_warmup, lambda: sample_keys, lambda: state.rng_key)
            state = sample(state._replace(rng_key=rng_key))  # run(k2) re-keys after warm-up
            return state, state if record is None else record(state)

        _, states = jax.lax.scan(one_step, state, jax.numpy.arange(num_warmup + num_samples))
        warm = jax.tree.map(lambda x: x[:num_warmup], states)
        return warm, jax.tree.map(lambda x: x[num_warmup:], states)

    x0 = jax.numpy.asarray(_start(target, num_chains, x0, seed))
    return run, (jax.random.key(seed), x0), config


def _run_numpyro(algo, target, num_chains, num_warmup, num_samples, seed, x0, **opts):
    def record(s):
        return s.z, s.num_steps, s.accept_prob, s.diverging, s.adapt_state.step_size

    run, args, config = numpyro_vectorized(
        algo, target, num_chains, num_warmup, num_samples, seed, x0, record, **opts
    )
    (warm, out), wall_s, _ = _compile_and_time(run, *args)
    _, warm_steps, _, warm_divergent, _ = warm
    draws, steps, accept, divergent, step_size = out
    step_size = step_size[-1]
    settings = {
        "kernel": f"numpyro.infer.hmc.hmc(potential_fn=..., algo={algo!r}), the kernels of "
        f"MCMC({algo}(potential_fn=...), chain_method='vectorized')",
        "config": config,
        "warm-up": "NumPyro's Stan-style windowed adaptation (dual averaging step size, "
        "diagonal mass matrix), run independently by each chain (vmapped), so every chain "
        "ends with its own step size and mass matrix",
    }
    return _result(
        "numpyro", algo.lower(), target, draws, wall_s, NUMPYRO_TIMING, warm_steps, steps,
        accept=accept, divergent=divergent, divergent_warmup=warm_divergent,
        step_size=step_size, settings=settings,
    )  # fmt: skip


def run_numpyro_nuts(
    target: Target,
    num_chains: int = NUM_CHAINS,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    seed: int = 0,
    x0: np.ndarray | None = None,
    max_tree_depth: int = 10,
) -> dict:
    """NumPyro NUTS (``potential_fn`` = -log density) with its defaults (target acceptance
    0.8, diagonal mass matrix, max tree depth 10), chains vectorised as
    ``MCMC(chain_method="vectorized")`` does (see :func:`numpyro_vectorized`: the same
    kernels and random numbers, driven by one jitted ``lax.scan`` so that it can be timed
    without compilation).

    Returns the common dict of the module docstring; ``num_grad_evals`` from the
    ``num_steps`` field of NumPyro's ``HMCState`` (leapfrog steps of each transition, the
    ``extra_fields=("num_steps",)`` of ``MCMC``). ``x0``: ``[num_chains, d]``, default
    :func:`initial_positions`.
    """
    return _run_numpyro(
        "NUTS", target, num_chains, num_warmup, num_samples, seed, x0, max_tree_depth=max_tree_depth
    )


def run_numpyro_hmc(
    target: Target,
    num_chains: int = NUM_CHAINS,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    seed: int = 0,
    x0: np.ndarray | None = None,
    num_steps: int = 10,
) -> dict:
    """NumPyro HMC with ``num_steps`` leapfrog steps per transition and its default step-size
    and diagonal mass-matrix adaptation (NumPyro has no trajectory-length adaptation). Passes
    ``trajectory_length=None``: with NumPyro's default ``2 pi`` the step size would be set to
    ``trajectory_length / num_steps`` and not adapted. As :func:`run_numpyro_nuts` otherwise."""
    return _run_numpyro(
        "HMC", target, num_chains, num_warmup, num_samples, seed, x0, num_steps=num_steps,
        trajectory_length=None,
    )  # fmt: skip


# --- BlackJAX ------------------------------------------------------------------------------


def run_blackjax_nuts(
    target: Target,
    num_chains: int = NUM_CHAINS,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    seed: int = 0,
    x0: np.ndarray | None = None,
) -> dict:
    """BlackJAX NUTS after ``blackjax.window_adaptation`` (Stan schedule, diagonal mass
    matrix, target acceptance 0.8).

    ``window_adaptation`` adapts one chain; as in BlackJAX's own multi-chain examples (the
    Sampling Book's ``jax.vmap(call_warmup)``), its ``run`` is vmapped over the chains, so each
    chain adapts independently and keeps its own step size and mass matrix; sampling then
    vmaps ``blackjax.nuts.build_kernel()`` over chains and per-chain parameters inside a
    ``jax.lax.scan``, the whole under one ``jax.jit``. ``num_grad_evals`` from
    ``info.num_integration_steps``.
    """
    jax = _jax()
    import blackjax
    from blackjax.adaptation.base import get_filter_adapt_info_fn

    log_density = target.jax_log_density()
    keep = {"num_integration_steps", "acceptance_rate", "is_divergent"}
    warmup = blackjax.window_adaptation(
        blackjax.nuts,
        log_density,
        is_mass_matrix_diagonal=True,
        target_acceptance_rate=0.8,
        adaptation_info_fn=get_filter_adapt_info_fn(info_keys=keep),
    )
    kernel = blackjax.nuts.build_kernel()

    def run(key, x0):
        key_warmup, key_sample = jax.random.split(key)
        warm_keys = jax.random.split(key_warmup, num_chains)
        (states, params), info = jax.vmap(lambda k, x: warmup.run(k, x, num_warmup))(warm_keys, x0)

        def one_step(states, key):
            keys = jax.random.split(key, num_chains)
            step = lambda k, s, p: kernel(k, s, log_density, **p)  # noqa: E731
            states, i = jax.vmap(step)(keys, states, params)
            return states, (
                states.position,
                i.num_integration_steps,
                i.acceptance_rate,
                i.is_divergent,
            )

        _, draws = jax.lax.scan(one_step, states, jax.random.split(key_sample, num_samples))
        warm = info.info.num_integration_steps.T, info.info.is_divergent
        return draws, warm, params["step_size"]

    x0 = jax.numpy.asarray(_start(target, num_chains, x0, seed))
    out, wall_s, _ = _compile_and_time(run, jax.random.key(seed), x0)
    (draws, steps, accept, divergent), (warm_steps, warm_divergent), step_size = out
    settings = {
        "kernel": "blackjax.nuts (max_num_doublings 10)",
        "target_accept_prob": 0.8,
        "mass_matrix": "diagonal",
        "warm-up": "blackjax.window_adaptation, its run vmapped over chains: each chain adapts "
        "its own step size and diagonal mass matrix (Stan schedule)",
    }
    return _result(
        "blackjax", "nuts", target, draws, wall_s, AOT_TIMING, warm_steps, steps,
        accept=accept, divergent=divergent, divergent_warmup=warm_divergent,
        step_size=step_size, settings=settings,
    )  # fmt: skip


def run_blackjax_chees(
    target: Target,
    num_chains: int = NUM_CHAINS,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    seed: int = 0,
    x0: np.ndarray | None = None,
    initial_step_size: float = 0.1,
    learning_rate: float = 0.025,
    mass_matrix_estimation: str | None = "diagonal",
) -> dict:
    """ChEES-HMC (Hoffman, Radul & Sountsov 2021): ``blackjax.chees_adaptation`` then
    ``blackjax.dynamic_hmc`` with the adapted parameters, vmapped over chains in a scan.

    ChEES adapts ONE step size and trajectory length for all chains from cross-chain
    statistics (dual averaging to a harmonic-mean acceptance of 0.651; Adam on the ChEES
    criterion, here ``optax.adam(learning_rate, b1=0, b2=0.95)``, TFP's defaults); the number
    of leapfrog steps is jittered by a Halton sequence in the iteration index, shared by all
    chains. ``mass_matrix_estimation="diagonal"`` (opt-in in BlackJAX 1.7, whose default
    ``None`` keeps the identity) pools all chains into one diagonal mass matrix, like the
    other peers' diagonal adaptation. ``num_grad_evals`` from ``info.num_integration_steps``;
    ``rerun()`` runs the compiled warm-up and sampling again (the same outputs).
    """
    jax = _jax()
    import blackjax
    import optax
    from blackjax.adaptation.base import get_filter_adapt_info_fn

    log_density = target.jax_log_density()
    keep = {"num_integration_steps", "acceptance_rate", "is_divergent"}
    warmup = blackjax.chees_adaptation(
        log_density,
        num_chains,
        adaptation_info_fn=get_filter_adapt_info_fn(info_keys=keep),
        mass_matrix_estimation=mass_matrix_estimation,
    )
    optim = optax.adam(learning_rate, b1=0.0, b2=0.95)

    def run(key, x0):
        key_warmup, key_sample = jax.random.split(key)
        (states, params), info = warmup.run(
            key_warmup, x0, initial_step_size, optim, num_warmup, max_sampling_steps=num_samples
        )
        step = blackjax.dynamic_hmc(log_density, **params).step

        def one_step(states, key):
            states, i = jax.vmap(step)(jax.random.split(key, num_chains), states)
            return states, (
                states.position,
                i.num_integration_steps,
                i.acceptance_rate,
                i.is_divergent,
            )

        _, draws = jax.lax.scan(one_step, states, jax.random.split(key_sample, num_samples))
        warm = info.info.num_integration_steps, info.info.is_divergent
        mean_steps = params["integration_steps_params"][0]
        return draws, warm, params["step_size"], mean_steps

    x0 = jax.numpy.asarray(_start(target, num_chains, x0, seed))
    out, wall_s, rerun = _compile_and_time(run, jax.random.key(seed), x0)
    (draws, steps, accept, divergent), (warm_steps, warm_divergent), step_size, mean_steps = out
    settings = {
        "kernel": "blackjax.dynamic_hmc with chees_adaptation's parameters",
        "target_accept_prob": "0.651 (harmonic mean over chains)",
        "mass_matrix": mass_matrix_estimation or "identity",
        "initial_step_size": initial_step_size,
        "optimizer": f"optax.adam({learning_rate}, b1=0, b2=0.95)",
        "warm-up": "blackjax.chees_adaptation: one step size, trajectory length (and mass "
        "matrix) shared by all chains, from cross-chain statistics",
    }
    return _result(
        "blackjax", "chees_hmc", target, draws, wall_s, AOT_TIMING, warm_steps, steps,
        accept=accept, divergent=divergent, divergent_warmup=warm_divergent,
        step_size=step_size, settings=settings,
        mean_num_integration_steps=float(mean_steps),
        trajectory_length=float(mean_steps * step_size),
        rerun=rerun,
    )  # fmt: skip


def blackjax_mala_throughput(
    num_chains: int = 4096,
    dim: int = DIM,
    step_size: float | None = None,
    num_steps: int = 200,
    seed: int = 0,
) -> dict:
    """Chain-steps/s of BlackJAX MALA on N(0, I_dim), float32.

    ``jax.jit`` of a ``lax.scan`` over ``num_steps`` vmapped ``blackjax.mala`` steps (fixed
    ``step_size``, default ``round(0.8 * dim ** (-1/3), 4)`` as genmcmc's benchmark; BlackJAX's
    convention is genmcmc's: ``x + eps grad + sqrt(2 eps) xi``). Draws are not stored: the scan
    returns the final state and the per-step mean acceptance. The states are initialised
    outside the timed call; the loop is compiled ahead of time, run once untimed, then timed.
    Returns ``chain_steps_per_s`` (= num_chains x num_steps / wall_s), ``steps_per_s``,
    ``wall_s``, ``accept`` and the settings.
    """
    jax = _jax()
    import blackjax

    jnp = jax.numpy
    step_size = round(0.8 * dim ** (-1 / 3), 4) if step_size is None else step_size
    mala = blackjax.mala(lambda x: -0.5 * jnp.sum(x * x), step_size)

    def run(key, states):
        def one_step(states, key):
            states, info = jax.vmap(mala.step)(jax.random.split(key, num_chains), states)
            return states, info.acceptance_rate.mean()

        return jax.lax.scan(one_step, states, jax.random.split(key, num_steps))

    x0 = jnp.asarray(initial_positions(num_chains, dim, seed))
    states = jax.block_until_ready(jax.jit(jax.vmap(mala.init))(x0))
    key = jax.random.key(seed)
    compiled = jax.jit(run).lower(key, states).compile()
    jax.block_until_ready(compiled(key, states))  # untimed run
    start = time.perf_counter()
    _, accept = jax.block_until_ready(compiled(key, states))
    wall_s = time.perf_counter() - start
    return {
        "library": "blackjax",
        "sampler": "mala",
        "chain_steps_per_s": num_chains * num_steps / wall_s,
        "steps_per_s": num_steps / wall_s,
        "wall_s": wall_s,
        "accept": float(np.mean(accept)),
        "num_chains": num_chains,
        "dim": dim,
        "num_steps": num_steps,
        "step_size": step_size,
        "timing": "compiled ahead of time, one untimed call, then one timed call of "
        f"{num_steps} steps (init outside), blocked on",
        "versions": versions(),
    }


# --- Pyro ----------------------------------------------------------------------------------


def run_pyro_nuts(
    target: Target,
    num_chains: int = 4,
    num_warmup: int = 500,
    num_samples: int = 500,
    seed: int = 0,
    x0: np.ndarray | None = None,
    max_tree_depth: int = 10,
) -> dict:
    """Pyro NUTS (``pyro.infer.mcmc.NUTS(potential_fn=...)`` + ``MCMC``), float32 torch, no
    JIT, chains run one after another in this process (Pyro's multi-chain CPU mode forks
    processes), each adapting its own step size and diagonal mass matrix (Stan schedule,
    target acceptance 0.8). Fewer chains and draws by default: Pyro runs one chain at a time
    in Python, so ``wall_s`` (the sum over chains; ``wall_s_per_chain`` each) grows with the
    chains, and ESS/s and ESS/grad from these draws are per-chain-normalised rates comparable
    with the vectorised peers'.

    Pyro records no leapfrog counts, so ``num_grad_evals`` counts calls of the potential with
    gradient (``potential_grad`` marks the input ``requires_grad``): every leapfrog step plus
    the initial gradient and the step-size heuristics (at the start and at each window).
    ``accept``: the kernel's mean acceptance statistic over the draws (private
    ``_mean_accept_prob``, read by a hook at the last draw). A tiny untimed run warms torch up.
    """
    import pyro
    import torch
    from pyro.infer.mcmc import MCMC, NUTS

    log_density = target.torch_log_density()
    x0 = torch.as_tensor(_start(target, num_chains, x0, seed))
    grads = [0]

    def potential(params):
        grads[0] += bool(params["x"].requires_grad)
        return -log_density(params["x"])

    def chain(index, warmup, samples):
        pyro.set_rng_seed(seed * 1000 + index)
        kernel = NUTS(
            potential_fn=potential,
            adapt_step_size=True,
            adapt_mass_matrix=True,
            full_mass=False,
            target_accept_prob=0.8,
            max_tree_depth=max_tree_depth,
        )
        steps, last = [], {}

        def hook(kernel, params, stage, i):
            steps.append(grads[0])
            if stage.startswith("Sample") and i == samples - 1:
                last.update(accept=kernel._mean_accept_prob, step_size=kernel.step_size)

        mcmc = MCMC(
            kernel,
            num_samples=samples,
            warmup_steps=warmup,
            initial_params={"x": x0[index].clone()},
            hook_fn=hook,
            disable_progbar=True,
        )
        grads[0] = 0
        start = time.perf_counter()
        mcmc.run()
        seconds = time.perf_counter() - start
        draws = mcmc.get_samples()["x"].detach().numpy()
        divergent = mcmc.diagnostics()["divergences"]["chain 0"]
        steps = np.diff(steps, prepend=0)  # the first also counts the set-up's gradients
        return draws, seconds, steps, len(divergent), last

    chain(0, 10, 10)  # untimed warm-up of torch/autograd
    runs = [chain(c, num_warmup, num_samples) for c in range(num_chains)]
    steps = np.stack([r[2] for r in runs], axis=1)
    settings = {
        "kernel": "pyro.infer.mcmc.NUTS(potential_fn=...), multinomial, max_tree_depth "
        f"{max_tree_depth}, jit_compile=False",
        "target_accept_prob": 0.8,
        "mass_matrix": "diagonal",
        "warm-up": "Pyro's Stan-style windowed adaptation, each chain on its own (chains run "
        "sequentially)",
        "torch_threads": torch.get_num_threads(),
    }
    return _result(
        "pyro", "nuts", target, np.stack([r[0] for r in runs], axis=1), sum(r[1] for r in runs),
        "each chain's MCMC.run() timed (no compilation: jit_compile=False) after a 10+10-step "
        "untimed run; wall_s is their sum", steps[:num_warmup], steps[num_warmup:],
        accept=[r[4]["accept"] for r in runs], divergent=[r[3] for r in runs],
        divergent_warmup=None, step_size=[r[4]["step_size"] for r in runs], settings=settings,
        lockstep=False,
        wall_s_per_chain=[r[1] for r in runs],
    )  # fmt: skip


RUNNERS = {
    "numpyro_nuts": run_numpyro_nuts,
    "numpyro_hmc": run_numpyro_hmc,
    "blackjax_nuts": run_blackjax_nuts,
    "blackjax_chees": run_blackjax_chees,
    "pyro_nuts": run_pyro_nuts,
}


# --- CLI -----------------------------------------------------------------------------------


def min_ess(draws: np.ndarray) -> float:
    """Smallest ``genmcmc.diagnostics.ess_bulk`` over the coordinates (float64)."""
    import torch

    from genmcmc.diagnostics import ess_bulk

    return float(ess_bulk(torch.tensor(draws, dtype=torch.float64)).min())


def _table(rows: list[dict]) -> str:
    cols = "target|peer|chains|draws|wall_s|grad evals|lockstep|min ESS|ESS/s|ESS/grad|accept|"
    lines = [f"| {cols.replace('|', ' | ')}div | step size | max abs mean err / sd |"]
    lines.append("|" + "---|" * (cols.count("|") + 3))
    for r in rows:
        err = "-" if r["mean_err"] is None else f"{r['mean_err']:.3f}"
        cells = [r["target"], f"{r['library']}_{r['sampler']}", r["num_chains"]]
        cells += [r["num_samples"], f"{r['wall_s']:.2f}", r["num_grad_evals"]]
        cells += [r["num_grad_evals_lockstep"], f"{r['ess']:.0f}", f"{r['ess'] / r['wall_s']:.0f}"]
        cells += [f"{r['ess'] / r['num_grad_evals']:.2e}", f"{r['accept']:.3f}", r["divergences"]]
        cells += [f"{r['step_size']:.3g}", err]
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny settings (a few minutes)")
    parser.add_argument("--peers", nargs="*", choices=sorted(RUNNERS), default=list(RUNNERS))
    args = parser.parse_args(argv)
    if args.quick:
        sizes = {"num_chains": 8, "num_warmup": 100, "num_samples": 100}
        pyro_sizes = {"num_chains": 2, "num_warmup": 50, "num_samples": 50}
        mala = {"num_chains": 4096, "num_steps": 20}
    else:
        sizes, pyro_sizes, mala = {}, {}, {}
    print("versions:", versions(), file=sys.stderr)
    rows, began = [], time.perf_counter()
    for target in targets():
        for name in args.peers:
            t0 = time.perf_counter()
            result = RUNNERS[name](target, **(pyro_sizes if name == "pyro_nuts" else sizes))
            result["ess"] = min_ess(result["draws"])
            result["mean_err"] = None
            if target.mean is not None:  # in posterior sds
                sd = np.sqrt(np.diag(target.cov))
                draws_mean = result["draws"].astype(np.float64).mean((0, 1))
                result["mean_err"] = float(np.abs((draws_mean - target.mean) / sd).max())
            rows.append(result)
            print(f"{target.name} {name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    print(_table(rows))
    throughput = blackjax_mala_throughput(**mala)
    print(
        f"\nblackjax MALA, {throughput['num_chains']} chains x d={throughput['dim']}, step size "
        f"{throughput['step_size']}: {throughput['chain_steps_per_s']:.3g} chain-steps/s "
        f"({throughput['num_steps']} steps in {throughput['wall_s']:.3f} s, accept "
        f"{throughput['accept']:.3f})"
    )
    print(f"total {time.perf_counter() - began:.0f} s; load average {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
