"""Metropolis-adjusted Langevin (Roberts & Tweedie 1996, https://doi.org/10.2307/3318418).

Proposes the (preconditioned) ULA move ``x' = x + ε Σ ∇log p(x) + √(2ε) Σ^½ ξ`` and accepts
it with the Metropolis–Hastings ratio for the asymmetric Gaussian proposal
``q(x' | x) = N(x'; x + ε Σ ∇log p(x), 2ε Σ)``, where ``Σ = M⁻¹`` is the metric
(:mod:`~genmcmc.samplers.metric`; the identity by default). One log_prob + score evaluation
per step: the current state's value and score are cached in the state. In the package's
Langevin convention ε is the course's τ²/2 (LMC ``x + (τ²/2) ∇log p + τ ξ``).

With ``wrap=True`` the chains live on the unit torus ``[0, 1)^event`` (primary sample space)
and the proposal is ``y = wrap(x + ε Σ s(x) + √(2ε) Σ^½ ξ)``, whose density on the torus is
the wrapped normal ``Σ_k N(y + k; m(x), 2ε Σ)``, ``m(x) = x + ε Σ s(x)``, ``k ∈ ℤ^event``.
The Hastings ratio uses it for both moves, per coordinate over the images ``k ∈ {−1, 0, 1}``
of the minimum-image difference (a logsumexp). The dropped images ``|k| ≥ 2`` each weigh
below ``exp(−1.125/σ²)``, ``σ² = 2ε Σ_ii``, so each coordinate's density is exact up to a
relative error of about ``2 exp(−1/σ²)`` (< 1e-4 for σ < 0.3). This needs a diagonal metric.
(The Gaussian ratio of the unwrapped move would be exact too — it is MALA on the periodic
lift of the target — but the wrapped-normal ratio sums out the image and so accepts every
move at least as often.)

``compile=True`` runs the step's arithmetic and the target's evaluation through
``torch.compile`` (:func:`compiled_mala_kernel`); the noise and the uniform of the
Metropolis test are drawn eagerly from the generator, so the stream is an eager run's.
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
    metropolis,
    nonfinite_proposal,
    per_chain,
    randn_like,
    select,
    sum_event,
    uniform,
)
from genmcmc.samplers.metric import Metric, check_metric_shape, metric_of, validate_metric_fields
from genmcmc.samplers.proposals import on_unit_torus, wrap_unit
from genmcmc.samplers.ula import langevin_step
from genmcmc.targets.base import log_prob_and_score
from genmcmc.validation import check_bool

__all__ = [
    "MALA",
    "MALAState",
    "MALAInfo",
    "compiled_mala_kernel",
    "mala_kernel",
    "wrapped_normal_log_kernel",
]


class MALAState(NamedTuple):
    position: Tensor  # [C, *event]
    log_prob: Tensor  # [C]
    score: Tensor  # [C, *event]


class MALAInfo(NamedTuple):
    accept_prob: Tensor  # [C] min(1, Hastings ratio)
    accepted: Tensor  # [C] bool
    num_nonfinite: Tensor  # [C] int, 1 where the proposal's log_prob or score was NaN/inf


@dataclass(frozen=True)
class MALA(Sampler):
    """MALA with step size ``step_size`` (ε; float or ``[C]`` tensor).

    Warm-up is Stan's windowed adaptation, as ``hmc``'s: ``step_size`` is dual-averaged
    toward acceptance ``target_accept`` (0.574, optimal for MALA: Roberts & Rosenthal 1998,
    https://doi.org/10.1111/1467-9868.00123) and, with ``adapt_mass_matrix``, the metric
    ``inverse_mass_matrix`` (``metric="diag"`` or ``"dense"``) is the regularised covariance
    of each slow window. ``per_chain_step_size`` adapts one step size per chain.

    ``wrap=True``: the chains live on the unit torus (see the module docstring); ``x0`` must
    lie in ``[0, 1]`` and ``metric`` must be ``"diag"``. The mass-matrix warm-up estimates
    the variance of the wrapped coordinates, which overstates the spread of a law that
    straddles a face (mass near 0 and near 1): use ``adapt_mass_matrix=False`` then, or when
    the law spreads over the whole torus.

    ``compile=True``: the step through ``torch.compile`` (the module docstring).
    """

    step_size: float | Tensor = 0.01
    inverse_mass_matrix: Tensor | None = None
    metric: str = "diag"
    adapt_step_size: bool = True
    adapt_mass_matrix: bool = True
    per_chain_step_size: bool = False
    target_accept: float = 0.574
    wrap: bool = False
    compile: bool = False

    name: ClassVar[str] = "mala"
    requires: ClassVar[frozenset[str]] = frozenset({"log_prob"})
    adjusted: ClassVar[bool] = True

    def __post_init__(self):
        validate_metric_fields(self)
        check_bool("wrap", self.wrap)
        check_bool("compile", self.compile)
        if self.wrap and self.metric == "dense":
            raise ValueError(
                "mala: wrap=True needs metric='diag' (the wrapped-normal Hastings ratio is "
                "taken per coordinate); got metric='dense'"
            )

    def init(self, x0: Tensor, target: object) -> MALAState:
        if self.wrap:
            x0 = on_unit_torus(x0, target, self.name)
        x0, lp, s = self.initial_values(x0, target, log_prob=True, score=True)
        check_metric_shape(self.inverse_mass_matrix, self.metric, x0)
        return MALAState(x0, lp, s)

    def step(
        self, state: MALAState, target: object, generator: torch.Generator
    ) -> tuple[MALAState, MALAInfo]:
        x = state.position
        noise, u = randn_like(x, generator), uniform(state.log_prob, generator)
        eps = torch.as_tensor(self.step_size, dtype=x.dtype, device=x.device)
        kernel = compiled_mala_kernel() if self.compile else mala_kernel
        return kernel(state, target, noise, u, eps, metric_of(self, x), self.wrap)

    def heuristic_kernel(self) -> MALA:
        return self

    def adaptation(self, num_warmup, state, target, generator):
        if num_warmup < 1 or not (self.adapt_step_size or self.adapt_mass_matrix):
            return None
        return WindowAdaptation(self, state, target, generator, num_warmup)


def mala_kernel(
    state: MALAState,
    target: object,
    noise: Tensor,
    u: Tensor,
    step_size: Tensor,
    metric: Metric,
    wrap: bool,
) -> tuple[MALAState, MALAInfo]:
    """One MALA step of every chain from standard normal ``noise [C, *event]`` and the
    Metropolis test's uniforms ``u [C]``; ``step_size`` a 0-d or ``[C]`` tensor."""
    x = state.position
    drift, scaled_noise = metric.velocity(state.score), metric.scale_noise(noise)
    y = langevin_step(x, drift, step_size, scaled_noise)
    if wrap:
        y = wrap_unit(y)
    lp_y, s_y = log_prob_and_score(target, y)
    eps = per_chain(step_size, x)
    if wrap:  # log q(x | y) − log q(y | x) of the wrapped normal; Σ diagonal, constants cancel
        variance = 2 * eps * (1.0 if metric.identity else metric.inverse)
        forward = y - (x + eps * drift)
        reverse = x - (y + eps * metric.velocity(s_y))
        correction = sum_event(
            wrapped_normal_log_kernel(reverse, variance)
            - wrapped_normal_log_kernel(forward, variance)
        )
    else:
        # log q(x | y) − log q(y | x) for q(b | a) = N(b; a + ε Σ s(a), 2ε Σ), Σ = L Lᵀ:
        # the forward residual is √(2ε) L ξ and the reverse one −L (√(2ε) ξ + ε Lᵀ S)
        # with S = s(x) + s(y), so the correction is −√(ε/2) ξ·(LᵀS) − (ε/4) |LᵀS|².
        eps = eps.reshape(-1)  # [1] or [C], against [C]
        w = metric.scale_noise_transpose(state.score + s_y)
        correction = -(eps / 2).sqrt() * sum_event(noise * w) - (eps / 4) * sum_event(w * w)
    log_alpha = (lp_y - state.log_prob) + correction
    # the correction is finite exactly where the proposal's score is
    nonfinite = nonfinite_proposal(lp_y) | (torch.isfinite(lp_y) & ~torch.isfinite(correction))
    accept_prob, accepted = metropolis(log_alpha, u, nonfinite)
    new_state = MALAState(
        select(accepted, y, x),
        torch.where(accepted, lp_y, state.log_prob),
        select(accepted, s_y, state.score),
    )
    return new_state, MALAInfo(accept_prob, accepted, nonfinite.long())


@functools.cache
def compiled_mala_kernel() -> Callable:
    """:func:`mala_kernel` through :func:`~genmcmc.compiling.compiled`."""
    return compiled(mala_kernel, "the MALA step")


def wrapped_normal_log_kernel(difference: Tensor, variance: float | Tensor) -> Tensor:
    """``log Σ_k exp(−(d + k)² / (2σ²))`` elementwise over the images ``k ∈ {−1, 0, 1}`` of
    the minimum image ``d ∈ [−½, ½]`` of ``difference``: the unnormalised log density of a
    wrapped normal of variance ``σ² = variance`` (broadcast against ``difference``)."""
    d = difference - torch.round(difference)
    images = torch.stack([d - 1.0, d, d + 1.0])
    return torch.logsumexp(-images.square() / (2 * variance), dim=0)
