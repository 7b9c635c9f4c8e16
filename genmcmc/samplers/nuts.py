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
  ``p⁻``, ``p⁺`` its end momenta. Whenever two halves are joined — the sub-subtrees of a new
  subtree, and the subtree with the old trajectory after every doubling — it is checked on
  the whole and, as Stan ≥ 2.21 does, on each half extended by the other's adjacent leaf;
  a subtree that U-turns inside is discarded. (NumPyro and BlackJAX check the whole only;
  without the extra checks a whitened Gaussian whose step makes ~8 leapfrog steps per orbit
  never U-turns and runs to ``max_tree_depth``.)
- **Divergence**: a leaf whose energy error ``H − H₀`` exceeds ``divergence_threshold``
  (1000) or is not finite ends the transition; its subtree is discarded.

**Batching.** Every chain builds its own tree inside one ``[C, 3D + 2]`` tensor (position,
momentum and score flattened to ``D = prod(event)``, log density, energy), so that keeping or
moving a point is one ``torch.where``. All chains take their k-th leapfrog step together: the
trees differ only in depth and direction, so the position of a leaf inside a subtree — and
hence which U-turn checks it closes — is the same for every chain, and chains whose tree has
finished are masked (as BlackJAX's vmapped iterative NUTS). The loop asks the device once per
doubling whether any chain is still building: at most ``max_tree_depth`` host syncs per
transition, none per leapfrog step. A batch costs the deepest tree's leapfrog steps.

Warm-up is ``hmc``'s: Stan's windows, dual averaging toward ``target_accept`` (0.8) of the
mean Metropolis acceptance over the trajectory, diagonal or dense metric.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import torch
from torch import Tensor

from genmcmc.compiling import compiled
from genmcmc.samplers.adaptation import WindowAdaptation
from genmcmc.samplers.base import Sampler, randn_like
from genmcmc.samplers.hmc import HMC, one_step_hmc
from genmcmc.samplers.metric import (
    Metric,
    check_metric_shape,
    validate_metric_fields,
)
from genmcmc.targets.base import log_prob_and_score
from genmcmc.validation import check_bool, check_count, check_positive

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
        compile: take each leaf (leapfrog step, log_prob and score, weights, progressive
            draw) and each U-turn check through ``torch.compile`` (docs/samplers.md).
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
    compile: bool = False

    name: ClassVar[str] = "nuts"
    requires: ClassVar[frozenset[str]] = frozenset({"log_prob"})
    adjusted: ClassVar[bool] = True

    def __post_init__(self):
        validate_metric_fields(self)
        check_count("max_tree_depth", self.max_tree_depth)
        check_positive("divergence_threshold", self.divergence_threshold)
        check_bool("compile", self.compile)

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
        c, event = x.shape[0], x.shape[1:]
        metric = self.cached(("flat_metric", x.device, x.dtype), lambda: _flat_metric(self, x))
        momentum = metric.momentum(randn_like(x, generator).reshape(c, -1))
        energy0 = metric.kinetic_energy(momentum) - state.log_prob
        start = _point(
            x.reshape(c, -1), momentum, state.score.reshape(c, -1), state.log_prob, energy0
        )
        tree = _Tree(self, metric, event, start, generator)
        for depth in range(self.max_tree_depth):
            if not bool(tree.building.any()):  # the one host sync per doubling
                break
            tree.double(target, depth)
        draw, d = tree.draw, tree.size
        position, score = draw[:, :d].reshape(x.shape), draw[:, 2 * d : 3 * d].reshape(x.shape)
        new_state = NUTSState(position, draw[:, -2], score)
        accept_prob = tree.sum_accept / tree.num_leapfrog.clamp(min=1)
        info = NUTSInfo(
            accept_prob,
            tree.depth,
            tree.num_leapfrog,
            tree.divergent,
            draw[:, -1],
            tree.num_nonfinite,
        )
        return new_state, info

    def heuristic_kernel(self) -> HMC:
        return one_step_hmc(self)

    def adaptation(self, num_warmup, state, target, generator):
        if num_warmup < 1 or not (self.adapt_step_size or self.adapt_mass_matrix):
            return None
        return WindowAdaptation(self, state, target, generator, num_warmup)


def _flat_metric(sampler: NUTS, like: Tensor) -> Metric:
    """The metric on flattened ``[C, D]`` points (a diagonal reshaped to ``[D]`` / ``[C, D]``)."""
    m = sampler.inverse_mass_matrix
    if m is not None and sampler.metric == "diag":
        m = m.reshape(-1) if m.shape == like.shape[1:] else m.reshape(like.shape[0], -1)
    return Metric(m, sampler.metric, like)


def _point(x: Tensor, p: Tensor, s: Tensor, log_prob: Tensor, energy: Tensor) -> Tensor:
    """A phase point ``[C, 3D + 2]``: position, momentum, score, log density, energy."""
    return torch.cat((x, p, s, log_prob[:, None], energy[:, None]), dim=1)


def leaf(target: object, edge: Tensor, half_step: Tensor, metric: Metric, event) -> Tensor:
    """The phase point one leapfrog step from ``edge [C, 3D + 2]`` (``half_step [C, 1]``:
    ±ε/2 per chain; ``metric`` on flattened points; ``event`` the target's event shape)."""
    c, d = edge.shape[0], (edge.shape[1] - 2) // 3
    x, p, s = edge[:, :d], edge[:, d : 2 * d], edge[:, 2 * d : 3 * d]
    p_half = torch.addcmul(p, half_step, s)
    x_new = torch.addcmul(x, 2 * half_step, metric.velocity(p_half))
    log_prob, score = log_prob_and_score(target, x_new.view(c, *event))
    score = score.reshape(c, d)
    p_new = torch.addcmul(p_half, half_step, score)
    energy = metric.kinetic_energy(p_new) - log_prob
    return _point(x_new, p_new, score, log_prob, energy)


def grow_subtree(
    target: object,
    metric: Metric,
    event,
    half_step: Tensor,
    energy0: Tensor,
    log_uniform: Tensor,
    divergence_threshold: float,
    edge: Tensor,
    alive: Tensor,
    sub_draw: Tensor,
    sub_log_weight: Tensor,
    sub_rho: Tensor,
    statistics: tuple[Tensor, Tensor, Tensor, Tensor],
):
    """A subtree's next leaf, for the chains still ``alive``: the new edge, ``alive`` (not
    divergent), the subtree's progressive draw (``log_uniform [C]`` its coin), log weight and
    momentum sum, the leaf's momentum and velocity ``Σp``, and the transition's statistics
    ``(num_leapfrog, num_nonfinite, sum_accept, divergent)`` counted on."""
    new = leaf(target, edge, half_step, metric, event)
    edge = torch.where(alive[:, None], new, edge)
    energy = new[:, -1]
    # NaN or log p = +inf (energy −inf) is a non-finite leaf: weight 0, divergent
    log_weight = torch.nan_to_num(energy0 - energy, nan=-torch.inf, posinf=-torch.inf)
    num_leapfrog, num_nonfinite, sum_accept, divergent = statistics
    diverged = alive & (log_weight < -divergence_threshold)
    statistics = (
        num_leapfrog + alive,
        num_nonfinite + (alive & ~(energy > -torch.inf)),  # NaN, or log p = +inf
        sum_accept + alive * log_weight.clamp(max=0.0).exp(),
        divergent | diverged,
    )
    alive = alive & ~diverged
    total = torch.logaddexp(sub_log_weight, log_weight)
    take = alive & _keep_new(log_uniform, log_weight, total)
    sub_draw = torch.where(take[:, None], new, sub_draw)
    sub_log_weight = torch.where(alive, total, sub_log_weight)
    d = (new.shape[1] - 2) // 3
    momentum = new[:, d : 2 * d].contiguous()
    sub_rho = torch.where(alive[:, None], sub_rho + momentum, sub_rho)
    return (
        edge,
        alive,
        sub_draw,
        sub_log_weight,
        sub_rho,
        momentum,
        metric.velocity(momentum),
        statistics,
    )


@functools.cache
def compiled_grow() -> Callable:
    """:func:`grow_subtree` through :func:`~genmcmc.compiling.compiled`."""
    return compiled(grow_subtree, "the NUTS leaf")


@functools.cache
def compiled_turned_halves() -> Callable:
    """Stan's U-turn checks (:func:`_turned_halves`) through
    :func:`~genmcmc.compiling.compiled`."""
    return compiled(_turned_halves, "the NUTS U-turn check")


def _trailing(n: int, bit: int) -> int:
    """How many of ``n``'s lowest bits equal ``bit`` (0 or 1); ``n = 0`` has infinitely many
    trailing zeros (returned as 64)."""
    if bit == 0 and n == 0:
        return 64
    count = 0
    while (n >> count) & 1 == bit:
        count += 1
    return count


def _keep_new(log_uniform: Tensor, log_weight_new: Tensor, log_weight_kept: Tensor) -> Tensor:
    """``[C]`` bool: move to the new point or subtree, with probability
    ``min(1, W_new / W_kept)`` (W_kept includes W_new for progressive sampling in a subtree)."""
    return log_uniform < log_weight_new - log_weight_kept


def _turned(rho: Tensor, velocity_a: Tensor, velocity_b: Tensor) -> Tensor:
    """``[...]`` generalised U-turn: ``ρ · Σp⁻ ≤ 0`` or ``ρ · Σp⁺ ≤ 0`` (last dim: D)."""
    return (torch.linalg.vecdot(rho, velocity_a) <= 0) | (torch.linalg.vecdot(rho, velocity_b) <= 0)


def _turned_halves(start_prefix, start_v, middle, rho_end, end_v) -> Tensor:
    """``[C]`` Stan's three checks on a trajectory made of two halves: the whole, the first half
    with the second's first leaf, the second half with the first's last leaf. Momentum sums
    are prefix sums; ``middle`` is the second half's first leaf (prefix sum before it, p, Σp)
    and the first half's last leaf (p, Σp). The three checks are batched: ``[3, C, D]``."""
    middle_prefix, middle_p, middle_v, last_p, last_v = middle
    rho = torch.stack(
        (
            rho_end - start_prefix,
            middle_prefix - start_prefix + middle_p,
            rho_end - middle_prefix + last_p,
        )
    )
    first = torch.stack((start_v, start_v, last_v))
    second = torch.stack((end_v, middle_v, end_v))
    return _turned(rho, first, second).any(0)


class _Tree:
    """The trajectories of one NUTS transition, all chains at once, on ``[C, 3D + 2]`` phase
    points: the two ends, the sum of the momenta ``rho``, the log total weight, the current
    draw and per-chain statistics; ``building`` marks the chains still doubling."""

    def __init__(self, sampler: NUTS, metric: Metric, event, start: Tensor, generator):
        self.sampler, self.metric, self.generator, self.event = sampler, metric, generator, event
        self.size = (start.shape[1] - 2) // 3
        c, self.energy0 = start.shape[0], start[:, -1]
        self.left = self.right = self.draw = start
        self.rho = self.momentum(start)
        self.log_weight = torch.zeros_like(self.energy0)  # the start's weight exp(H₀ − H₀) = 1
        self.building = torch.ones(c, dtype=torch.bool, device=start.device)
        self.depth = torch.zeros(c, dtype=torch.long, device=start.device)
        self.num_leapfrog = torch.zeros_like(self.depth)
        self.num_nonfinite = torch.zeros_like(self.depth)
        self.sum_accept = torch.zeros_like(self.energy0)
        self.divergent = torch.zeros_like(self.building)

    def momentum(self, point: Tensor) -> Tensor:
        return point[:, self.size : 2 * self.size]

    def _log_uniform(self) -> Tensor:
        e = self.energy0
        return torch.rand(e.shape, generator=self.generator, device=e.device, dtype=e.dtype).log()

    def double(self, target: object, depth: int) -> None:
        """Build a subtree of ``2**depth`` leaves at a random end; merge it where valid."""
        e = self.energy0
        forward = self._log_uniform() < math.log(0.5)
        eps = torch.as_tensor(self.sampler.step_size, device=e.device, dtype=e.dtype)
        half_step = (0.5 * torch.where(forward, eps, -eps))[:, None]  # each chain's direction
        edge = start_edge = torch.where(forward[:, None], self.right, self.left)
        alive = self.building  # chains whose subtree is still valid
        sub_rho = torch.zeros_like(self.rho)
        sub_log_weight, sub_draw = torch.full_like(e, -torch.inf), edge
        # Per level k (sub-subtrees of 2**k leaves): at the sub-subtree's first leaf s, the
        # momentum sum before s, p_s, Σp_s, and p, Σp of the leaf before s.
        checkpoints: list[tuple[Tensor, ...] | None] = [None] * depth
        edge_p = self.momentum(edge).contiguous()  # as the leaves' (one compiled graph)
        previous = (edge_p, self.metric.velocity(edge_p))
        first = previous
        statistics = (self.num_leapfrog, self.num_nonfinite, self.sum_accept, self.divergent)
        grow, turned_halves = grow_subtree, _turned_halves
        if self.sampler.compile:
            grow, turned_halves = compiled_grow(), compiled_turned_halves()
        for n in range(2**depth):
            prefix = sub_rho
            edge, alive, sub_draw, sub_log_weight, sub_rho, momentum, velocity, statistics = grow(
                target,
                self.metric,
                self.event,
                half_step,
                self.energy0,
                self._log_uniform(),
                self.sampler.divergence_threshold,
                edge,
                alive,
                sub_draw,
                sub_log_weight,
                sub_rho,
                statistics,
            )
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
                turned = turned_halves(start_prefix, start_velocity, middle, sub_rho, velocity)
                alive = alive & ~turned
            previous = (momentum, velocity)
        self.num_leapfrog, self.num_nonfinite, self.sum_accept, self.divergent = statistics
        self._merge(sub_rho, sub_log_weight, sub_draw, edge, start_edge, forward, alive, first)

    def _merge(self, sub_rho, sub_log_weight, sub_draw, edge, start_edge, forward, valid, first):
        """Biased progressive sampling of the valid subtrees, new ends, and Stan's U-turn
        checks on the old trajectory (far end to ``start_edge``) joined with the subtree
        (``first`` leaf to ``edge``)."""
        take = valid & _keep_new(self._log_uniform(), sub_log_weight, self.log_weight)
        self.draw = torch.where(take[:, None], sub_draw, self.draw)
        self.log_weight = torch.where(
            valid, torch.logaddexp(self.log_weight, sub_log_weight), self.log_weight
        )
        far = torch.where(forward[:, None], self.left, self.right)
        self.right = torch.where((valid & forward)[:, None], edge, self.right)
        self.left = torch.where((valid & ~forward)[:, None], edge, self.left)
        old_rho = self.rho
        self.rho = torch.where(valid[:, None], self.rho + sub_rho, self.rho)
        self.depth += valid
        velocity = self.metric.velocity
        edge_p = self.momentum(start_edge)
        middle = (old_rho, *first, edge_p, velocity(edge_p))
        far_v, end_v = velocity(self.momentum(far)), velocity(self.momentum(edge))
        start = torch.zeros_like(self.rho)
        self.building = valid & ~_turned_halves(start, far_v, middle, self.rho, end_v)
