"""Hamiltonian Monte Carlo (Duane et al. 1987; Neal 2011, https://arxiv.org/abs/1206.1901).

Each step draws a momentum ``p ~ N(0, M)``, integrates ``num_steps`` leapfrog steps and
accepts the end point with probability ``min(1, exp(−ΔH))``. A transition whose energy error
exceeds ``divergence_threshold`` (Stan's 1000) or is not finite is flagged divergent.

Warm-up is Stan's windowed adaptation (:class:`~genmcmc.samplers.adaptation.WindowAdaptation`):
the step size is dual-averaged toward ``target_accept`` (0.8) throughout, starting from
Stan's heuristic; the metric ``M⁻¹`` (diagonal or dense) is the regularised covariance of
the draws in each slow window (75 / 25, 50, 100, … / 50). The metric pools every chain's
draws; the step size is shared (the acceptance averaged over chains) or, with
``per_chain_step_size``, adapted per chain.

With ``wrap=True`` the chains live on the unit torus ``[0, 1)^event`` (primary sample
space): every leapfrog drift is wrapped, ``x ← wrap(x + ε Σ p)``. A translation on the torus
is volume-preserving and reversible, so the Metropolis test with the usual energy stays exact
for the target read as a function on the torus (its log_prob is only evaluated on
``[0, 1)``; a density that jumps at a face is still sampled exactly, only with lower
acceptance there).

``compile=True`` runs the transition through ``torch.compile`` (:func:`compiled_hmc_kernel`,
its leapfrog loop unrolled; the momentum and the Metropolis uniforms are drawn eagerly from
the generator): the same random stream, equal chains up to rounding, several times the
transitions per second on small batches once compiled (docs/samplers.md).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch
from torch import Tensor

from genmcmc.compiling import compiled
from genmcmc.samplers.adaptation import WindowAdaptation
from genmcmc.samplers.base import (
    Sampler,
    all_finite,
    metropolis,
    nonfinite_proposal,
    per_chain,
    randn_like,
    select,
    uniform,
)
from genmcmc.samplers.integrators import (
    Trajectory,
    compiled_leapfrog_step,
    integrate,
    leapfrog_step,
)
from genmcmc.samplers.metric import Metric, check_metric_shape, metric_of, validate_metric_fields
from genmcmc.samplers.proposals import on_unit_torus
from genmcmc.validation import check_bool, check_count, check_positive

__all__ = [
    "HMC",
    "HMCState",
    "HMCInfo",
    "compiled_hmc_kernel",
    "hmc_kernel",
    "hmc_transition",
    "one_step_hmc",
]


class HMCState(NamedTuple):
    position: Tensor  # [C, *event]
    log_prob: Tensor  # [C]
    score: Tensor  # [C, *event]


class HMCInfo(NamedTuple):
    accept_prob: Tensor  # [C] min(1, exp(−ΔH)); 0 when ΔH is not finite
    accepted: Tensor  # [C] bool
    divergent: Tensor  # [C] bool, ΔH > divergence_threshold or not finite
    energy_error: Tensor  # [C] ΔH = H(end) − H(start)
    energy: Tensor  # [C] H of the state kept (with its momentum), for E-BFMI
    num_nonfinite: Tensor  # [C] int, 1 where the trajectory reached a NaN/inf log_prob or score
    num_integration_steps: Tensor  # [C] int64, leapfrog steps taken (jittered or num_steps)


@dataclass(frozen=True)
class HMC(Sampler):
    """HMC with a diagonal or dense metric.

    Args:
        step_size: leapfrog step ε, float or ``[C]`` tensor.
        num_steps: leapfrog steps per transition (the maximum when jittered).
        jitter_num_steps: draw each chain's number of steps uniformly from ``1..num_steps``
            at every transition (breaks periodic trajectories; costs ``num_steps`` evaluations).
        inverse_mass_matrix: M⁻¹. ``metric="diag"``: a diagonal of the event shape (shared) or
            ``[C, *event]``; ``metric="dense"``: a ``[D, D]`` matrix; ``None`` is the identity.
        metric: ``"diag"`` (Stan's diag_e) or ``"dense"`` (dense_e) — what warm-up estimates.
        adapt_step_size, adapt_mass_matrix: what the warm-up adapts.
        per_chain_step_size: adapt one step size per chain (a ``[C]`` result) instead of one
            shared by all chains.
        target_accept: dual-averaging goal.
        divergence_threshold: energy error beyond which a transition is divergent.
        wrap: positions on the unit torus ``[0, 1)^event`` (see the module docstring);
            ``x0`` must lie in ``[0, 1]``. The mass-matrix warm-up estimates the variance of
            the wrapped coordinates, which overstates the spread of a law that straddles a
            face (mass near 0 and near 1): use ``adapt_mass_matrix=False`` then, or when the
            law spreads over the whole torus.
        compile: the transition through ``torch.compile`` (the module docstring).
    """

    step_size: float | Tensor = 0.1
    num_steps: int = 10
    jitter_num_steps: bool = False
    inverse_mass_matrix: Tensor | None = None
    metric: str = "diag"
    adapt_step_size: bool = True
    adapt_mass_matrix: bool = True
    per_chain_step_size: bool = False
    target_accept: float = 0.8
    divergence_threshold: float = 1000.0
    wrap: bool = False
    compile: bool = False

    name: ClassVar[str] = "hmc"
    requires: ClassVar[frozenset[str]] = frozenset({"log_prob"})
    adjusted: ClassVar[bool] = True

    def __post_init__(self):
        validate_metric_fields(self)
        check_count("num_steps", self.num_steps)
        check_positive("divergence_threshold", self.divergence_threshold)
        check_bool("wrap", self.wrap)
        check_bool("compile", self.compile)

    @property
    def grads_per_step(self) -> int:
        return self.num_steps

    def num_grad_evals(self, info: HMCInfo) -> int | Tensor:
        return info.num_integration_steps if self.jitter_num_steps else self.num_steps

    def init(self, x0: Tensor, target: object) -> HMCState:
        if self.wrap:
            x0 = on_unit_torus(x0, target, self.name)
        x0, lp, s = self.initial_values(x0, target, log_prob=True, score=True)
        check_metric_shape(self.inverse_mass_matrix, self.metric, x0)
        return HMCState(x0, lp, s)

    def step(
        self, state: HMCState, target: object, generator: torch.Generator
    ) -> tuple[HMCState, HMCInfo]:
        steps = None
        if self.jitter_num_steps:
            x = state.position
            steps = torch.randint(
                1, self.num_steps + 1, (x.shape[0],), generator=generator, device=x.device
            )
        return hmc_transition(
            self, state, target, generator, self.num_steps, steps, wrap=self.wrap, unroll=True
        )[:2]

    def heuristic_kernel(self) -> HMC:
        return one_step_hmc(self, wrap=self.wrap)

    def adaptation(self, num_warmup, state, target, generator):
        if num_warmup < 1 or not (self.adapt_step_size or self.adapt_mass_matrix):
            return None
        return WindowAdaptation(self, state, target, generator, num_warmup)


def one_step_hmc(sampler, wrap: bool = False) -> HMC:
    """HMC of one leapfrog step with ``sampler``'s step size and metric (on the unit torus
    with ``wrap``): the kernel whose acceptance Stan's step-size heuristic probes for
    ``hmc``, ``nuts`` and ``chees``."""
    return HMC(
        step_size=sampler.step_size,
        num_steps=1,
        inverse_mass_matrix=sampler.inverse_mass_matrix,
        metric=sampler.metric,
        adapt_step_size=False,
        adapt_mass_matrix=False,
        divergence_threshold=sampler.divergence_threshold,
        wrap=wrap,
        compile=sampler.compile,
    )


def hmc_transition(
    sampler,
    state: HMCState,
    target: object,
    generator: torch.Generator,
    num_steps: int,
    steps_per_chain: Tensor | None = None,
    wrap: bool = False,
    unroll: bool = False,
) -> tuple[HMCState, HMCInfo, Trajectory]:
    """One HMC transition of ``num_steps`` leapfrog steps (``steps_per_chain [C]`` stops each
    chain after its own number; ``wrap``: on the unit torus) with the sampler's
    ``step_size``, metric, ``divergence_threshold`` and ``compile``: the new state, its Info
    and the trajectory's end (accepted or not). ``hmc`` and ``chees`` share it; with
    ``unroll`` (``hmc``'s fixed ``num_steps``) a compiled transition is one graph
    (:func:`compiled_hmc_kernel`), otherwise its leapfrog steps are compiled one by one."""
    x = state.position
    noise, u = randn_like(x, generator), uniform(state.log_prob, generator)
    eps = per_chain(sampler.step_size, x)
    kernel, step = hmc_kernel, leapfrog_step
    if sampler.compile:  # a tensor step size: a float would be baked into the graph
        eps = torch.as_tensor(eps, dtype=x.dtype, device=x.device)
        if unroll:
            kernel = compiled_hmc_kernel()
        else:
            step = compiled_leapfrog_step()
    metric, threshold = metric_of(sampler, x), sampler.divergence_threshold
    args = (state, noise, u, eps, metric, num_steps, steps_per_chain, wrap, threshold)
    return kernel(step, target, *args)


def hmc_kernel(
    step,
    target: object,
    state: HMCState,
    noise: Tensor,
    u: Tensor,
    eps: float | Tensor,
    metric: Metric,
    num_steps: int,
    steps_per_chain: Tensor | None,
    wrap: bool,
    divergence_threshold: float,
) -> tuple[HMCState, HMCInfo, Trajectory]:
    """:func:`hmc_transition` from standard normal ``noise [C, *event]`` (the momentum's)
    and the Metropolis test's uniforms ``u [C]``, with leapfrog steps ``step``."""
    x = state.position
    momentum = metric.momentum(noise)
    end = integrate(
        step, target, x, momentum, state.score, eps, metric, num_steps, steps_per_chain, wrap
    )
    energy_start = -state.log_prob + metric.kinetic_energy(momentum)
    energy_end = -end.log_prob + metric.kinetic_energy(end.momentum)
    energy_error = energy_end - energy_start
    nonfinite = nonfinite_proposal(end.log_prob, end.score) | ~all_finite(end.position)
    divergent = ~torch.isfinite(energy_error) | (energy_error > divergence_threshold)
    accept_prob, accepted = metropolis(-energy_error, u, nonfinite)
    new_state = HMCState(
        select(accepted, end.position, x),
        torch.where(accepted, end.log_prob, state.log_prob),
        select(accepted, end.score, state.score),
    )
    if steps_per_chain is None:
        steps_per_chain = torch.full((x.shape[0],), num_steps, device=x.device)
    info = HMCInfo(
        accept_prob,
        accepted,
        divergent | nonfinite,
        energy_error,
        torch.where(accepted, energy_end, energy_start),
        nonfinite.long(),
        steps_per_chain,
    )
    return new_state, info, end


UNROLLED = {"realize_opcount_threshold": 8, "realize_cpu_opcount_threshold": 8}
"""Inductor options of :func:`compiled_hmc_kernel`: store intermediate values every few
operations (inlining the unrolled trajectory into each later step makes compilation time
grow exponentially with the number of steps)."""


@functools.cache
def compiled_hmc_kernel() -> Callable:
    """:func:`hmc_kernel` through :func:`~genmcmc.compiling.compiled`: the whole transition,
    its leapfrog loop unrolled, as one graph per ``num_steps``."""
    return compiled(hmc_kernel, "the HMC transition", options=UNROLLED)
