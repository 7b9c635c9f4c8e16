"""Warm-up adaptation shared by the samplers.

- :class:`DualAveraging`: Nesterov dual averaging of a log step size toward a target
  acceptance (Hoffman & Gelman 2014, https://arxiv.org/abs/1111.4246, Alg. 5), with Stan's
  constants, pooled over chains (one step size) or per chain (a ``[C]`` step size).
- :class:`Welford`: running mean and (diagonal or dense) covariance pooled over chains and
  draws; :func:`regularized_covariance` is Stan's shrinkage of it.
- :func:`slow_windows`: Stan's windowed warm-up schedule for the metric.
- :func:`step_size_heuristic`: Stan's heuristic for the first step size.
- :class:`StepSizeAdaptation` (MH's scale) and :class:`WindowAdaptation` (Stan's warm-up of
  ``hmc``, ``nuts``, ``chees`` and ``mala``): the :class:`~genmcmc.samplers.base.Adaptation`
  objects that ``sample()`` drives.

All state lives in tensors on the chains' device; only the step-size heuristic, which runs
once per metric window, synchronises with the host.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

__all__ = [
    "DualAveraging",
    "DualAveragingState",
    "dual_averaging_schedule",
    "dual_averaging_update",
    "Welford",
    "WelfordState",
    "welford_schedule",
    "welford_update",
    "slow_windows",
    "regularized_covariance",
    "step_size_heuristic",
    "StepSizeAdaptation",
    "WindowAdaptation",
]

# Stan's dual-averaging constants (Stan Reference Manual, "HMC algorithm parameters").
GAMMA = 0.05  # shrinkage toward mu
T0 = 10.0  # iteration offset that damps early iterations
KAPPA = 0.75  # decay of the averaging weight


class DualAveragingState(NamedTuple):
    """Nesterov dual averaging of ``log ε``: 0-d tensors (pooled) or ``[C]`` (per chain)."""

    mu: Tensor  # log(10 ε₀): the point the iterates shrink toward (Stan's bias to larger ε)
    log_step: Tensor  # log ε of the next step
    log_step_avg: Tensor  # weighted average of log ε: the step size frozen after warm-up
    h_avg: Tensor  # running average of target_accept − acceptance
    count: int | None  # updates since the (re)start; None inside a compiled loop


def dual_averaging_schedule(t: int) -> tuple[float, float, float, float, float]:
    """The coefficients of update ``t`` (1, 2, …): ``(η, 1 − η, √t / γ, w, 1 − w)`` with
    ``η = 1 / (t + t₀)`` and ``w = t^−κ``."""
    eta, weight = 1.0 / (t + T0), t ** (-KAPPA)
    return eta, 1.0 - eta, math.sqrt(t) / GAMMA, weight, 1.0 - weight


def dual_averaging_update(
    state: DualAveragingState,
    accept: Tensor,
    target_accept: float,
    schedule: Tensor | None = None,
) -> DualAveragingState:
    """One update with the acceptance ``accept [C]`` (NaN counts as 0; averaged over the
    chains when the state is pooled). The next step size is ``exp(log_step)``.

    ``schedule``: the update's :func:`dual_averaging_schedule` as a ``[5]`` tensor (a
    compiled loop takes them as inputs, computed on the host as eager updates compute them,
    so both give the same values); by default from ``state.count``."""
    count = state.count
    if schedule is None:
        count += 1
        schedule = dual_averaging_schedule(count)
    eta, keep, root_t, weight, keep_avg = schedule
    accept = torch.nan_to_num(accept.to(state.log_step.dtype), nan=0.0)
    accept = accept.mean() if state.log_step.ndim == 0 else accept
    h_avg = keep * state.h_avg + eta * (target_accept - accept)
    log_step = state.mu - root_t * h_avg
    log_step_avg = weight * log_step + keep_avg * state.log_step_avg
    return DualAveragingState(state.mu, log_step, log_step_avg, h_avg, count)


class DualAveraging:
    """Dual averaging of ``log(step)`` so that the acceptance reaches ``target_accept``
    (its :class:`DualAveragingState` in ``state``).

    Pooled (``per_chain=False``): the acceptance fed to :meth:`update` is averaged over
    chains and one step size (a 0-d tensor) is shared. Per chain: one dual-averaging state
    per chain, a ``[C]`` step size.
    """

    def __init__(
        self,
        step: float | Tensor,
        target_accept: float,
        like: Tensor,
        per_chain: bool = False,
    ):
        self.target_accept, self.per_chain = target_accept, per_chain
        self.num_chains, self.dtype, self.device = like.shape[0], like.dtype, like.device
        self.restart(step)

    def restart(self, step: float | Tensor) -> None:
        """Start again from ``step`` (Stan does this after each metric window)."""
        step = torch.as_tensor(step, device=self.device, dtype=self.dtype)
        step = step.expand(self.num_chains).clone() if self.per_chain else step.mean()
        log_step_avg, h_avg = torch.zeros_like(step), torch.zeros_like(step)
        self.state = DualAveragingState(
            torch.log(10.0 * step), torch.log(step), log_step_avg, h_avg, 0
        )

    @property
    def count(self) -> int:
        return self.state.count

    def update(self, accept: Tensor) -> Tensor:
        """Feed one step's acceptance ``[C]`` (NaN counts as 0); return the next step size."""
        self.state = dual_averaging_update(self.state, accept, self.target_accept)
        return self.state.log_step.exp()

    def final(self, fallback: float | Tensor) -> float | Tensor:
        """The averaged step size to freeze after warm-up: a float (pooled) or ``[C]``.
        Where it is not finite (a warm-up that never accepted), ``fallback``."""
        state = self.state
        step = state.log_step_avg.exp() if state.count else state.log_step.exp()
        fallback = torch.as_tensor(fallback, device=self.device, dtype=self.dtype)
        fallback = fallback if self.per_chain else fallback.mean()
        step = torch.where(torch.isfinite(step) & (step > 0), step, fallback)
        return step if self.per_chain else float(step)


class WelfordState(NamedTuple):
    """Running moments of the draws pooled over chains and steps."""

    n: int | None  # states added; None inside a compiled loop
    mean: Tensor  # event-shaped (diagonal) or [D]
    m2: Tensor  # sum of squared deviations: event-shaped, or [D, D] when dense


def welford_schedule(n: int, batch_n: int) -> tuple[float, float]:
    """The coefficients of adding ``batch_n`` states to ``n``: ``(b / (n + b), n b / (n + b))``."""
    total = n + batch_n
    return batch_n / total, n * batch_n / total


def welford_update(
    state: WelfordState, x: Tensor, dense: bool, schedule: Tensor | None = None
) -> WelfordState:
    """Add the ``C`` states ``x [C, *event]`` of one draw (Chan et al.'s batched update);
    ``schedule``: its :func:`welford_schedule` as a ``[2]`` tensor (in a compiled loop), by
    default from ``state.n``."""
    x = x.reshape(x.shape[0], -1) if dense else x
    batch_n = x.shape[0]
    n = state.n
    if schedule is None:
        schedule, n = welford_schedule(n, batch_n), n + batch_n
    share, cross_weight = schedule
    batch_mean = x.mean(dim=0)
    centred = x - batch_mean
    delta = batch_mean - state.mean
    if dense:
        batch_m2 = centred.T @ centred
        cross = torch.outer(delta, delta)
    else:
        batch_m2, cross = centred.square().sum(dim=0), delta.square()
    mean = state.mean + delta * share
    m2 = state.m2 + batch_m2 + cross * cross_weight
    return WelfordState(n, mean, m2)


class Welford:
    """Running mean and covariance of ``[C, *event]`` states pooled over chains and draws
    (its :class:`WelfordState` in ``state``, advanced by :func:`welford_update`): the
    diagonal (event-shaped) or, with ``dense=True``, the ``[D, D]`` matrix over the flattened
    coordinates."""

    def __init__(self, like: Tensor, dense: bool = False):
        self.dense = dense
        size = like[0].numel()
        mean_shape = (size,) if dense else like.shape[1:]
        shape = (size, size) if dense else like.shape[1:]
        kind = {"device": like.device, "dtype": like.dtype}
        self.state = WelfordState(0, torch.zeros(mean_shape, **kind), torch.zeros(shape, **kind))

    @property
    def n(self) -> int:
        return self.state.n

    @property
    def covariance(self) -> Tensor:
        return self.state.m2 / max(self.state.n - 1, 1)


def regularized_covariance(covariance: Tensor, n: int, dense: bool = False) -> Tensor:
    """Stan's shrinkage of a windowed (co)variance estimate toward ``1e-3 · I``, weighted as
    5 pseudo-draws: ``(n / (n + 5)) Σ̂ + 1e-3 (5 / (n + 5)) I``."""
    shrink = 1e-3 * (5.0 / (n + 5.0))
    if not dense:
        return (n / (n + 5.0)) * covariance + shrink
    eye = torch.eye(covariance.shape[0], device=covariance.device, dtype=covariance.dtype)
    return (n / (n + 5.0)) * covariance + shrink * eye


def slow_windows(
    num_warmup: int, initial_buffer: int = 75, final_buffer: int = 50, first_window: int = 25
) -> list[tuple[int, int]]:
    """Stan's metric windows ``[(start, end), ...]`` of warm-up iteration indices.

    A fast initial buffer (step size only), slow windows that double from ``first_window``
    (a later window is stretched to the final buffer when the next one would not fit), then
    a fast final buffer. With fewer than ``75 + 25 + 50`` warm-up steps the buffers become
    15% / 75% / 10% as in Stan; below 20 steps there are no windows.
    """
    if num_warmup < 20:
        return []
    if initial_buffer + first_window + final_buffer > num_warmup:
        initial_buffer = int(0.15 * num_warmup)
        final_buffer = int(0.1 * num_warmup)
        first_window = num_warmup - initial_buffer - final_buffer
    end_all = num_warmup - final_buffer
    windows, start, size = [], initial_buffer, first_window
    while start < end_all:
        end = start + size
        if windows and end + 2 * size > end_all:  # Stan never stretches the first window
            end = end_all
        windows.append((start, end))
        start, size = end, 2 * size
    return windows


# Stan's heuristic doubles or halves the step until one step's acceptance crosses 0.8
# (stan/mcmc/hmc/base_hmc.hpp, init_stepsize: "delta_H > log(0.8)").
HEURISTIC_ACCEPT = 0.8
HEURISTIC_MAX_ITERATIONS = 100


def step_size_heuristic(
    sampler, state, target, generator: torch.Generator
) -> tuple[float | Tensor, float]:
    """Stan's heuristic for a first step size, from ``sampler.step_size``, and the score
    evaluations per chain its probes cost (``Chains.num_grad_evals`` counts them).

    ``sampler.heuristic_kernel()`` is the one-step kernel whose acceptance is probed (one
    leapfrog step for HMC-type samplers, one MALA step for MALA). If the acceptance of a step
    ε exceeds 0.8 the step doubles until it no longer does, else it halves until it does; the
    first ε past the crossing is returned (as Stan). Pooled: the acceptance averaged over
    chains, a float; with ``sampler.per_chain_step_size`` each chain doubles or halves on its
    own acceptance, a ``[C]`` tensor. Synchronises with the host once per probe (it runs once
    per metric window).
    """
    x = state.position
    per_chain = getattr(sampler, "per_chain_step_size", False)
    step = torch.as_tensor(sampler.step_size, device=x.device, dtype=x.dtype)
    step = step.expand(x.shape[0]).clone() if per_chain else step.mean()
    direction = None
    active = torch.ones_like(step, dtype=torch.bool)
    grad_evals = 0.0
    for _ in range(HEURISTIC_MAX_ITERATIONS):
        kernel = sampler.heuristic_kernel().with_adapted(step_size=step)
        info = kernel.step(state, target, generator)[1]
        grad_evals += float(torch.as_tensor(kernel.num_grad_evals(info)).double().mean())
        accept = torch.nan_to_num(info.accept_prob, nan=0.0)
        up = (accept if per_chain else accept.mean()) > HEURISTIC_ACCEPT
        if direction is None:
            direction = up
        active = active & (up == direction)
        if not bool(active.any()):
            break
        factor = torch.where(direction, 2.0, 0.5).to(step.dtype)
        step = torch.where(active, step * factor, step)
        if not bool(((step > 1e-10) & (step < 1e7)).all()):
            break
    step = step.clamp(1e-10, 1e7)
    return (step if per_chain else float(step)), grad_evals


class StepSizeAdaptation:
    """Warm-up that dual-averages one step-size-like field of a sampler (``"step_size"``,
    ``"scale"``) over the whole warm-up, then freezes the averaged value (the starting value
    where the average is not finite)."""

    def __init__(self, sampler, field: str, target_accept: float, like: Tensor):
        self.field, self.start_value = field, getattr(sampler, field)
        per_chain = getattr(sampler, "per_chain_step_size", False)
        self.dual = DualAveraging(self.start_value, target_accept, like, per_chain)

    def start(self, sampler):
        return sampler

    def update(self, sampler, state, info):
        return sampler.with_adapted(**{self.field: self.dual.update(info.accept_prob)})

    def final(self, sampler):
        return sampler.with_adapted(**{self.field: self.dual.final(self.start_value)})


class WindowAdaptation:
    """Stan's windowed warm-up: the step size dual-averaged toward ``target_accept``
    throughout, the metric (diagonal or dense ``M⁻¹``) set to the regularised covariance of
    the draws in each slow window; after each window the step-size heuristic runs again on
    the new metric and the dual averaging restarts from it, as in Stan.

    The sampler provides ``step_size``, ``adapt_step_size``, ``target_accept``,
    ``per_chain_step_size``, ``adapt_mass_matrix``, ``metric`` and ``heuristic_kernel()``.
    The covariance pools every chain's draws (C times the draws of one chain).
    """

    restarts_step_size: bool = True
    """Whether each window's end restarts the dual averaging from the step-size heuristic on
    the new metric (Stan); otherwise one dual averaging runs through the whole warm-up."""

    def __init__(self, sampler, state, target, generator: torch.Generator, num_warmup: int):
        x = state.position
        self.target, self.generator = target, generator
        self.adapt_step_size = sampler.adapt_step_size
        self.initial_step = sampler.step_size
        self.num_grad_evals = 0.0  # per chain, spent by the step-size heuristic's probes
        if self.adapt_step_size:
            self.initial_step = self.heuristic(sampler, state)
        self.dual = DualAveraging(
            self.initial_step, sampler.target_accept, x, sampler.per_chain_step_size
        )
        self.num_warmup = num_warmup
        self.windows = slow_windows(num_warmup) if sampler.adapt_mass_matrix else []
        self.dense = sampler.metric == "dense"
        self.full_covariance = self.dense or self.keeps_full_covariance(sampler, x)
        self.welford = Welford(x, self.full_covariance)
        self.iteration = 0

    def keeps_full_covariance(self, sampler, x: Tensor) -> bool:
        """Whether the windows' Welford estimate keeps the ``[D, D]`` covariance although the
        metric is diagonal (a subclass that needs it: ``chees``'s trajectory-length floor)."""
        return False

    def heuristic(self, sampler, state) -> float | Tensor:
        step, grad_evals = step_size_heuristic(sampler, state, self.target, self.generator)
        self.num_grad_evals += grad_evals
        return step

    def start(self, sampler):
        """The sampler of the first warm-up step: it starts at the heuristic's step size."""
        return sampler.with_adapted(step_size=self.initial_step)

    def accept_statistic(self, info) -> Tensor:
        """The per-chain acceptance the dual averaging follows."""
        return info.accept_prob

    def update(self, sampler, state, info):
        dual = welford = None
        step = sampler.step_size
        if self.adapt_step_size:
            accept = self.accept_statistic(info)
            dual = dual_averaging_update(self.dual.state, accept, self.dual.target_accept)
            step = dual.log_step.exp()
        if self.in_window(self.iteration):
            welford = welford_update(self.welford.state, state.position, self.full_covariance)
        return self.advance(sampler, state, 1, dual, welford, step)

    def segments(self) -> list[tuple[int, int]]:
        """The warm-up cut at every window's start and end: ``[(start, end), ...]`` runs
        of steps whose updates only stream (dual averaging, and Welford inside a window),
        so a sampler may run each as one compiled loop (``hmc``'s ``compile=True``)."""
        cuts = sorted({0, self.num_warmup, *(i for window in self.windows for i in window)})
        return list(zip(cuts[:-1], cuts[1:], strict=False))

    def in_window(self, i: int) -> bool:
        """Warm-up step ``i`` adds its draws to the metric's estimate."""
        return any(start <= i < end for start, end in self.windows)

    def advance(self, sampler, state, num_steps: int, dual, welford, step_size):
        """Take the :class:`DualAveragingState` (or ``None``: the step size is not adapted)
        and :class:`WelfordState` (``None`` outside a window) after ``num_steps`` streamed
        steps, which ended in ``state`` with ``step_size`` next; end the window that ends
        there. Returns the sampler of the next step."""
        if dual is not None:
            self.dual.state = dual._replace(count=self.dual.count + num_steps)
            sampler = sampler.with_adapted(step_size=step_size)
        if welford is not None:
            added = num_steps * state.position.shape[0]
            self.welford.state = welford._replace(n=self.welford.n + added)
        self.iteration += num_steps
        if any(end == self.iteration for _, end in self.windows):
            sampler = self.end_window(sampler, state)
        return sampler

    def end_window(self, sampler, state):
        """Set the metric from the window's draws; restart the step size on it (with
        :attr:`restarts_step_size`)."""
        n, covariance = self.welford.n, self.welford.covariance
        if self.full_covariance and not self.dense:
            covariance = covariance.diagonal().reshape(state.position.shape[1:])
        inverse_mass = regularized_covariance(covariance, n, self.dense)
        sampler = sampler.with_adapted(inverse_mass_matrix=inverse_mass)
        self.welford = Welford(state.position, self.full_covariance)
        if self.adapt_step_size and self.restarts_step_size:
            step = self.heuristic(sampler, state)
            self.dual.restart(step)
            sampler = sampler.with_adapted(step_size=step)
        return sampler

    def final(self, sampler):
        if not self.adapt_step_size:
            return sampler
        return sampler.with_adapted(step_size=self.dual.final(self.initial_step))
