"""Metropolis-adjusted Langevin (Roberts & Tweedie 1996, https://doi.org/10.2307/3318418).

Proposes the (preconditioned) ULA move ``x' = x + ε Σ ∇log p(x) + √(2ε) Σ^½ ξ`` and accepts
it with the Metropolis–Hastings ratio for the asymmetric Gaussian proposal
``q(x' | x) = N(x'; x + ε Σ ∇log p(x), 2ε Σ)``, where ``Σ = M⁻¹`` is the metric
(:mod:`~genmcmc.samplers.metric`; the identity by default). One log_prob + score evaluation
per step: the current state's value and score are cached in the state.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch
from torch import Tensor

from genmcmc.samplers.adaptation import WindowAdaptation
from genmcmc.samplers.base import (
    Sampler,
    metropolis,
    nonfinite_proposal,
    per_chain,
    randn_like,
    select,
    sum_event,
)
from genmcmc.samplers.metric import check_metric_shape, metric_of, validate_metric_fields
from genmcmc.samplers.ula import langevin_step
from genmcmc.targets.base import log_prob_and_score

__all__ = ["MALA", "MALAState", "MALAInfo"]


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
    """

    step_size: float | Tensor = 0.01
    inverse_mass_matrix: Tensor | None = None
    metric: str = "diag"
    adapt_step_size: bool = True
    adapt_mass_matrix: bool = True
    per_chain_step_size: bool = False
    target_accept: float = 0.574

    name: ClassVar[str] = "mala"
    requires: ClassVar[frozenset[str]] = frozenset({"log_prob"})
    adjusted: ClassVar[bool] = True

    def __post_init__(self):
        validate_metric_fields(self)

    def init(self, x0: Tensor, target: object) -> MALAState:
        x0, lp, s = self.initial_values(x0, target, log_prob=True, score=True)
        check_metric_shape(self.inverse_mass_matrix, self.metric, x0)
        return MALAState(x0, lp, s)

    def step(
        self, state: MALAState, target: object, generator: torch.Generator
    ) -> tuple[MALAState, MALAInfo]:
        x, metric = state.position, metric_of(self, state.position)
        noise = randn_like(x, generator)
        drift, scaled_noise = metric.velocity(state.score), metric.scale_noise(noise)
        y = langevin_step(x, drift, self.step_size, scaled_noise)
        lp_y, s_y = log_prob_and_score(target, y)
        # log q(x | y) − log q(y | x) for q(b | a) = N(b; a + ε Σ s(a), 2ε Σ), Σ = L Lᵀ: the
        # forward residual is √(2ε) L ξ and the reverse one −L (√(2ε) ξ + ε Lᵀ S) with
        # S = s(x) + s(y), so the correction is −√(ε/2) ξ·(LᵀS) − (ε/4) |LᵀS|².
        eps = per_chain(self.step_size, lp_y)  # a float or [C]
        w = metric.scale_noise_transpose(state.score + s_y)
        correction = -((eps / 2) ** 0.5) * sum_event(noise * w) - (eps / 4) * sum_event(w * w)
        log_alpha = (lp_y - state.log_prob) + correction
        # the correction is finite exactly where the proposal's score is
        nonfinite = nonfinite_proposal(lp_y) | (torch.isfinite(lp_y) & ~torch.isfinite(correction))
        accept_prob, accepted = metropolis(log_alpha, generator, nonfinite)
        new_state = MALAState(
            select(accepted, y, x),
            torch.where(accepted, lp_y, state.log_prob),
            select(accepted, s_y, state.score),
        )
        return new_state, MALAInfo(accept_prob, accepted, nonfinite.long())

    def heuristic_kernel(self) -> MALA:
        return self

    def adaptation(self, num_warmup, state, target, generator):
        if num_warmup < 1 or not (self.adapt_step_size or self.adapt_mass_matrix):
            return None
        return WindowAdaptation(self, state, target, generator, num_warmup)
