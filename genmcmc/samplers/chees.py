"""ChEES-HMC: HMC whose trajectory length is adapted across many chains (Hoffman, Radul &
Sountsov 2021, https://proceedings.mlr.press/v130/hoffman21a.html).

Each transition is an HMC transition of ``ceil(h · T / ε)`` leapfrog steps, where ``T`` is
the trajectory length and ``h ∈ (0, 1)`` a jitter shared by all chains — the base-2 Halton
(van der Corput) sequence of the transition count, as in the paper. All chains take the same
number of steps, so no lane of a batched evaluation idles (NUTS's ragged trees keep most lanes
waiting for the deepest tree); this is the adaptation made for hundreds of chains on one
accelerator.

Warm-up (:class:`ChEESAdaptation`) is ``hmc``'s windowed adaptation with two changes:
the step size follows the *harmonic* mean of the chains' acceptance probabilities
toward 0.651 (Beskos et al. 2013's optimum, https://arxiv.org/abs/1001.4460) by one dual
averaging through the whole warm-up (no restart at a new metric), and ``log T``
climbs the ChEES criterion — the change in the expected squared distance of the chains from
their mean, ``¼ E[(|x' − E x'|² − |x − E x|²)²]`` — by Adam on an unbiased per-transition
gradient estimate from all chains (``β₁ = 0, β₂ = 0.95``, learning rate 0.025, steps clipped
to ±0.35, as TFP's implementation). Distances are measured in the metric (whitened), so the
criterion is the one of the preconditioned target. ``T`` starts again from its initial value
at every new metric, and the final ``T`` is the average of ``log T`` since the last metric
window (weights ``t^-½``).

The criterion is dominated by the bulk of the coordinates, so a direction that the metric
leaves slow (a correlation a diagonal metric cannot remove) gets too short a trajectory.
With ``length_floor`` the trajectory length consumed is at least a quarter period of that
direction, ``T ≥ (π/2) √λ_max``, where ``λ_max`` is the largest eigenvalue of the window's
covariance whitened by the new metric (the floor BlackJAX's ``chees_adaptation`` applies
since 1.7; the criterion's own state is not floored). Events of up to
``FLOOR_MAX_SIZE`` coordinates: the windows then keep the full covariance (``C D²`` per
step).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch
from torch import Tensor
from torch.utils._pytree import tree_map

from genmcmc.compiling import compiled, scan
from genmcmc.samplers.adaptation import WindowAdaptation
from genmcmc.samplers.base import Sampler, per_chain, sum_event
from genmcmc.samplers.hmc import (
    HMC,
    HMCState,
    StreamedAdaptation,
    hmc_kernel,
    hmc_transition,
    mark_run_length,
    one_step_hmc,
    streamed_updates,
    transition_draws,
)
from genmcmc.samplers.integrators import leapfrog_step
from genmcmc.samplers.metric import (
    Metric,
    check_metric_shape,
    explicit_metric_of,
    metric_of,
    validate_metric_fields,
)
from genmcmc.validation import check_bool, check_count, check_positive

__all__ = [
    "ChEES",
    "ChEESState",
    "ChEESInfo",
    "ChEESAdaptation",
    "TrajectoryLengthState",
    "chees_scan",
    "chees_steps",
    "compiled_chees_scan",
    "floored_length",
    "halton",
    "harmonic_accept",
    "trajectory_length_update",
]

# Adam on log T (the paper's and TFP's constants).
LEARNING_RATE = 0.025
BETA2 = 0.95  # β₁ = 0: no momentum
ADAM_EPS = 1e-8
LOG_UPDATE_CLIP = 0.35  # at most a factor e^0.35 ≈ 1.4 per transition
AVERAGE_DECAY = 0.5  # weight t^-0.5 of the t-th iterate in the average of log T
FLOOR_MAX_SIZE = 1024  # events beyond this many coordinates keep no [D, D] covariance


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


class TrajectoryLengthState(NamedTuple):
    """Adam's ascent of log T on the ChEES criterion (0-d tensors)."""

    log_length: Tensor  # the iterate
    adam_v: Tensor  # Adam's second moment of the gradient
    log_length_avg: Tensor  # the t^-½-weighted average of the iterates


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
        length_floor: keep T at least a quarter period of the slowest whitened direction
            (the module docstring).
        target_accept: goal of the harmonic-mean acceptance (0.651).
        learning_rate: Adam's rate on log T.
        divergence_threshold: energy error beyond which a transition is divergent.
        compile: run the transitions through ``torch.compile``: ``sample()`` hands runs of
            them to :meth:`scan` (each transition's leapfrog steps a compiled while loop,
            the warm-up's updates streamed in the loop); ``step`` alone compiles each
            leapfrog step.
    """

    step_size: float | Tensor = 0.1
    trajectory_length: float | Tensor = 1.0
    max_num_steps: int = 1000
    inverse_mass_matrix: Tensor | None = None
    metric: str = "diag"
    adapt_step_size: bool = True
    adapt_mass_matrix: bool = True
    adapt_trajectory_length: bool = True
    length_floor: bool = True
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
        check_bool("length_floor", self.length_floor)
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
        steps = self.steps_per_chain(jitter, like)
        if isinstance(steps, int):
            return steps, None
        if not steps.ndim:
            return int(steps), None
        return int(steps.max()), steps

    @property
    def counts_on_host(self) -> bool:
        """Float (frozen) step size and T: the number of steps is known without a sync."""
        return not isinstance(self.step_size, Tensor) and not isinstance(
            self.trajectory_length, Tensor
        )

    def steps_per_chain(self, jitter: float, like: Tensor) -> int | Tensor:
        """:meth:`num_steps`' count without a sync: an int for float parameters, else the
        tensor of :func:`chees_steps` (``[C]`` for a per-chain step size)."""
        eps, length = self.step_size, self.trajectory_length
        if self.counts_on_host:
            return min(max(math.ceil(jitter * length / eps), 1), self.max_num_steps)
        kind = {"device": like.device, "dtype": like.dtype}
        jitter, length, eps = (torch.as_tensor(v, **kind) for v in (jitter, length, eps))
        return chees_steps(jitter, length, eps, self.max_num_steps)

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

    @property
    def scans(self) -> bool:
        """``sample()`` runs this sampler's transitions through :meth:`scan` (``compile``)."""
        return self.compile

    def scan(
        self,
        state: ChEESState,
        target: object,
        generator: torch.Generator,
        num_transitions: int,
        adaptation: ChEESAdaptation | None = None,
        store: bool = True,
    ) -> tuple[ChEES, ChEESState, ChEESInfo, Tensor | None]:
        """``num_transitions`` steps in one compiled loop, as ``hmc``'s :meth:`HMC.scan`
        (each transition's leapfrog steps in a while loop; with ``adaptation`` also its
        trajectory-length update). Info's state-shaped fields are ``None``."""
        x, lp = state.position, state.log_prob
        k = num_transitions
        noise, u = transition_draws(x, lp, k, generator)
        jitters = [halton(state.iteration + i) for i in range(1, k + 1)]
        kind = {"device": x.device, "dtype": x.dtype}
        eps = torch.as_tensor(self.step_size, **kind)
        length = torch.as_tensor(self.trajectory_length, **kind)
        streamed = StreamedAdaptation.of(adaptation, x, k)
        adapt_length = adaptation is not None and adaptation.adapt_trajectory_length
        frozen = self.counts_on_host
        steps = torch.zeros(k, dtype=torch.long)
        if frozen:  # as step() counts them, on the host
            steps = torch.tensor([self.steps_per_chain(h, lp) for h in jitters])
        # stand-ins; no two arguments may be one tensor (dynamo then fails on a later call)
        lengths = TrajectoryLengthState(*(x.new_zeros(()) for _ in range(3)))
        length_schedule, floor = x.new_zeros((k, 3)), x.new_zeros(())
        if adapt_length:
            lengths, floor = adaptation.length, adaptation.floor
            count = adaptation.length_count
            length_schedule = x.new_tensor(
                [trajectory_length_schedule(count + i) for i in range(1, k + 1)]
            )
        settings = ChEESScan(
            explicit_metric_of(self, x),
            self.max_num_steps,
            not frozen,
            self.divergence_threshold,
            streamed.adapt_step_size,
            self.target_accept,
            self.per_chain_step_size,
            streamed.adapt_metric,
            streamed.dense,
            adapt_length,
            self.learning_rate,
            store,
        )
        jitter = x.new_tensor(jitters)
        draws = (noise, u, jitter, steps.to(x.device), *streamed.schedules, length_schedule)
        mark_run_length(draws, k)
        args = (settings, HMCState(*state[:3]), eps, length, floor)
        new, eps, dual, welford, lengths, out = compiled_chees_scan()(
            leapfrog_step, target, *args, streamed.dual, streamed.welford, tuple(lengths), draws
        )
        info = ChEESInfo(*out[:8], None, None)
        positions = out[8] if store else None
        new_state = ChEESState(*new, state.iteration + k)
        sampler = self
        if adapt_length:
            lengths = TrajectoryLengthState(*lengths)
            sampler = adaptation.set_length(self, lengths, k, new_state.position)
        sampler = streamed.advance(sampler, new_state, k, dual, welford, eps)
        return sampler, new_state, info, positions

    def heuristic_kernel(self) -> HMC:
        return one_step_hmc(self)

    def adaptation(self, num_warmup, state, target, generator):
        adapts = self.adapt_step_size or self.adapt_mass_matrix or self.adapt_trajectory_length
        if num_warmup < 1 or not adapts:
            return None
        return ChEESAdaptation(self, state, target, generator, num_warmup)


class ChEESAdaptation(WindowAdaptation):
    """Stan's windows for the metric, dual averaging of the step size on the harmonic-mean
    acceptance, and Adam ascent of log T on the ChEES criterion.

    One dual averaging runs through the whole warm-up, as BlackJAX's ``chees_adaptation``:
    the harmonic mean of 64 chains' acceptance is too noisy for a restart to settle in Stan's
    50-step terminal window (restarting, the 500-step warm-up of the benchmark's targets
    ended 0.07–0.29 above the 0.651 it aims at, and used up to 29% more gradients per ESS)."""

    restarts_step_size = False

    def __init__(self, sampler: ChEES, state, target, generator, num_warmup: int):
        super().__init__(sampler, state, target, generator, num_warmup)
        x = state.position
        self.adapt_trajectory_length = sampler.adapt_trajectory_length
        self.learning_rate = sampler.learning_rate
        length = torch.as_tensor(sampler.trajectory_length, device=x.device, dtype=x.dtype)
        self.initial_log_length = length.log()
        self.floor = torch.zeros_like(length)
        self.previous_position = x
        self._restart_length()

    def start(self, sampler: ChEES) -> ChEES:
        return self._as_tensors(super().start(sampler))

    def _as_tensors(self, sampler: ChEES) -> ChEES:
        """The adapted step size and T as tensors through the warm-up, so that every warm-up
        transition counts its steps from tensors (:func:`chees_steps`), as the scanned loop
        does."""
        like = self.initial_log_length
        kind = {"device": like.device, "dtype": like.dtype}
        changes = {}
        if self.adapt_step_size:
            changes["step_size"] = torch.as_tensor(sampler.step_size, **kind)
        if self.adapt_trajectory_length:
            changes["trajectory_length"] = torch.as_tensor(sampler.trajectory_length, **kind)
        return sampler.with_adapted(**changes)

    def keeps_full_covariance(self, sampler: ChEES, x: Tensor) -> bool:
        return sampler.length_floor and x[0].numel() <= FLOOR_MAX_SIZE

    def consumed_length(self, log_length: Tensor) -> Tensor:
        return floored_length(log_length, self.floor)

    def _restart_length(self) -> None:
        """Start log T, Adam and the average again from the initial T (at every new metric:
        the optimum T is that of the whitened target, and T adapted to the old metric can be
        far from it — for a badly scaled target, by the ratio of its scales)."""
        zeros = (torch.zeros_like(self.initial_log_length) for _ in range(2))  # not one tensor
        self.length = TrajectoryLengthState(self.initial_log_length, *zeros)
        self.length_count = 0

    def accept_statistic(self, info: ChEESInfo) -> Tensor:
        return harmonic_accept(info.accept_prob, info.divergent, self.dual.per_chain)

    def update(self, sampler: ChEES, state, info: ChEESInfo) -> ChEES:
        if self.adapt_trajectory_length:
            schedule = info.accept_prob.new_tensor(
                trajectory_length_schedule(self.length_count + 1)
            )
            length = trajectory_length_update(
                self.length, schedule, info, self.previous_position,
                metric_of(sampler, info.proposal), self.learning_rate,
            )  # fmt: skip
            sampler = self.set_length(sampler, length, 1, state.position)
        return super().update(sampler, state, info)

    def set_length(self, sampler: ChEES, length, num_steps: int, position: Tensor) -> ChEES:
        """Take the trajectory-length state after ``num_steps`` updates that ended at
        ``position``; returns ``sampler`` with the floored length."""
        self.length, self.length_count = length, self.length_count + num_steps
        self.previous_position = position
        return sampler.with_adapted(trajectory_length=self.consumed_length(length.log_length))

    def end_window(self, sampler, state):
        covariance = self.welford.covariance
        sampler = super().end_window(sampler, state)
        if self.full_covariance and self.adapt_trajectory_length:
            whitened = whiten(covariance, sampler.inverse_mass_matrix, self.dense)
            top = torch.linalg.eigvalsh(whitened.double())[-1].clamp(min=0)
            self.floor = (0.5 * math.pi * top.sqrt()).to(self.floor.dtype)
        self._restart_length()
        if self.adapt_trajectory_length:
            length = self.consumed_length(self.length.log_length)
            sampler = sampler.with_adapted(trajectory_length=length)
        return self._as_tensors(sampler)

    def final(self, sampler: ChEES) -> ChEES:
        sampler = super().final(sampler)
        if not self.adapt_trajectory_length or not self.length_count:
            return sampler
        length = float(self.consumed_length(self.length.log_length_avg))
        if not math.isfinite(length):
            return sampler
        return sampler.with_adapted(trajectory_length=length)


def whiten(covariance: Tensor, inverse_mass_matrix: Tensor, dense: bool) -> Tensor:
    """``[D, D]`` covariance in the coordinates a metric whitens: ``Σ^-½ C Σ^-½`` for a
    diagonal ``Σ = M⁻¹`` (event-shaped), ``L⁻¹ C L⁻ᵀ`` for a dense ``Σ = L Lᵀ``."""
    if not dense:
        scale = inverse_mass_matrix.reshape(-1).rsqrt()
        return covariance * scale[:, None] * scale[None, :]
    factor = torch.linalg.cholesky(inverse_mass_matrix)
    half = torch.linalg.solve_triangular(factor, covariance, upper=False)
    return torch.linalg.solve_triangular(factor, half.T, upper=False)


def floored_length(log_length: Tensor, floor: Tensor) -> Tensor:
    """The trajectory length a transition uses: ``exp(log_length)``, at least ``floor``."""
    return torch.maximum(log_length.exp(), floor)


def chees_steps(jitter: Tensor, length: Tensor, eps: Tensor, max_num_steps: int) -> Tensor:
    """The leapfrog steps ``ceil(h T / ε)`` within ``1..max_num_steps``, int64 of ``eps``'s
    shape: 0-d (all chains alike) or ``[C]`` (a per-chain step size)."""
    return torch.ceil(jitter * length / eps).clamp(1, max_num_steps).long()


def harmonic_accept(accept_prob: Tensor, divergent: Tensor, per_chain: bool) -> Tensor:
    """The acceptance ``[C]`` the step size follows: the harmonic mean of the non-divergent
    chains' acceptance, or each chain's own with a per-chain step size."""
    if per_chain:
        return accept_prob
    keep = ~divergent
    inverse = torch.where(keep, 1.0 / accept_prob, 0.0).sum() / keep.sum().clamp(min=1)
    harmonic = torch.nan_to_num(1.0 / inverse, nan=0.0, posinf=0.0)
    return harmonic.expand(accept_prob.shape)


def trajectory_length_schedule(t: int) -> tuple[float, float, float]:
    """The coefficients of update ``t`` (1, 2, … since the last restart): Adam's bias
    correction ``1 − β₂^t`` and the average's weights ``(t^-½, 1 − t^-½)``."""
    weight = t ** (-AVERAGE_DECAY)
    return 1.0 - BETA2**t, weight, 1.0 - weight


def trajectory_length_update(
    state: TrajectoryLengthState,
    schedule: Tensor,
    info: ChEESInfo,
    initial: Tensor,
    metric: Metric,
    learning_rate: float,
) -> TrajectoryLengthState:
    """One Adam ascent step of log T on the ChEES gradient estimate of one transition from
    ``initial [C, *event]`` (its proposal, momentum, acceptance and jitter in ``info``);
    ``schedule``: :func:`trajectory_length_schedule` as a ``[3]`` tensor."""
    bias, weight_t, keep_t = schedule
    weight = torch.nan_to_num(torch.where(info.divergent, 0.0, info.accept_prob), nan=0.0)
    total = weight.sum().clamp(min=1e-20)
    w = weight.reshape(weight.shape + (1,) * (info.proposal.ndim - 1))
    proposal = info.proposal - (w * info.proposal).sum(0) / total
    initial = initial - initial.mean(0)
    spread_change = metric.inverse_quadratic(proposal) - metric.inverse_quadratic(initial)
    # d/dT |x'(hT) − m|² in the metric: 2 h (x' − m)ᵀ Σ⁻¹ Σ p' = 2 h (x' − m) · p'
    speed = sum_event(proposal * info.proposal_momentum)
    per_chain = info.jitter * spread_change * speed * state.log_length.exp()  # d/d log T
    per_chain = torch.where(torch.isfinite(per_chain), per_chain, 0.0)
    gradient = (weight * per_chain).sum() / total
    adam_v = BETA2 * state.adam_v + (1 - BETA2) * gradient.square()
    step = learning_rate * gradient / ((adam_v / bias).sqrt() + ADAM_EPS)
    step = step.clamp(-LOG_UPDATE_CLIP, LOG_UPDATE_CLIP)
    # unclamped: the steps ceil(h T / ε) are kept within 1..max_num_steps instead, so an
    # early, oversized dual-averaging step cannot drag T along
    log_length = state.log_length + torch.nan_to_num(step, nan=0.0)
    average = weight_t * log_length + keep_t * state.log_length_avg
    return TrajectoryLengthState(log_length, adam_v, average)


class ChEESScan(NamedTuple):
    """What :func:`chees_scan`'s transitions share besides the random draws."""

    metric: Metric
    max_num_steps: int
    count_steps: bool  # the steps follow the loop's T and ε (else the draws' steps)
    divergence_threshold: float
    adapt_step_size: bool  # stream the dual averaging
    target_accept: float
    per_chain_step_size: bool
    adapt_metric: bool  # stream the Welford estimate
    dense: bool  # a dense covariance
    adapt_length: bool  # stream the trajectory-length update
    learning_rate: float
    store: bool  # return every transition's position


def chees_scan(
    step,
    target: object,
    settings: ChEESScan,
    state: HMCState,
    step_size: Tensor,
    length: Tensor,
    floor: Tensor,
    dual: tuple[Tensor, ...],
    welford: tuple[Tensor, Tensor],
    lengths: tuple[Tensor, Tensor, Tensor],
    draws: tuple[Tensor, ...],
):
    """K ChEES transitions by :func:`~genmcmc.compiling.scan`, from ``draws = (noise
    [K, C, *event], u [K, C], jitter [K], steps [K] (used unless counted), dual-averaging
    schedule [K, 5], Welford schedule [K, 2], length schedule [K, 3])``: as ``hmc``'s
    :func:`~genmcmc.samplers.hmc.hmc_scan`, the steps ``ceil(h T / ε)`` counted in the loop
    from ``length`` (or the streamed ``lengths``, floored at ``floor``) and the step size,
    each transition's leapfrog loop a :func:`~genmcmc.compiling.while_loop`. Returns the
    final state, step size, ``dual``, ``welford``, ``lengths`` and the stacked Info fields
    (the ``[C]`` ones; positions with ``settings.store``)."""
    mu = dual[0]  # constant: outside the carry

    def body(carry, draw):
        state, eps, dual, welford, lengths = carry
        noise, u, jitter, steps, dual_schedule, moments_schedule, length_schedule = draw
        c = noise.shape[0]
        if settings.count_steps:
            t = floored_length(lengths[0], floor) if settings.adapt_length else length
            steps = chees_steps(jitter, t, eps, settings.max_num_steps)
        x = state[0]
        new, info, end = hmc_kernel(
            step, target, HMCState(*state), noise, u, per_chain(eps, noise), settings.metric,
            None, steps, False, settings.divergence_threshold,
        )  # fmt: skip
        info = ChEESInfo(*info, jitter.expand(c), end.position, end.momentum)
        accept = info.accept_prob
        if settings.adapt_step_size:
            accept = harmonic_accept(accept, info.divergent, settings.per_chain_step_size)
        eps, dual, welford = streamed_updates(
            settings, mu, eps, dual, welford, accept, new.position,
            dual_schedule, moments_schedule,
        )  # fmt: skip
        if settings.adapt_length:
            lengths = TrajectoryLengthState(*lengths)
            lengths = trajectory_length_update(
                lengths, length_schedule, info, x, settings.metric, settings.learning_rate
            )
        else:
            lengths = tuple(t.clone() for t in lengths)
        fields = tuple(t.clone() for t in info[:8])  # the [C] ones (steps, jitter: inputs)
        out = (*fields, new.position.clone()) if settings.store else fields
        return (tuple(new), eps, dual, welford, tuple(lengths)), out

    carry = (tuple(state), step_size, tuple(dual[1:]), tuple(welford), tuple(lengths))
    carry = tree_map(torch.clone, carry)  # scan's carry may not alias
    (state, step_size, dual, welford, lengths), out = scan(body, carry, draws)
    return state, step_size, (mu, *dual), welford, lengths, out


@functools.cache
def compiled_chees_scan() -> Callable:
    """:func:`chees_scan` through :func:`~genmcmc.compiling.compiled`: a run of transitions
    as one graph (one per combination of settings, whatever the run's length)."""
    return compiled(chees_scan, "the ChEES transitions")
