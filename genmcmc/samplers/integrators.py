"""The leapfrog (Störmer–Verlet) integrator of Hamiltonian dynamics, on batched chains.

For ``H(x, p) = −log p(x) + ½ pᵀ Σ p`` with the inverse mass matrix ``Σ = M⁻¹`` of a
:class:`~genmcmc.samplers.metric.Metric`:
``p ← p + (ε/2) ∇log p(x);  x ← x + ε Σ p;  p ← p + (ε/2) ∇log p(x)``. Symplectic and
time-reversible; the energy error is O(ε²) over a fixed trajectory length.

With ``wrap=True`` the position lives on the unit torus ``[0, 1)^event`` and the drift is
``x ← wrap(x + ε Σ p)`` (:func:`~genmcmc.samplers.proposals.wrap_unit`): a translation on
the torus, so the map stays volume-preserving and time-reversible for a target read as a
function on the torus.

:func:`compiled_leapfrog_step` is one step through ``torch.compile``: one fused kernel of
the kicks, the drift and the target's log_prob and score (the samplers' ``compile=True``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor

from genmcmc.compiling import compiled, while_loop
from genmcmc.samplers.base import per_chain, select
from genmcmc.samplers.metric import Metric
from genmcmc.samplers.proposals import wrap_unit
from genmcmc.targets.base import log_prob_and_score

__all__ = [
    "leapfrog",
    "integrate",
    "integrate_while",
    "leapfrog_step",
    "compiled_leapfrog_step",
    "Trajectory",
]


class Trajectory(NamedTuple):
    position: Tensor  # [C, *event]
    momentum: Tensor  # [C, *event]
    log_prob: Tensor  # [C]
    score: Tensor  # [C, *event]


def leapfrog(
    target: object,
    position: Tensor,
    momentum: Tensor,
    score: Tensor,
    step_size: float | Tensor,
    metric: Metric,
    num_steps: int,
    steps_per_chain: Tensor | None = None,
    wrap: bool = False,
) -> Trajectory:
    """Integrate ``num_steps`` leapfrog steps from ``(position, momentum)``.

    ``score`` is ∇log p at ``position`` (cached by the caller); ``step_size`` a float or a
    ``[C]`` tensor (a negative entry integrates that chain backward in time).
    ``steps_per_chain [C]`` (each in ``1..num_steps``) stops chain ``c`` after its own number
    of steps; the other chains go on. ``wrap=True`` wraps every position update onto
    ``[0, 1)``. Costs ``num_steps`` batched log_prob + score evaluations.
    """
    eps = per_chain(step_size, position)
    args = (target, position, momentum, score, eps, metric, num_steps, steps_per_chain, wrap)
    return integrate(leapfrog_step, *args)


def integrate(step, target, x, p, s, eps, metric, num_steps, steps_per_chain, wrap) -> Trajectory:
    """:func:`leapfrog`'s loop of ``num_steps`` calls of ``step`` (:func:`leapfrog_step` or
    :func:`compiled_leapfrog_step`); ``eps`` broadcast against ``x``."""
    lp = None
    for i in range(num_steps):
        x_new, p_new, s_new, lp_new = step(target, x, p, s, eps, metric, wrap)
        if steps_per_chain is None or i == 0:
            x, p, s, lp = x_new, p_new, s_new, lp_new
        else:
            active = steps_per_chain > i
            x, p, s = select(active, x_new, x), select(active, p_new, p), select(active, s_new, s)
            lp = select(active, lp_new, lp)
    return Trajectory(x, p, lp, s)


SHARED_UNROLL = (4, 2, 1)
"""Leapfrog steps per iteration of :func:`integrate_while`'s loops for a count shared by all
chains: as many fours as fit, then at most one two and one one. A compiled loop reads its
condition on the host every iteration; on the benchmark's rotated Gaussian (64 chains) the
loops alone cost 64 µs per step, against 76 µs in masked pairs and 51 µs unrolled; in whole
transitions (4, 2, 1), (4, 1), (2, 1) and (8, 4, 2, 1) are within noise, single steps 10%
slower."""


def integrate_while(step, target, x, p, s, lp, eps, metric, steps, wrap) -> Trajectory:
    """:func:`integrate` with the number of steps a tensor, in
    :func:`~genmcmc.compiling.while_loop` (one compiled graph whatever the number):
    ``steps`` 0-d (≥ 1) for all chains alone, in loops of :data:`SHARED_UNROLL` steps, or
    ``[C]`` for each chain its own, the batch as many as the longest (two steps per
    iteration, then the odd one; the finished chains' values kept by masks). ``lp [C]``:
    log p at ``x``. The same values as :func:`integrate`."""

    def leap(i, x, p, s, lp):
        return i + 1, *step(target, x, p, s, eps, metric, wrap)

    if steps.ndim:
        leap = _masked(leap, steps)
        sizes, steps = (2, 1), steps.max()
    else:
        sizes = SHARED_UNROLL
    carry = (torch.zeros((), dtype=torch.long, device=x.device), x, p, s, lp)
    for size in sizes:
        carry = while_loop(_fits(size, steps), _repeated(leap, size), carry)
    _, x, p, s, lp = carry
    return Trajectory(x, p, lp, s)


def _masked(leap: Callable, steps_per_chain: Tensor) -> Callable:
    """``leap`` that leaves the chains past their own number of steps where they are."""

    def masked(i, *old):
        _, *new = leap(i, *old)
        active = steps_per_chain > i
        return i + 1, *(select(active, n, o) for n, o in zip(new, old, strict=True))

    return masked


def _fits(size: int, steps: Tensor) -> Callable:
    return lambda i, *_: i + size <= steps


def _repeated(leap: Callable, size: int) -> Callable:
    def body(*carry):
        for _ in range(size):
            carry = leap(*carry)
        return carry

    return body


def leapfrog_step(
    target: object,
    x: Tensor,
    p: Tensor,
    s: Tensor,
    eps: float | Tensor,
    metric: Metric,
    wrap: bool,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """One leapfrog step from ``(x, p)`` with score ``s`` at ``x`` and ``eps`` broadcast
    against ``x``: ``(x', p', score(x') [C, *event], log p(x') [C])``."""
    p_half = p + (0.5 * eps) * s
    x_new = x + eps * metric.velocity(p_half)
    if wrap:
        x_new = wrap_unit(x_new)
    lp_new, s_new = log_prob_and_score(target, x_new)
    return x_new, p_half + (0.5 * eps) * s_new, s_new, lp_new


@functools.cache
def compiled_leapfrog_step() -> Callable:
    """:func:`leapfrog_step` through :func:`~genmcmc.compiling.compiled` (one graph per
    target, metric kind, ``wrap``, dtype and device, built on first use)."""
    return compiled(leapfrog_step, "the leapfrog step")
