"""The Target protocol and how samplers evaluate a target.

A target is any object with ``log_prob(x) -> [C]`` and/or ``score(x) -> [C, *event]``
(∇ₓ log p). A plain callable is taken as ``log_prob``. Noise-conditional targets take a
level: ``score(x, sigma)`` with ``sigma`` a ``[C]`` tensor, or ``log_prob(x, sigma)`` (a
noise-conditional energy; its score by autograd). A target that computes both more cheaply
together may also define ``log_prob_and_score(x) -> ([C], [C, *event])``.

When a sampler needs the score and the target has only ``log_prob``, the score is taken by
autograd with respect to ``x`` only (``torch.autograd.grad``), so model parameters never
receive ``.grad`` and every result is detached (while torch.compile traces, by
``torch.func.grad``: the same gradient, in a form that also traces inside a compiled loop).
This works inside ``torch.no_grad()`` but not inside ``torch.inference_mode()``, where
autograd is impossible.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

from genmcmc.compiling import is_compiling

__all__ = [
    "Target",
    "as_target",
    "from_log_prob",
    "from_score",
    "provides",
    "check_provides",
    "check_takes_level",
    "log_prob",
    "log_prob_and_score",
    "score",
]


@runtime_checkable
class Target(Protocol):
    """An unnormalised density on ``[C, *event]`` states."""

    def log_prob(self, x: Tensor) -> Tensor: ...


class _LogProbFn:
    """A target defined by its log density alone, ``log_prob(x)`` or ``log_prob(x, sigma)``."""

    def __init__(self, fn: Callable[..., Tensor]):
        if not callable(fn):
            raise TypeError(f"from_log_prob expects a callable, got {type(fn).__name__}")
        self.fn = fn

    def log_prob(self, x: Tensor, *level: Tensor) -> Tensor:
        return self.fn(x, *level)

    def __repr__(self) -> str:
        return f"from_log_prob({getattr(self.fn, '__name__', self.fn)!r})"


class _ScoreFn:
    """A target defined by its score alone, ``score(x)`` or ``score(x, sigma)``."""

    def __init__(self, fn: Callable[..., Tensor]):
        if not callable(fn):
            raise TypeError(f"from_score expects a callable, got {type(fn).__name__}")
        self.fn = fn

    def score(self, x: Tensor, *level: Tensor) -> Tensor:
        return self.fn(x, *level)

    def __repr__(self) -> str:
        return f"from_score({getattr(self.fn, '__name__', self.fn)!r})"


def from_log_prob(fn: Callable[..., Tensor]) -> _LogProbFn:
    """Wrap ``fn(x) -> [C]`` (or ``fn(x, sigma)``) as a target (score by autograd)."""
    return _LogProbFn(fn)


def from_score(fn: Callable[..., Tensor]) -> _ScoreFn:
    """Wrap ``fn(x) -> [C, *event]`` (or ``fn(x, sigma)``) as a score-only target."""
    return _ScoreFn(fn)


def as_target(obj: object) -> object:
    """Return ``obj`` as a target: objects with ``log_prob``/``score`` pass through, a plain
    callable becomes ``from_log_prob(obj)``."""
    if provides(obj):
        return obj
    if callable(obj):
        return _LogProbFn(obj)
    raise TypeError(
        f"a target needs a log_prob(x) or score(x) method or must be a callable log_prob; "
        f"got {type(obj).__name__}"
    )


def provides(target: object) -> set[str]:
    """The subset of ``{"log_prob", "score"}`` that ``target`` implements."""
    return {name for name in ("log_prob", "score") if callable(getattr(target, name, None))}


def check_provides(target: object, requires: set[str], sampler: str) -> None:
    """Raise ``TypeError`` when ``target`` cannot give what ``sampler`` requires.

    ``"score"`` is satisfied by a ``log_prob`` too (autograd), ``"log_prob"`` only by itself.
    """
    have = provides(target)
    usable = have | ({"score"} if "log_prob" in have else set())
    missing = requires - usable
    if missing:
        raise TypeError(
            f"sampler {sampler!r} needs the target's {' and '.join(sorted(missing))}, but "
            f"{type(target).__name__} provides only {sorted(have) or 'nothing'}; "
            + (
                "a score-only target can be sampled with 'ula' or 'annealed_langevin'"
                if have == {"score"}
                else "give the target a log_prob(x) method"
            )
        )


def _check_autograd(where: str) -> None:
    if is_compiling():  # torch.compile cannot trace the mode query
        return
    if torch.is_inference_mode_enabled():
        raise RuntimeError(
            f"{where} needs autograd for the score of a log_prob-only target, which is "
            "impossible inside torch.inference_mode(); call it under torch.no_grad() instead "
            "(in Lightning: Trainer(inference_mode=False)), or give the target a score(x) method"
        )


def log_prob(target: object, x: Tensor) -> Tensor:
    """``target.log_prob(x)`` as a detached ``[C]`` tensor (no graph is built)."""
    with torch.no_grad():
        out = target.log_prob(x)
    _check_batch(out, x, "log_prob")
    return out.detach()


def score(target: object, x: Tensor, *level: Tensor) -> Tensor:
    """∇ₓ log p(x) (at the noise ``level``, if given) as a detached ``[C, *event]`` tensor,
    from ``target.score(x, *level)`` when it exists, else by autograd of
    ``target.log_prob(x, *level)`` with respect to ``x`` only; a ``log_prob`` that takes no
    level is a ``TypeError``."""
    if callable(getattr(target, "score", None)):
        with torch.no_grad():
            out = target.score(x, *level)
        if out.shape != x.shape:
            raise ValueError(
                f"{type(target).__name__}.score returned shape {tuple(out.shape)}; "
                f"expected the state's shape {tuple(x.shape)}"
            )
        return out.detach()
    if level:
        check_takes_level(target, len(level))
        return _autograd_log_prob_and_score(target, x, *level)[1]
    return log_prob_and_score(target, x)[1]


def log_prob_and_score(target: object, x: Tensor) -> tuple[Tensor, Tensor]:
    """``(log p(x) [C], ∇ₓ log p(x) [C, *event])``, both detached.

    Uses ``target.log_prob_and_score(x)`` when the target has it (one pass for both),
    else ``target.score`` when it has one (no autograd), otherwise one backward pass through
    ``target.log_prob``. Gradients flow to ``x`` only, never to model parameters.
    """
    joint = getattr(target, "log_prob_and_score", None)
    if callable(joint):
        with torch.no_grad():
            out, grad = joint(x)
        _check_batch(out, x, "log_prob_and_score")
        return out.detach(), grad.detach()
    if callable(getattr(target, "score", None)):
        return log_prob(target, x), score(target, x)
    return _autograd_log_prob_and_score(target, x)


def _autograd_log_prob_and_score(
    target: object, x: Tensor, *level: Tensor
) -> tuple[Tensor, Tensor]:
    """``target.log_prob(x, *level)`` and its gradient in ``x`` by one backward pass."""
    _check_autograd(f"the score of {type(target).__name__}")
    if is_compiling():  # a functional gradient also traces inside torch.compile's loops
        return _functional_log_prob_and_score(target, x, *level)
    with torch.enable_grad():
        x_ = x.detach().requires_grad_(True)
        out = target.log_prob(x_, *level)
        _check_batch(out, x, "log_prob")
        if not out.requires_grad:  # constant in x
            return out.detach(), torch.zeros_like(x)
        (grad,) = torch.autograd.grad(out.sum(), x_)
    return out.detach(), grad.detach()


def _functional_log_prob_and_score(
    target: object, x: Tensor, *level: Tensor
) -> tuple[Tensor, Tensor]:
    """:func:`_autograd_log_prob_and_score` by ``torch.func.grad``: the form that
    torch.compile traces inside a higher-order loop (``scan``), where a backward pass
    through ``torch.autograd.grad`` cannot run."""

    def total(x_: Tensor) -> tuple[Tensor, Tensor]:
        out = target.log_prob(x_, *level)
        _check_batch(out, x, "log_prob")
        return out.sum(), out

    grad, out = torch.func.grad(total, has_aux=True)(x)
    return out.detach(), grad.detach()


def check_takes_level(target: object, num_levels: int) -> None:
    """``TypeError`` unless the target's log density takes ``x`` and ``num_levels`` noise
    levels (a level must never be dropped silently)."""
    fn = target.fn if isinstance(target, _LogProbFn) else target.log_prob
    try:
        signature = inspect.signature(fn)
    except (TypeError, ValueError):  # no signature to inspect (a builtin): call it and see
        return
    try:
        signature.bind(None, *[None] * num_levels)
    except TypeError:
        name = repr(target) if isinstance(target, _LogProbFn) else type(target).__name__
        raise TypeError(
            f"the score of {name} was asked for at a noise level, but its log_prob{signature} "
            "takes no level; a noise-conditional target needs log_prob(x, sigma) or "
            "score(x, sigma)"
        ) from None


def _check_batch(out: Tensor, x: Tensor, what: str) -> None:
    if not isinstance(out, Tensor) or out.shape != x.shape[:1]:
        shape = tuple(out.shape) if isinstance(out, Tensor) else type(out).__name__
        raise ValueError(
            f"target.{what} must return one value per chain, shape [{x.shape[0]}]; got {shape}"
        )
