"""The No-U-Turn Sampler, multinomial variant (Hoffman & Gelman 2014,
https://arxiv.org/abs/1111.4246; Betancourt 2017, https://arxiv.org/abs/1701.02434), as Stan,
NumPyro and BlackJAX run it, on batched chains.

One transition draws a momentum and doubles a trajectory of leapfrog steps, forward or
backward in time at random, until it makes a U-turn, diverges or reaches ``max_tree_depth``
doublings. The next state is drawn from the trajectory's points with weights ``exp(−H)``:
uniformly in proportion to the weights inside each new subtree, and, between the old
trajectory and the new subtree, with Stan's *biased progressive sampling* (the subtree's draw
replaces the current one with probability ``min(1, W_subtree / W_old)``), which favours
points far from the start.

- **U-turn**: the generalised criterion (Betancourt 2017, Sec. A.4.2) with Stan's ρ, the sum
  of the momenta of a (sub)trajectory: it U-turns when ``ρ · Σp⁻ ≤ 0`` or ``ρ · Σp⁺ ≤ 0``,
  ``p⁻``, ``p⁺`` its end momenta. It is checked for the whole trajectory after every
  doubling and for every balanced sub-subtree of a new subtree (a subtree that U-turns
  inside is discarded). Stan's extra checks across adjacent subtrees (Stan ≥ 2.21) are not
  made; NumPyro and BlackJAX do not make them either.
- **Divergence**: a leaf whose energy error ``H − H₀`` exceeds ``divergence_threshold``
  (1000) or is not finite ends the transition; its subtree is discarded.

**Batching.** Every chain builds its own tree inside one ``[C, 3, *event]`` tensor (position,
momentum, score). All chains take their k-th leapfrog step together: the trees differ only in
depth and direction, so the position of a leaf inside a subtree — and hence which U-turn
checks it closes — is the same for every chain, and chains whose tree has finished are masked
(as BlackJAX's vmapped iterative NUTS). The loop asks the device once per doubling whether
any chain is still building: at most ``max_tree_depth`` host syncs per transition, none per
leapfrog step. A batch costs the deepest tree's leapfrog steps.

Warm-up is ``hmc``'s: Stan's windows, dual averaging toward ``target_accept`` (0.8) of the
mean Metropolis acceptance over the trajectory, diagonal or dense metric.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch
from torch import Tensor

from genmcmc.samplers.adaptation import WindowAdaptation
from genmcmc.samplers.base import (
    Sampler,
    all_finite,
    check_count,
    check_positive,
    nonfinite_proposal,
    randn_like,
    select,
    sum_event,
)
from genmcmc.samplers.hmc import HMC
from genmcmc.samplers.integrators import leapfrog
from genmcmc.samplers.metric import (
    Metric,
    check_metric_shape,
    metric_of,
    validate_metric_fields,
)

__all__ = ["NUTS", "NUTSState", "NUTSInfo"]


class NUTSState(NamedTuple):
    position: Tensor  # [C, *event]
    log_prob: Tensor  # [C]
    score: Tensor  # [C, *event]


class NUTSInfo(NamedTuple):
    accept_prob: Tensor  # [C] mean over the trajectory's leaves of min(1, exp(H₀ − H)) (Stan)
    tree_depth: Tensor  # [C] int64, doublings kept (a discarded last subtree is not counted)
    num_leapfrog: Tensor  # [C] int64, leapfrog steps the chain took (its gradient evaluations)
    divergent: Tensor  # [C] bool, a leaf's energy error exceeded the threshold or was not finite
    energy: Tensor  # [C] H of the drawn state with its momentum (for E-BFMI)
    num_nonfinite: Tensor  # [C] int, leaves with a NaN/inf log_prob or score (divergent)


@dataclass(frozen=True)
class NUTS(Sampler):
    """Multinomial NUTS with the generalised U-turn criterion.

    Args:
        step_size: leapfrog step ε, float or ``[C]`` tensor.
        max_tree_depth: at most ``2**max_tree_depth − 1`` leapfrog steps per transition.
        inverse_mass_matrix, metric: as ``hmc``'s (diagonal or dense M⁻¹).
        adapt_step_size, adapt_mass_matrix, per_chain_step_size, target_accept: warm-up, as
            ``hmc``'s.
        divergence_threshold: energy error beyond which a leaf is divergent (Stan's 1000).
    """

    step_size: float | Tensor = 0.1
    max_tree_depth: int = 10
    inverse_mass_matrix: Tensor | None = None
    metric: str = "diag"
    adapt_step_size: bool = True
    adapt_mass_matrix: bool = True
    per_chain_step_size: bool = False
    target_accept: float = 0.8
    divergence_threshold: float = 1000.0

    name: ClassVar[str] = "nuts"
    requires: ClassVar[frozenset[str]] = frozenset({"log_prob"})
    adjusted: ClassVar[bool] = True

    def __post_init__(self):
        validate_metric_fields(self)
        check_count("max_tree_depth", self.max_tree_depth)
        check_positive("divergence_threshold", self.divergence_threshold)

    @property
    def grads_per_step(self) -> int:
        return 2**self.max_tree_depth - 1  # the most; num_grad_evals counts the steps taken

    def num_grad_evals(self, info: NUTSInfo) -> Tensor:
        return info.num_leapfrog

    def init(self, x0: Tensor, target: object) -> NUTSState:
        x0, lp, s = self.initial_values(x0, target, log_prob=True, score=True)
        check_metric_shape(self.inverse_mass_matrix, self.metric, x0)
        return NUTSState(x0, lp, s)

    def step(
        self, state: NUTSState, target: object, generator: torch.Generator
    ) -> tuple[NUTSState, NUTSInfo]:
        x = state.position
        metric = metric_of(self, x)
        momentum = metric.momentum(randn_like(x, generator))
        energy0 = -state.log_prob + metric.kinetic_energy(momentum)
        start = torch.stack((x, momentum, state.score), dim=1)  # [C, 3, *event]
        tree = _Tree(self, metric, start, state.log_prob, energy0, generator)
        for depth in range(self.max_tree_depth):
            if not bool(tree.building.any()):  # the one host sync per doubling
                break
            tree.double(target, depth)
        draw = tree.draw
        new_state = NUTSState(draw[:, 0], tree.draw_log_prob, draw[:, 2])
        accept_prob = tree.sum_accept / tree.num_leapfrog.clamp(min=1)
        info = NUTSInfo(
            accept_prob,
            tree.depth,
            tree.num_leapfrog,
            tree.divergent,
            tree.draw_energy,
            tree.num_nonfinite,
        )
        return new_state, info

    def heuristic_kernel(self) -> HMC:
        """One leapfrog step with this metric, for the step-size heuristic (as Stan)."""
        return HMC(
            step_size=self.step_size,
            num_steps=1,
            inverse_mass_matrix=self.inverse_mass_matrix,
            metric=self.metric,
            adapt_step_size=False,
            adapt_mass_matrix=False,
            divergence_threshold=self.divergence_threshold,
        )

    def adaptation(self, num_warmup, state, target, generator):
        if num_warmup < 1 or not (self.adapt_step_size or self.adapt_mass_matrix):
            return None
        return WindowAdaptation(self, state, target, generator, num_warmup)


def _trailing(n: int, bit: int) -> int:
    """How many of ``n``'s lowest bits equal ``bit`` (0 or 1); ``n = 0`` has infinitely many
    trailing zeros (returned as 64)."""
    if bit == 0 and n == 0:
        return 64
    count = 0
    while (n >> count) & 1 == bit:
        count += 1
    return count


class _Tree:
    """The trajectories of one NUTS transition, all chains at once.

    ``z`` tensors are phase points ``[C, 3, *event]``: position, momentum, score. The
    trajectory keeps its two ends, the sum of its momenta ``rho``, its log total weight
    ``log_weight`` and its current draw; ``building`` marks the chains still doubling.
    """

    def __init__(self, sampler: NUTS, metric: Metric, start: Tensor, log_prob, energy0, gen):
        self.sampler, self.metric, self.generator = sampler, metric, gen
        self.energy0 = energy0
        c = start.shape[0]
        self.left = self.right = start
        self.left_log_prob = self.right_log_prob = log_prob
        self.rho = start[:, 1]
        self.log_weight = torch.zeros_like(energy0)  # the start's weight exp(H₀ − H₀) = 1
        self.draw, self.draw_log_prob, self.draw_energy = start, log_prob, energy0
        self.building = torch.ones(c, dtype=torch.bool, device=start.device)
        self.depth = torch.zeros(c, dtype=torch.long, device=start.device)
        self.num_leapfrog = torch.zeros_like(self.depth)
        self.num_nonfinite = torch.zeros_like(self.depth)
        self.sum_accept = torch.zeros_like(energy0)
        self.divergent = torch.zeros_like(self.building)

    def _uniform(self) -> Tensor:
        e = self.energy0
        return torch.rand(e.shape, generator=self.generator, device=e.device, dtype=e.dtype)

    def _turning(self, rho: Tensor, velocity_a: Tensor, velocity_b: Tensor) -> Tensor:
        """``[C]`` generalised U-turn: ``ρ · Σp⁻ ≤ 0`` or ``ρ · Σp⁺ ≤ 0``."""
        return (sum_event(rho * velocity_a) <= 0) | (sum_event(rho * velocity_b) <= 0)

    def double(self, target: object, depth: int) -> None:
        """Build a subtree of ``2**depth`` leaves at a random end; merge it where valid."""
        forward = self._uniform() < 0.5
        e = self.energy0
        eps = torch.as_tensor(self.sampler.step_size, device=e.device, dtype=e.dtype)
        step = torch.where(forward, eps, -eps)  # [C]: each chain's direction in time
        edge = start_edge = select(forward, self.right, self.left)
        alive = self.building.clone()  # chains whose subtree is still valid
        sub = _Subtree(self.energy0)
        # Per level k (sub-subtrees of 2**k leaves): at the sub-subtree's first leaf s, the
        # momentum sum before s, p_s, Σp_s, and p, Σp of the leaf before s.
        checkpoints: list[tuple[Tensor, ...] | None] = [None] * depth
        previous = (start_edge[:, 1], self.metric.velocity(start_edge[:, 1]))
        first = previous
        for n in range(2**depth):
            x, p, s = edge.unbind(1)
            end = leapfrog(target, x, p, s, step, self.metric, 1)
            leaf = torch.stack((end.position, end.momentum, end.score), dim=1)
            edge = select(alive, leaf, edge)
            energy = -end.log_prob + self.metric.kinetic_energy(end.momentum)
            error = torch.nan_to_num(energy - self.energy0, nan=torch.inf)
            bad = nonfinite_proposal(end.log_prob, end.score) | ~all_finite(end.position)
            diverged = alive & (bad | ~(error <= self.sampler.divergence_threshold))
            self.num_leapfrog += alive
            self.num_nonfinite += alive & bad
            accept = torch.where(bad, 0.0, torch.exp((-error).clamp(max=0.0)))
            self.sum_accept += torch.where(alive, accept, 0.0)
            self.divergent |= diverged
            alive = alive & ~diverged
            sub.add(leaf, end.log_prob, energy, -error, alive, self._uniform())
            momentum, velocity = end.momentum, self.metric.velocity(end.momentum)
            prefix = sub.rho
            sub.rho = select(alive, sub.rho + momentum, sub.rho)
            if n == 0:
                first = (momentum, velocity)
            for k in range(1, min(_trailing(n, 0), depth) + 1):  # sub-subtrees starting here
                checkpoints[k - 1] = (prefix, momentum, velocity, *previous)
            for k in range(1, min(_trailing(n, 1), depth) + 1):  # sub-subtrees ending here
                start_prefix, _, start_velocity, _, _ = checkpoints[k - 1]
                if k == 1:  # halves {n - 1} and {n}
                    middle = (prefix, momentum, velocity, *checkpoints[0][1:3])
                else:  # the right half's first leaf m and the leaf m - 1 before it
                    middle = checkpoints[k - 2]
                turned = self._turning_halves(
                    start_prefix, start_velocity, middle, sub.rho, velocity
                )
                alive = alive & ~turned
            previous = (momentum, velocity)
        self._merge(sub, edge, start_edge, forward, alive, first)

    def _turning_halves(self, start_prefix, start_velocity, middle, rho_end, end_velocity):
        """Stan's three checks on a subtree made of two halves: the whole, the first half with
        the second's first leaf, the second half with the first's last leaf. Momentum sums
        are prefix sums within the subtree; ``middle`` is the second half's first leaf
        (prefix before it, p, Σp) and the first half's last leaf (p, Σp)."""
        middle_prefix, middle_p, middle_v, last_p, last_v = middle
        whole = self._turning(rho_end - start_prefix, start_velocity, end_velocity)
        first_half = middle_prefix - start_prefix + middle_p
        second_half = rho_end - middle_prefix + last_p
        return (
            whole
            | self._turning(first_half, start_velocity, middle_v)
            | self._turning(second_half, last_v, end_velocity)
        )

    def _merge(self, sub, edge, start_edge, forward, valid, first) -> None:
        """Biased progressive sampling of the valid subtrees, new ends, and Stan's U-turn
        checks on the old trajectory (far end to ``start_edge``) joined with the subtree
        (``first`` leaf to ``edge``)."""
        take = valid & (torch.log(self._uniform()) < sub.log_weight - self.log_weight)
        self.draw = select(take, sub.draw, self.draw)
        self.draw_log_prob = torch.where(take, sub.draw_log_prob, self.draw_log_prob)
        self.draw_energy = torch.where(take, sub.draw_energy, self.draw_energy)
        self.log_weight = torch.where(
            valid, torch.logaddexp(self.log_weight, sub.log_weight), self.log_weight
        )
        far = select(forward, self.left, self.right)
        self.right = select(valid & forward, edge, self.right)
        self.left = select(valid & ~forward, edge, self.left)
        old_rho = self.rho
        self.rho = select(valid, self.rho + sub.rho, self.rho)
        self.depth += valid
        velocity = self.metric.velocity
        edge_p = start_edge[:, 1]
        middle = (old_rho, *first, edge_p, velocity(edge_p))
        turned = self._turning_halves(
            0.0, velocity(far[:, 1]), middle, self.rho, velocity(edge[:, 1])
        )
        self.building = valid & ~turned


class _Subtree:
    """A subtree being built leaf by leaf: its momentum sum, log weight and its draw, drawn
    in proportion to the leaves' weights by progressive sampling (the same law as Stan's
    recursive uniform merging)."""

    def __init__(self, like: Tensor):
        self.rho: Tensor | float = 0.0
        self.log_weight = torch.full_like(like, -torch.inf)
        self.draw: Tensor | None = None
        self.draw_log_prob = self.draw_energy = like

    def add(self, leaf, log_prob, energy, log_weight, alive, uniform) -> None:
        total = torch.logaddexp(self.log_weight, log_weight)
        take = alive & (torch.log(uniform) < log_weight - total)
        self.draw = leaf if self.draw is None else select(take, leaf, self.draw)
        self.draw_log_prob = torch.where(take, log_prob, self.draw_log_prob)
        self.draw_energy = torch.where(take, energy, self.draw_energy)
        self.log_weight = torch.where(alive, total, self.log_weight)
