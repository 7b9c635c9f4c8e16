"""What every registry sampler shares: the Sampler base class and input checks.

A sampler is a frozen dataclass of parameters with BlackJAX's split of state and algorithm:

- ``init(x0, target) -> State``: a NamedTuple of ``[C, ...]`` tensors;
- ``step(state, target, generator) -> (State, Info)``: one transition of every chain; it
  never mutates its inputs and accepts/rejects per chain with ``torch.where``;
- ``adaptation(num_warmup, ...)``: the warm-up adaptation the driver runs, or ``None``.

Adapted parameters are changed with ``dataclasses.replace``, so a sampler never changes in
place and the one returned by ``sample()`` carries the frozen warm-up result.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar, NamedTuple, Protocol

import torch
from torch import Tensor

from genmcmc.targets import base as evaluate
from genmcmc.targets.base import check_provides

__all__ = ["Sampler", "Adaptation", "per_chain", "check_state"]


class Adaptation(Protocol):
    """Warm-up adaptation: the driver calls ``start`` before the first warm-up step,
    ``update`` after every warm-up step and ``final`` after the last."""

    def start(self, sampler: Sampler) -> Sampler:
        """The sampler of the first warm-up step (e.g. at a heuristic initial step size)."""
        ...

    def update(self, sampler: Sampler, state: NamedTuple, info: NamedTuple) -> Sampler:
        """The sampler to use for the next warm-up step."""
        ...

    def final(self, sampler: Sampler) -> Sampler:
        """The sampler frozen at the end of warm-up."""
        ...


class Sampler:
    """Base class of the registry's samplers (subclasses are frozen dataclasses)."""

    name: ClassVar[str]
    requires: ClassVar[frozenset[str]]  # {"log_prob"} or {"score"}
    adjusted: ClassVar[bool]  # has a Metropolis accept/reject step
    grads_per_step: ClassVar[int] = 1  # score evaluations per step and chain, where fixed

    def init(self, x0: Tensor, target: object) -> NamedTuple:
        raise NotImplementedError

    def step(
        self, state: NamedTuple, target: object, generator: torch.Generator
    ) -> tuple[NamedTuple, NamedTuple]:
        raise NotImplementedError

    def adaptation(
        self, num_warmup: int, state: NamedTuple, target: object, generator: torch.Generator
    ) -> Adaptation | None:
        """The warm-up adaptation for ``num_warmup`` steps; ``None`` adapts nothing."""
        return None

    @property
    def scans(self) -> bool:
        """``sample()`` (without a callback) hands runs of steps to ``self.scan(state,
        target, generator, num_steps, adaptation, store) -> (sampler, state, stacked Info,
        positions)``, several steps per call, instead of calling :meth:`step` for each
        (``hmc``'s ``compile=True``: :meth:`~genmcmc.samplers.hmc.HMC.scan`)."""
        return False

    def replace(self, **changes: Any) -> Sampler:
        """A copy with ``changes``, validated like a new sampler."""
        return dataclasses.replace(self, **changes)

    def with_adapted(self, **changes: Any) -> Sampler:
        """A copy with adapted values (derived from valid ones) set without re-validation,
        which would synchronise with the device at every warm-up step."""
        new = copy.copy(self)
        new.__dict__.pop("_cache", None)
        for name, value in changes.items():
            object.__setattr__(new, name, value)
        return new

    def cached(self, key: Any, make: Callable[[], Any]) -> Any:
        """``make()``, computed once per sampler and ``key`` (a Cholesky factor, say);
        :meth:`with_adapted` starts a fresh cache."""
        cache = self.__dict__.setdefault("_cache", {})
        if key not in cache:
            cache[key] = make()
        return cache[key]

    def num_grad_evals(self, info: NamedTuple) -> int | Tensor:
        """Score evaluations of one step per chain: an int, or ``[C]`` where they vary
        (``nuts``, ``chees``, jittered ``hmc``: the leapfrog steps in ``info``)."""
        return self.grads_per_step

    def params(self) -> dict[str, Any]:
        """The sampler's parameters (tensors detached, on the CPU)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.detach().cpu() if isinstance(value, Tensor) else value
        return out

    def check_target(self, target: object) -> None:
        check_provides(target, set(self.requires), self.name)

    def initial_values(
        self, x0: Tensor, target: object, log_prob: bool, score: bool
    ) -> tuple[Tensor, Tensor | None, Tensor | None]:
        """Validate ``target`` and ``x0`` for ``init``; return ``(x0 detached, log p(x0) or
        None, score(x0) or None)``, each checked finite for every chain."""
        self.check_target(target)
        check_state(x0, target)
        x0 = x0.detach()
        lp = s = None
        if log_prob and score:
            lp, s = evaluate.log_prob_and_score(target, x0)
        elif log_prob:
            lp = evaluate.log_prob(target, x0)
        elif score:
            s = evaluate.score(target, x0)
        if lp is not None:
            check_initial_log_prob(lp, self.name)
        if s is not None:
            check_initial_score(s, self.name)
        return x0, lp, s


def per_chain(value: float | Tensor, x: Tensor) -> float | Tensor:
    """Broadcast a float or ``[C]`` tensor against ``x [C, *event]`` (for ``x * value``)."""
    if not isinstance(value, Tensor):
        return value
    if value.ndim == 1 and value.shape[0] != x.shape[0]:
        raise ValueError(
            f"a per-chain parameter has {value.shape[0]} entries but there are {x.shape[0]} chains"
        )
    value = value.to(device=x.device, dtype=x.dtype)
    return value.reshape(value.shape + (1,) * (x.ndim - value.ndim)) if value.ndim else value


def sum_event(x: Tensor) -> Tensor:
    """Sum over the event dimensions: ``[C, *event] -> [C]``."""
    return x.reshape(x.shape[0], -1).sum(dim=1)


def all_finite(x: Tensor) -> Tensor:
    """``[C, *event] -> [C]`` bool: every coordinate of the chain is finite (the max of |x|
    propagates NaN and inf; ~10x cheaper than ``isfinite(x).all`` over the event on CPU)."""
    return torch.isfinite(x.reshape(x.shape[0], -1).abs().amax(dim=1))


def check_state(x0: Tensor, target: object) -> None:
    """``ValueError`` for an initial state that is not a finite float ``[C, *event]`` tensor
    of the target's event shape (when the target declares ``event_shape``)."""
    if not isinstance(x0, Tensor):
        raise ValueError(f"x0 must be a torch.Tensor of shape [C, *event]; got {type(x0)}")
    if not x0.is_floating_point():
        raise ValueError(f"x0 must be a floating-point tensor; got dtype {x0.dtype}")
    if x0.ndim < 1 or x0.shape[0] < 1:
        raise ValueError(
            f"x0 must have shape [C, *event] with C >= 1 chains; got {tuple(x0.shape)}"
        )
    event_shape = getattr(target, "event_shape", None)
    if event_shape is not None and tuple(x0.shape[1:]) != tuple(event_shape):
        raise ValueError(
            f"x0 has shape {tuple(x0.shape)}; the target expects "
            f"[C, {', '.join(map(str, event_shape))}]"
        )
    bad = ~all_finite(x0)
    if bool(bad.any()):
        raise ValueError(f"x0 is not finite for chains {bad.nonzero().flatten().tolist()[:20]}")


def check_initial_log_prob(log_prob: Tensor, sampler: str) -> None:
    """``ValueError`` when log p(x0) is NaN/±inf for some chains: no chain may start at a
    point of zero or undefined density."""
    bad = ~torch.isfinite(log_prob)
    if bool(bad.any()):
        chains = bad.nonzero().flatten().tolist()
        raise ValueError(
            f"{sampler}: log_prob(x0) is not finite for chains {chains[:20]}"
            f"{' ...' if len(chains) > 20 else ''} (values {log_prob[bad][:5].tolist()}); "
            "start every chain inside the support"
        )


def check_initial_score(score: Tensor, sampler: str) -> None:
    bad = ~all_finite(score)
    if bool(bad.any()):
        raise ValueError(
            f"{sampler}: the score at x0 is not finite for chains "
            f"{bad.nonzero().flatten().tolist()[:20]}"
        )


def metropolis(log_alpha: Tensor, u: Tensor, nonfinite: Tensor) -> tuple[Tensor, Tensor]:
    """Per-chain Metropolis decision for ``log_alpha [C]`` with uniform draws ``u [C]``
    (:func:`uniform`, drawn by the caller so that a compiled kernel takes them as input).

    Returns ``(accept_prob [C], accepted [C] bool)``; chains flagged ``nonfinite`` (or with a
    NaN ratio) are rejected with ``accept_prob`` 0.
    """
    log_alpha = torch.where(nonfinite | torch.isnan(log_alpha), -torch.inf, log_alpha)
    log_alpha = log_alpha.clamp(max=0.0)
    accepted = torch.log(u) < log_alpha
    return log_alpha.exp(), accepted


def uniform(like: Tensor, generator: torch.Generator) -> Tensor:
    """``U[0, 1)`` draws of ``like``'s shape, dtype and device (a Metropolis test's ``u``)."""
    return torch.rand(like.shape, generator=generator, device=like.device, dtype=like.dtype)


def select(accepted: Tensor, new: Tensor, old: Tensor) -> Tensor:
    """Per-chain ``torch.where`` of ``[C, *event]`` tensors on an ``[C]`` mask."""
    return torch.where(accepted.reshape(accepted.shape + (1,) * (new.ndim - 1)), new, old)


def randn_like(x: Tensor, generator: torch.Generator) -> Tensor:
    return torch.randn(x.shape, generator=generator, device=x.device, dtype=x.dtype)


def nonfinite_proposal(log_prob: Tensor, score: Tensor | None = None) -> Tensor:
    """``[C]`` bool: the proposal's log density is NaN or +inf, or its score is not finite
    where the density is. ``-inf`` is a legitimate zero density (rejected, not counted)."""
    bad = torch.isnan(log_prob) | (log_prob == torch.inf)
    if score is not None:
        bad = bad | (torch.isfinite(log_prob) & ~all_finite(score))
    return bad
