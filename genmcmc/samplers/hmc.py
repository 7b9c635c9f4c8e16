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

``compile=True`` runs the transitions through ``torch.compile``: ``sample()`` hands runs of
them to :meth:`HMC.scan` (without a callback), which loops over them inside one compiled
call (:func:`compiled_hmc_scan`: each transition's leapfrog loop unrolled, and during warm-up
the dual averaging and the window's Welford update streamed in the loop); ``step`` alone
compiles one transition (:func:`compiled_hmc_kernel`). The momenta and Metropolis uniforms
are drawn eagerly from the generator, transition by transition: the same random stream as
eager chains, equal chains up to rounding, several times the transitions per second on
small batches once compiled (docs/samplers.md).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch
from torch import Tensor
from torch.utils._pytree import tree_map

from genmcmc.compiling import compiled, scan
from genmcmc.samplers.adaptation import (
    DualAveraging,
    DualAveragingState,
    Welford,
    WelfordState,
    WindowAdaptation,
    dual_averaging_schedule,
    dual_averaging_update,
    welford_schedule,
    welford_update,
)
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
    integrate_while,
    leapfrog_step,
)
from genmcmc.samplers.metric import (
    Metric,
    check_metric_shape,
    explicit_metric_of,
    metric_of,
    validate_metric_fields,
)
from genmcmc.samplers.proposals import on_unit_torus
from genmcmc.validation import check_bool, check_count, check_positive

__all__ = [
    "HMC",
    "HMCState",
    "HMCInfo",
    "compiled_hmc_kernel",
    "compiled_hmc_scan",
    "hmc_kernel",
    "hmc_scan",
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
        steps = self._jitter(state.position, generator)
        return hmc_transition(
            self, state, target, generator, self.num_steps, steps, wrap=self.wrap, unroll=True
        )[:2]

    def _jitter(self, x: Tensor, generator: torch.Generator) -> Tensor | None:
        """Each chain's number of leapfrog steps ``[C]`` (``None`` without jitter)."""
        if not self.jitter_num_steps:
            return None
        return torch.randint(
            1, self.num_steps + 1, (x.shape[0],), generator=generator, device=x.device
        )

    @property
    def scans(self) -> bool:
        """``sample()`` runs this sampler's transitions through :meth:`scan` (``compile``)."""
        return self.compile

    def scan(
        self,
        state: HMCState,
        target: object,
        generator: torch.Generator,
        num_transitions: int,
        adaptation: WindowAdaptation | None = None,
        store: bool = True,
    ) -> tuple[HMC, HMCState, HMCInfo, Tensor | None]:
        """``num_transitions`` steps in one compiled loop: the same draws and chains as that
        many calls of :meth:`step` (up to rounding). With ``adaptation`` (this sampler's
        warm-up, at the start of one of its :meth:`~WindowAdaptation.segments`) the loop
        streams its dual averaging and Welford updates and the sampler of the next step is
        returned. Returns ``(sampler, state, Info of [K, C] fields, positions
        [K, C, *event] or None)``."""
        x = state.position
        k = num_transitions
        steps = x.new_empty((k, len(x) if self.jitter_num_steps else 0), dtype=torch.long)

        def jitter(i: int) -> None:  # drawn before the momentum, as in step()
            steps[i] = self._jitter(x, generator)

        jittered = jitter if self.jitter_num_steps else None
        noise, u = transition_draws(x, state.log_prob, k, generator, jittered)
        streamed = StreamedAdaptation.of(adaptation, x, k)
        settings = HMCScan(
            explicit_metric_of(self, x),
            self.num_steps,
            self.jitter_num_steps,
            self.wrap,
            self.divergence_threshold,
            streamed.adapt_step_size,
            self.target_accept,
            streamed.adapt_metric,
            streamed.dense,
            store,
        )
        eps = torch.as_tensor(self.step_size, dtype=x.dtype, device=x.device)
        draws = (noise, u, steps, *streamed.schedules)
        mark_run_length(draws, k)
        state, eps, dual, welford, out = compiled_hmc_scan()(
            leapfrog_step, target, settings, state, eps, streamed.dual, streamed.welford, draws
        )
        info, positions = HMCInfo(*out[:7]), (out[7] if store else None)
        sampler = streamed.advance(self, state, k, dual, welford, eps)
        return sampler, state, info, positions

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
    num_steps: int | None,
    steps_per_chain: Tensor | None,
    wrap: bool,
    divergence_threshold: float,
) -> tuple[HMCState, HMCInfo, Trajectory]:
    """:func:`hmc_transition` from standard normal ``noise [C, *event]`` (the momentum's)
    and the Metropolis test's uniforms ``u [C]``, with leapfrog steps ``step``
    (``num_steps=None``: ``steps_per_chain`` alone, by :func:`integrate_while`)."""
    x = state.position
    momentum = metric.momentum(noise)
    if num_steps is None:  # steps_per_chain: a tensor count, 0-d or per chain (chees's scan)
        args = (x, momentum, state.score, state.log_prob, eps, metric, steps_per_chain, wrap)
        end = integrate_while(step, target, *args)
    else:
        args = (x, momentum, state.score, eps, metric, num_steps, steps_per_chain, wrap)
        end = integrate(step, target, *args)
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
    steps_per_chain = steps_per_chain.expand(x.shape[0])  # 0-d: all chains alike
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


class HMCScan(NamedTuple):
    """What :func:`hmc_scan`'s transitions share besides the random draws."""

    metric: Metric
    num_steps: int
    jitter: bool  # the draws' steps per chain apply
    wrap: bool
    divergence_threshold: float
    adapt_step_size: bool  # stream the dual averaging
    target_accept: float
    adapt_metric: bool  # stream the Welford estimate
    dense: bool  # a dense covariance
    store: bool  # return every transition's position


class StreamedAdaptation(NamedTuple):
    """What a scan of K transitions streams of a :class:`WindowAdaptation` (dual averaging,
    Welford inside a window): flags, the states' tensors and the host-computed schedules
    ``[K, 5]`` and ``[K, 2]``. Every tensor is there in every call, zeros where unused
    (dynamo fails on a call that lacks a tensor an earlier graph's guards name), and the
    Welford update streams through all of a metric's warm-up, kept inside windows only: one
    graph for the whole warm-up."""

    adaptation: WindowAdaptation | None
    adapt_step_size: bool
    adapt_metric: bool
    dense: bool  # the Welford estimate keeps the [D, D] covariance
    in_window: bool
    dual: tuple[Tensor, ...]  # mu, log_step, log_step_avg, h_avg
    welford: tuple[Tensor, Tensor]  # mean, m2
    schedules: tuple[Tensor, Tensor]

    @classmethod
    def of(cls, adaptation: WindowAdaptation | None, x: Tensor, k: int) -> StreamedAdaptation:
        dense = adaptation is not None and adaptation.full_covariance
        adapt_step_size = adaptation is not None and adaptation.adapt_step_size
        adapt_metric = adaptation is not None and bool(adaptation.windows)
        in_window = adapt_metric and adaptation.in_window(adaptation.iteration)
        dual, t = DualAveraging(1.0, 0.0, x).state[:4], 0
        if adapt_step_size:
            dual, t = adaptation.dual.state[:4], adaptation.dual.count
        welford, n, c = Welford(x, dense).state[1:], 0, len(x)
        if in_window:
            welford, n = adaptation.welford.state[1:], adaptation.welford.n
        dual_schedule = x.new_tensor([dual_averaging_schedule(t + i) for i in range(1, k + 1)])
        moments_schedule = x.new_tensor([welford_schedule(n + i * c, c) for i in range(k)])
        return cls(
            adaptation, adapt_step_size, adapt_metric, dense, in_window, tuple(dual),
            tuple(welford), (dual_schedule, moments_schedule),
        )  # fmt: skip

    def advance(self, sampler, state, k: int, dual, welford, step_size):
        """The sampler of the next step after the scan's ``k`` transitions, which ended in
        ``state`` with the streamed ``dual``, ``welford`` and ``step_size``."""
        if self.adaptation is None:
            return sampler
        dual = DualAveragingState(*dual, count=None) if self.adapt_step_size else None
        welford = WelfordState(None, *welford) if self.in_window else None
        return self.adaptation.advance(sampler, state, k, dual, welford, step_size)


def transition_draws(
    x: Tensor, log_prob: Tensor, k: int, generator: torch.Generator, before=None
) -> tuple[Tensor, Tensor]:
    """The momentum noise ``[K, C, *event]`` and Metropolis uniforms ``[K, C]`` of ``k``
    transitions, drawn transition by transition in ``hmc_transition``'s order (``before(i)``
    draws what a transition draws first): the stream of as many ``step`` calls."""
    noise, u = x.new_empty((k, *x.shape)), log_prob.new_empty((k, len(x)))
    for i in range(k):
        if before is not None:
            before(i)
        noise[i].normal_(generator=generator)
        u[i].uniform_(generator=generator)
    return noise, u


def streamed_updates(
    settings, mu, eps, dual, welford, accept, position, dual_schedule, moments_schedule
) -> tuple[Tensor, tuple[Tensor, ...], tuple[Tensor, Tensor]]:
    """One transition's :class:`StreamedAdaptation` inside a scan's body: with
    ``settings.adapt_step_size`` the dual averaging on ``accept [C]`` (``dual``: its
    ``log_step, log_step_avg, h_avg``; ``mu`` constant) and the next step size; with
    ``settings.adapt_metric`` the Welford update (``mean, m2``) by ``position``. Returns
    ``(eps, dual, welford)``, copies where unchanged (scan's carry may not return an
    input)."""
    if settings.adapt_step_size:
        state = DualAveragingState(mu, *dual, count=None)
        dual = dual_averaging_update(state, accept, settings.target_accept, dual_schedule)[1:4]
        eps = dual[0].exp()
    else:
        eps, dual = eps.clone(), tuple(t.clone() for t in dual)
    if settings.adapt_metric:
        state = WelfordState(None, *welford)
        welford = welford_update(state, position, settings.dense, moments_schedule)[1:]
    else:
        welford = tuple(t.clone() for t in welford)
    return eps, dual, welford


def mark_run_length(draws: tuple[Tensor, ...], k: int) -> None:
    """Mark the run length (dim 0 of every draw) dynamic: one graph for every length (a
    length of 1 is specialised, so it is left alone)."""
    if k > 1:
        for tensor in draws:
            torch._dynamo.mark_dynamic(tensor, 0)


def hmc_scan(
    step,
    target: object,
    settings: HMCScan,
    state: HMCState,
    step_size: Tensor,
    dual: tuple[Tensor, ...],
    welford: tuple[Tensor, Tensor],
    draws: tuple[Tensor, ...],
) -> tuple[HMCState, Tensor, tuple[Tensor, ...], tuple[Tensor, Tensor], tuple[Tensor, ...]]:
    """K transitions of :func:`hmc_kernel` by :func:`~genmcmc.compiling.scan`, from
    ``draws = (noise [K, C, *event], u [K, C], steps per chain [K, C], dual-averaging
    schedule [K, 5], Welford schedule [K, 2])``. With ``settings.adapt_step_size`` the
    step size (0-d or ``[C]``) follows the dual averaging ``dual`` (its state's tensors:
    ``mu, log_step, log_step_avg, h_avg``) after every transition; with
    ``settings.adapt_metric`` every new state is added to ``welford`` (``mean, m2``). Returns
    the final state, step size, ``dual`` and ``welford``, and the stacked Info fields (and
    positions with ``settings.store``)."""
    mu = dual[0]  # constant: outside the carry

    def body(carry, draw):  # tensors only: the states' counts stay on the host
        state, eps, dual, welford = carry
        noise, u, steps, dual_schedule, moments_schedule = draw
        new, info, _ = hmc_kernel(
            step,
            target,
            HMCState(*state),
            noise,
            u,
            per_chain(eps, noise),
            settings.metric,
            settings.num_steps,
            steps if settings.jitter else None,
            settings.wrap,
            settings.divergence_threshold,
        )
        eps, dual, welford = streamed_updates(
            settings, mu, eps, dual, welford, info.accept_prob, new.position,
            dual_schedule, moments_schedule,
        )  # fmt: skip
        info = info._replace(num_integration_steps=info.num_integration_steps.clone())  # an input
        out = (*info, new.position.clone()) if settings.store else tuple(info)
        return (tuple(new), eps, dual, welford), out

    carry = (tuple(state), step_size, tuple(dual[1:]), tuple(welford))
    carry = tree_map(torch.clone, carry)  # scan's carry may not alias (zeros shared, say)
    (state, step_size, dual, welford), out = scan(body, carry, draws)
    return HMCState(*state), step_size, (mu, *dual), welford, out


@functools.cache
def compiled_hmc_scan() -> Callable:
    """:func:`hmc_scan` through :func:`~genmcmc.compiling.compiled`: a run of transitions
    as one graph (one per combination of settings, whatever the run's length once that is
    dynamic)."""
    return compiled(hmc_scan, "the HMC transitions", options=UNROLLED)
