"""ChEES-HMC: HMC whose trajectory length is adapted across many chains (Hoffman, Radul &
Sountsov 2021, https://proceedings.mlr.press/v130/hoffman21a.html).

Each transition is an HMC transition of ``ceil(h · T / ε)`` leapfrog steps, where ``T`` is
the trajectory length and ``h ∈ (0, 1)`` a jitter shared by all chains — the base-2 Halton
(van der Corput) sequence of the transition count, as in the paper. All chains take the same
number of steps, so no lane of a batched evaluation idles (NUTS's ragged trees keep most lanes
waiting for the deepest tree); this is the adaptation made for hundreds of chains on one
accelerator.

Warm-up (:class:`ChEESAdaptation`) is ``hmc``'s windowed adaptation with two changes from the
paper: the step size follows the *harmonic* mean of the chains' acceptance probabilities
toward 0.651 (Beskos et al. 2013's optimum, https://arxiv.org/abs/1001.4460), and ``log T``
climbs the ChEES criterion — the change in the expected squared distance of the chains from
their mean, ``¼ E[(|x' − E x'|² − |x − E x|²)²]`` — by Adam on an unbiased per-transition
gradient estimate from all chains (``β₁ = 0, β₂ = 0.95``, learning rate 0.025, steps clipped
to ±0.35, as TFP's implementation). Distances are measured in the metric (whitened), so the
criterion is the one of the preconditioned target. ``T`` starts again from its initial value
at every new metric, and the final ``T`` is the average of ``log T`` since the last metric
window (weights ``t^-½``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch
from torch import Tensor

from genmcmc.samplers.adaptation import WindowAdaptation
from genmcmc.samplers.base import Sampler, sum_event
from genmcmc.samplers.hmc import HMC, HMCState, hmc_transition, one_step_hmc
from genmcmc.samplers.metric import check_metric_shape, metric_of, validate_metric_fields
from genmcmc.validation import check_bool, check_count, check_positive

__all__ = ["ChEES", "ChEESState", "ChEESInfo", "ChEESAdaptation", "halton"]

# Adam on log T (the paper's and TFP's constants).
LEARNING_RATE = 0.025
BETA2 = 0.95  # β₁ = 0: no momentum
ADAM_EPS = 1e-8
LOG_UPDATE_CLIP = 0.35  # at most a factor e^0.35 ≈ 1.4 per transition
AVERAGE_DECAY = 0.5  # weight t^-0.5 of the t-th iterate in the average of log T


class ChEESState(NamedTuple):
    position: Tensor  # [C, *event]
    log_prob: Tensor  # [C]
    score: Tensor  # [C, *event]
    iteration: int  # transitions so far: the Halton index of the next jitter


class ChEESInfo(NamedTuple):
    accept_prob: Tensor  # [C] min(1, exp(−ΔH)); 0 when ΔH is not finite
    accepted: Tensor  # [C] bool
    divergent: Tensor  # [C] bool, ΔH > divergence_threshold or not finite
    energy_error: Tensor  # [C] ΔH = H(end) − H(start)
    energy: Tensor  # [C] H of the state kept (with its momentum), for E-BFMI
    num_nonfinite: Tensor  # [C] int, 1 where the trajectory reached a NaN/inf value
    num_integration_steps: Tensor  # [C] int64, leapfrog steps of this transition
    jitter: Tensor  # [C] the Halton jitter h of this transition (steps = ceil(h T / ε))
    # state-shaped, for the adaptation; sample() keeps only the [C] fields above
    proposal: Tensor  # [C, *event] the trajectory's end point, accepted or not
    proposal_momentum: Tensor  # [C, *event] its momentum


def halton(index: int, base: int = 2) -> float:
    """The ``index``-th (≥ 1) element of the van der Corput sequence in ``base``: 1/2, 1/4,
    3/4, 1/8, … — evenly spread points of (0, 1)."""
    value, fraction = 0.0, 1.0 / base
    while index > 0:
        value += fraction * (index % base)
        index //= base
        fraction /= base
    return value


@dataclass(frozen=True)
class ChEES(Sampler):
    """Jittered HMC with ChEES trajectory-length adaptation.

    Args:
        step_size: leapfrog step ε, float or ``[C]`` tensor.
        trajectory_length: T, the longest integration time (a transition integrates h·T).
        max_num_steps: cap on the leapfrog steps of one transition (T is kept ≤ this · ε).
        inverse_mass_matrix, metric: as ``hmc``'s (diagonal or dense M⁻¹).
        adapt_step_size, adapt_mass_matrix, per_chain_step_size: warm-up, as ``hmc``'s.
        adapt_trajectory_length: climb the ChEES criterion during warm-up.
        target_accept: goal of the harmonic-mean acceptance (0.651).
        learning_rate: Adam's rate on log T.
        divergence_threshold: energy error beyond which a transition is divergent.
        compile: take each leapfrog step through ``torch.compile`` (its number of steps
            changes every transition, so not the whole transition as ``hmc``).
    """

    step_size: float | Tensor = 0.1
    trajectory_length: float | Tensor = 1.0
    max_num_steps: int = 1000
    inverse_mass_matrix: Tensor | None = None
    metric: str = "diag"
    adapt_step_size: bool = True
    adapt_mass_matrix: bool = True
    adapt_trajectory_length: bool = True
    per_chain_step_size: bool = False
    target_accept: float = 0.651
    learning_rate: float = LEARNING_RATE
    divergence_threshold: float = 1000.0
    compile: bool = False

    name: ClassVar[str] = "chees"
    requires: ClassVar[frozenset[str]] = frozenset({"log_prob"})
    adjusted: ClassVar[bool] = True

    def __post_init__(self):
        validate_metric_fields(self)
        check_positive("trajectory_length", self.trajectory_length)
        if isinstance(self.trajectory_length, Tensor) and self.trajectory_length.ndim:
            raise ValueError("trajectory_length is shared by all chains: a float or 0-d tensor")
        check_count("max_num_steps", self.max_num_steps)
        check_positive("learning_rate", self.learning_rate)
        check_positive("divergence_threshold", self.divergence_threshold)
        check_bool("compile", self.compile)

    def num_grad_evals(self, info: ChEESInfo) -> Tensor:
        return info.num_integration_steps

    def init(self, x0: Tensor, target: object) -> ChEESState:
        x0, lp, s = self.initial_values(x0, target, log_prob=True, score=True)
        check_metric_shape(self.inverse_mass_matrix, self.metric, x0)
        return ChEESState(x0, lp, s, 0)

    def num_steps(self, jitter: float, like: Tensor) -> tuple[int, Tensor | None]:
        """The leapfrog steps ``ceil(jitter · T / ε)`` (within ``1..max_num_steps``) of a
        transition: ``(the most, [C] per chain or None when all chains take the most)``.
        Frozen float parameters need no host sync; tensors (during warm-up, or a ``[C]``
        step size) need one per transition."""
        eps, length = self.step_size, self.trajectory_length
        if not isinstance(eps, Tensor) and not isinstance(length, Tensor):
            return min(max(math.ceil(jitter * length / eps), 1), self.max_num_steps), None
        eps = torch.as_tensor(eps, device=like.device, dtype=like.dtype)
        steps = torch.ceil(jitter * length / eps).clamp(1, self.max_num_steps).long()
        steps = steps.expand(like.shape[0])
        return int(steps.max()), steps

    def step(
        self, state: ChEESState, target: object, generator: torch.Generator
    ) -> tuple[ChEESState, ChEESInfo]:
        jitter = halton(state.iteration + 1)
        longest, per_chain = self.num_steps(jitter, state.log_prob)
        hmc_state = HMCState(state.position, state.log_prob, state.score)
        new, info, end = hmc_transition(self, hmc_state, target, generator, longest, per_chain)
        jitters = torch.full_like(state.log_prob, jitter)
        info = ChEESInfo(*info, jitters, end.position, end.momentum)
        return ChEESState(*new, state.iteration + 1), info

    def heuristic_kernel(self) -> HMC:
        return one_step_hmc(self)

    def adaptation(self, num_warmup, state, target, generator):
        adapts = self.adapt_step_size or self.adapt_mass_matrix or self.adapt_trajectory_length
        if num_warmup < 1 or not adapts:
            return None
        return ChEESAdaptation(self, state, target, generator, num_warmup)


class ChEESAdaptation(WindowAdaptation):
    """Stan's windows for the metric, dual averaging of the step size on the harmonic-mean
    acceptance, and Adam ascent of log T on the ChEES criterion."""

    def __init__(self, sampler: ChEES, state, target, generator, num_warmup: int):
        super().__init__(sampler, state, target, generator, num_warmup)
        x = state.position
        self.adapt_trajectory_length = sampler.adapt_trajectory_length
        self.max_num_steps, self.learning_rate = sampler.max_num_steps, sampler.learning_rate
        length = torch.as_tensor(sampler.trajectory_length, device=x.device, dtype=x.dtype)
        self.initial_log_length = length.log()
        self.previous_position = x
        self._restart_length()

    def _restart_length(self) -> None:
        """Start log T, Adam and the average again from the initial T (at every new metric:
        the optimum T is that of the whitened target, and T adapted to the old metric can be
        far from it — for a badly scaled target, by the ratio of its scales)."""
        self.log_length = self.initial_log_length
        self.adam_v = torch.zeros_like(self.log_length)
        self.adam_count = 0
        self.average_count = 0
        self.log_length_avg = torch.zeros_like(self.log_length)

    def accept_statistic(self, info: ChEESInfo) -> Tensor:
        """The harmonic mean of the non-divergent chains' acceptance (per chain when the step
        size is per chain)."""
        if self.dual.per_chain:
            return info.accept_prob
        keep = ~info.divergent
        inverse = torch.where(keep, 1.0 / info.accept_prob, 0.0).sum() / keep.sum().clamp(min=1)
        harmonic = torch.nan_to_num(1.0 / inverse, nan=0.0, posinf=0.0)
        return harmonic.expand(info.accept_prob.shape)

    def update(self, sampler: ChEES, state, info: ChEESInfo) -> ChEES:
        sampler = super().update(sampler, state, info)
        if self.adapt_trajectory_length:
            sampler = self._update_length(sampler, info)
        self.previous_position = state.position
        return sampler

    def _update_length(self, sampler: ChEES, info: ChEESInfo) -> ChEES:
        """One Adam ascent step of log T on the ChEES gradient estimate."""
        metric = metric_of(sampler, info.proposal)
        weight = torch.where(info.divergent, 0.0, info.accept_prob)
        weight = torch.nan_to_num(weight, nan=0.0)
        w = weight.reshape(weight.shape + (1,) * (info.proposal.ndim - 1))
        proposal_mean = (w * info.proposal).sum(0) / weight.sum().clamp(min=1e-20)
        proposal = info.proposal - proposal_mean
        initial = self.previous_position - self.previous_position.mean(0)
        spread_change = metric.inverse_quadratic(proposal) - metric.inverse_quadratic(initial)
        # d/dT |x'(hT) − m|² in the metric: 2 h (x' − m)ᵀ Σ⁻¹ Σ p' = 2 h (x' − m) · p'
        speed = sum_event(proposal * info.proposal_momentum)
        per_chain = info.jitter * spread_change * speed * self.log_length.exp()  # d/d log T
        per_chain = torch.where(torch.isfinite(per_chain), per_chain, 0.0)
        gradient = (weight * per_chain).sum() / weight.sum().clamp(min=1e-20)
        self.adam_count += 1
        self.adam_v = BETA2 * self.adam_v + (1 - BETA2) * gradient.square()
        v_hat = self.adam_v / (1 - BETA2**self.adam_count)
        step = (self.learning_rate * gradient / (v_hat.sqrt() + ADAM_EPS)).clamp(
            -LOG_UPDATE_CLIP, LOG_UPDATE_CLIP
        )
        # unclamped: the steps ceil(h T / ε) are kept within 1..max_num_steps instead, so an
        # early, oversized dual-averaging step cannot drag T along
        self.log_length = self.log_length + torch.nan_to_num(step, nan=0.0)
        self.average_count += 1
        weight_t = self.average_count ** (-AVERAGE_DECAY)
        self.log_length_avg = weight_t * self.log_length + (1 - weight_t) * self.log_length_avg
        return sampler.with_adapted(trajectory_length=self.log_length.exp())

    def end_window(self, sampler, state):
        self._restart_length()
        sampler = sampler.with_adapted(trajectory_length=self.log_length.exp())
        return super().end_window(sampler, state)

    def final(self, sampler: ChEES) -> ChEES:
        sampler = super().final(sampler)
        if not self.adapt_trajectory_length or not self.average_count:
            return sampler
        length = float(self.log_length_avg.exp())
        if not math.isfinite(length):
            return sampler
        return sampler.with_adapted(trajectory_length=length)
