"""Metropolis–Hastings with pluggable proposals (Metropolis et al. 1953; Hastings 1970).

Accepts ``x'`` with probability ``min(1, p(x') q(x | x') / (p(x) q(x' | x)))``. The default
proposal is a Gaussian random walk of standard deviation ``scale``; warm-up adapts that scale
by dual averaging toward acceptance 0.234 (0.44 in one dimension; Roberts, Gelman & Gilks
1997, https://doi.org/10.1214/aoap/1034625254) and freezes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch
from torch import Tensor

from genmcmc.samplers.adaptation import StepSizeAdaptation
from genmcmc.samplers.base import Sampler, metropolis, nonfinite_proposal, select, uniform
from genmcmc.samplers.proposals import GaussianRandomWalk, Proposal
from genmcmc.targets.base import log_prob
from genmcmc.validation import check_positive, check_probability

__all__ = ["MH", "MHState", "MHInfo"]


class MHState(NamedTuple):
    position: Tensor  # [C, *event]
    log_prob: Tensor  # [C] log p(position)


class MHInfo(NamedTuple):
    accept_prob: Tensor  # [C] min(1, Hastings ratio); 0 for non-finite proposals
    accepted: Tensor  # [C] bool, the proposal was accepted
    num_nonfinite: Tensor  # [C] int, 1 where the proposal's log_prob was NaN or +inf
    proposal_component: Tensor  # [C] int64, mixture component proposed from (0 if none)


@dataclass(frozen=True)
class MH(Sampler):
    """Random-walk (or any-proposal) Metropolis–Hastings.

    Args:
        scale: standard deviation of the default Gaussian random walk, float or ``[C]``.
        proposal: a :mod:`~genmcmc.samplers.proposals` object; overrides ``scale``.
        adapt_scale: adapt ``scale`` during warm-up (only for the default random walk).
        per_chain_step_size: adapt one ``scale`` per chain (a ``[C]`` result) instead of one
            shared by all chains.
        target_accept: warm-up acceptance goal; ``None`` means 0.234 (0.44 when d = 1).
    """

    scale: float | Tensor = 1.0
    proposal: Proposal | None = None
    adapt_scale: bool = True
    per_chain_step_size: bool = False
    target_accept: float | None = None

    name: ClassVar[str] = "mh"
    requires: ClassVar[frozenset[str]] = frozenset({"log_prob"})
    adjusted: ClassVar[bool] = True
    grads_per_step: ClassVar[int] = 0

    def __post_init__(self):
        check_positive("scale", self.scale)
        if self.target_accept is not None:
            check_probability("target_accept", self.target_accept)
        if self.proposal is not None and not isinstance(self.proposal, Proposal):
            raise TypeError(
                f"proposal must be a genmcmc.samplers.proposals.Proposal; "
                f"got {type(self.proposal).__name__}"
            )

    @property
    def kernel(self) -> Proposal:
        if self.proposal is not None:
            return self.proposal
        return GaussianRandomWalk.unchecked(self.scale)

    def init(self, x0: Tensor, target: object) -> MHState:
        x0, lp, _ = self.initial_values(x0, target, log_prob=True, score=False)
        return MHState(x0, lp)

    def step(
        self, state: MHState, target: object, generator: torch.Generator
    ) -> tuple[MHState, MHInfo]:
        proposed = self.kernel.propose(state.position, generator)
        lp_new = log_prob(target, proposed.position)
        nonfinite = nonfinite_proposal(lp_new)
        log_alpha = lp_new - state.log_prob + proposed.log_correction
        accept_prob, accepted = metropolis(log_alpha, uniform(log_alpha, generator), nonfinite)
        new_state = MHState(
            select(accepted, proposed.position, state.position),
            torch.where(accepted, lp_new, state.log_prob),
        )
        return new_state, MHInfo(accept_prob, accepted, nonfinite.long(), proposed.component)

    def adaptation(self, num_warmup, state, target, generator):
        if not self.adapt_scale or self.proposal is not None or num_warmup < 1:
            return None
        goal = self.target_accept
        if goal is None:
            goal = 0.44 if state.position[0].numel() == 1 else 0.234
        return StepSizeAdaptation(self, "scale", goal, state.position)
