"""``torch.compile`` for the package's hot kernels, with an eager fallback.

The samplers' ``compile=True`` (``hmc``'s transition, ``chees``'s leapfrog step, ``nuts``'s
leaf and U-turn check, the ``mala`` step) and the renderer's ``compile=True`` (the vertex
kernel) run a pure tensor function through :func:`compiled`. The kernels take every random
number as an argument, drawn eagerly from the explicit generator, so a compiled chain
consumes the same stream as an eager one and differs from it only by rounding (fused
arithmetic).

While a kernel runs, dynamo traces ``torch.autograd.grad`` (a target's own backward pass,
in the graph instead of a graph break; the score of a log_prob-only target is taken by
``torch.func.grad`` while compiling), captures the scalar reads that inductor's lowering of
:func:`scan` makes, and may build up to ``RECOMPILE_LIMIT`` graphs; the settings are
restored after each call, so a user's own compiled code is left alone.

:func:`scan` is the loop of several transitions in one compiled call (``hmc``'s
``compile=True``): torch's ``scan`` operator while dynamo traces, a plain Python loop
otherwise (the eager fallback); :func:`while_loop` likewise (``chees``'s leapfrog loop,
whose number of steps changes from transition to transition).
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import Any

import torch
from torch.utils._pytree import tree_flatten, tree_map, tree_unflatten

__all__ = ["RECOMPILE_LIMIT", "compiled", "is_compiling", "scan", "while_loop"]

RECOMPILE_LIMIT = 64
"""Graphs one kernel may build (one per target, flag combination, dtype, device and shape
class); torch's default of 8 would send later ones back to eager."""

_DYNAMO_SETTINGS = {
    "recompile_limit": RECOMPILE_LIMIT,
    "trace_autograd_ops": True,
    "capture_scalar_outputs": True,
}

is_compiling = getattr(torch.compiler, "is_compiling", lambda: False)  # torch >= 2.3


def compiled(fn: Callable, what: str, **options: Any) -> Callable:
    """``fn`` through ``torch.compile(fn, **options)``, built on first use. Where compilation
    fails (no C++ compiler for the CPU backend, no Triton for CUDA, a target dynamo cannot
    trace) it warns once, naming ``what``, and runs ``fn`` itself from then on; an error that
    ``fn`` raises eagerly too (a bad target, say) is raised as it is."""
    kernel = torch.compile(fn, **options)
    state = {"kernel": kernel}
    config = torch._dynamo.config
    settings = {k: v for k, v in _DYNAMO_SETTINGS.items() if hasattr(config, k)}

    @functools.wraps(fn)
    def run(*args):
        if state["kernel"] is fn:
            return fn(*args)
        saved = {k: getattr(config, k) for k in settings}
        try:
            for k, v in settings.items():
                setattr(config, k, v)
            return kernel(*args)
        except Exception as error:  # inductor raises many types; fn itself is exact
            out = fn(*args)
            first = str(error).splitlines()[0] if str(error) else ""
            warnings.warn(
                f"torch.compile of {what} failed ({type(error).__name__}: {first}); "
                "running it eagerly",
                RuntimeWarning,
                stacklevel=3,
            )
            state["kernel"] = fn
            return out
        finally:
            for k, v in saved.items():
                setattr(config, k, v)

    return run


def scan(body: Callable, carry: Any, xs: Any) -> tuple[Any, Any]:
    """``carry, y_k = body(carry, xs[k])`` for ``k = 0 .. K−1`` (``xs``: a pytree of
    ``[K, ...]`` tensors): the final carry and the ``y_k`` stacked to ``[K, ...]``.

    While dynamo traces, torch's ``scan`` operator: the loop stays one graph whatever K is
    (``body`` must not return its inputs unchanged: clone them). Otherwise a Python loop.
    """
    if is_compiling():
        from torch._higher_order_ops.scan import scan as torch_scan

        return torch_scan(body, carry, xs)
    leaves, spec = tree_flatten(xs)
    ys = []
    for k in range(leaves[0].shape[0]):
        carry, y = body(carry, tree_unflatten([x[k] for x in leaves], spec))
        ys.append(y)
    return carry, tree_map(lambda *y: torch.stack(y), *ys)


def while_loop(cond: Callable, body: Callable, carry: tuple) -> tuple:
    """``while cond(*carry): carry = body(*carry)`` over a tuple of tensors; ``cond`` returns
    a 0-d bool tensor. While dynamo traces, torch's ``while_loop`` operator (one graph
    whatever the trip count; ``body`` returns tensors of its inputs' shapes and dtypes).
    Otherwise a Python loop."""
    if is_compiling():
        from torch._higher_order_ops.while_loop import while_loop as torch_while_loop

        return torch_while_loop(cond, body, carry)
    while bool(cond(*carry)):
        carry = body(*carry)
    return carry
