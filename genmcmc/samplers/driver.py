"""``sample()``: run any registry sampler on batched chains, with warm-up and storage."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor
from tqdm.auto import tqdm

from genmcmc.samplers.base import Sampler
from genmcmc.samplers.chains import Chains, Checkpoint
from genmcmc.targets.base import as_target
from genmcmc.validation import check_count, check_int

__all__ = ["sample", "make_generator"]

REFRESH_EVERY = 25  # steps between progress-bar updates (the only host syncs in the loop)


def make_generator(seed: int | torch.Generator | None, device: torch.device) -> torch.Generator:
    """A ``torch.Generator`` on ``device``: ``seed`` may be an int, a generator (used as is;
    it must live on ``device``) or ``None`` (a seed drawn from torch's global RNG)."""
    if isinstance(seed, torch.Generator):
        if seed.device.type != torch.device(device).type:
            raise ValueError(
                f"the generator is on {seed.device} but the chains are on {device}; "
                f"create it with torch.Generator(device={str(device)!r})"
            )
        return seed
    if seed is None:
        seed = int(torch.randint(0, 2**62, (), dtype=torch.int64))
    return torch.Generator(device=device).manual_seed(check_int("seed", seed))


def sample(
    target: object,
    sampler: Sampler | None,
    x0: Tensor | Chains | Checkpoint,
    num_samples: int,
    *,
    num_warmup: int = 0,
    thin: int = 1,
    seed: int | torch.Generator | None = None,
    progress: bool = True,
    callback: Callable[[int, NamedTuple, NamedTuple], bool | None] | None = None,
    store: bool = True,
    store_info: bool = True,
) -> Chains:
    """Run ``sampler`` on ``target`` from ``x0 [C, *event]``, or continue a previous run.

    ``num_warmup`` adaptation steps (then frozen) are followed by ``num_samples * thin``
    steps, of which every ``thin``-th is kept: ``samples [num_samples, C, *event]``.

    **Continuing.** ``x0`` may be the :class:`Chains` of an earlier call, or its
    :meth:`Chains.checkpoint` (also after ``torch.save`` / ``torch.load``): the chains go on
    from their final sampler states, without a new ``init``. ``sampler=None`` takes the run's
    frozen (adapted) sampler; another sampler of the same class may be given (a new step
    size, say). ``seed=None`` continues the run's random stream, so two calls of 500 draws
    equal one call of 1000, bit for bit; an int or a generator starts another stream. A
    ``num_warmup > 0`` adapts again from the current states. The target must be the same:
    the states cache its log density and score.

    ``callback(step, state, info)`` is called after every step (warm-up included; ``step``
    counts from 0 in each call, draws start at ``num_warmup``) with the sampler's State and
    Info, so long runs can stream reductions (running means, image splats) with
    ``store=False`` (no draws) and ``store_info=False`` (no per-draw info) instead of keeping
    every draw. Keep callbacks on the device: a ``.item()`` there syncs every step. A callback
    that returns ``True`` stops sampling after that step (a wall-clock budget, say);
    ``Chains`` then holds the draws made so far and ``num_steps`` the steps run.

    Unadjusted samplers (``ula``, ``annealed_langevin``) raise ``FloatingPointError`` naming
    the chains and the step at which a state became non-finite.
    """
    check_count("num_samples", num_samples, minimum=0)
    check_count("num_warmup", num_warmup, minimum=0)
    check_count("thin", thin)
    target = as_target(target)
    if isinstance(x0, Chains | Checkpoint):
        sampler, state, generator = _resume(x0, sampler, seed)
    else:
        _check_sampler(sampler)
        generator = make_generator(seed, x0.device if isinstance(x0, Tensor) else "cpu")
        state = sampler.init(x0, target)
    x = state.position
    num_chains, total = x.shape[0], num_warmup + num_samples * thin

    adaptation = sampler.adaptation(num_warmup, state, target, generator) if num_warmup else None
    if adaptation is not None:
        sampler = adaptation.start(sampler)
    samples = (
        torch.empty((num_samples, *x.shape), device=x.device, dtype=x.dtype) if store else None
    )
    info_store: dict[str, Tensor] = {}
    first_bad_step = torch.full((num_chains,), -1, device=x.device, dtype=torch.long)
    accept_sum = torch.zeros((), device=x.device, dtype=torch.float64)
    grad_evals: int | Tensor = 0

    bar = tqdm(
        total=total,
        unit="step",
        disable=not progress,
        desc=sampler.name,
        dynamic_ncols=True,
        leave=False,
    )
    start = time.perf_counter()
    num_draws, num_steps = num_samples, total
    if callback is None and sampler.scans:
        sampler, state, grad_evals = _scanned(
            sampler,
            state,
            target,
            generator,
            adaptation,
            num_warmup,
            num_samples,
            thin,
            samples,
            info_store if store_info else None,
            bar,
            progress,
        )
        total = 0  # every step has run: the loop below runs none
    for step in range(total):
        state, info = sampler.step(state, target, generator)
        grad_evals = grad_evals + sampler.num_grad_evals(info)
        if step < num_warmup:
            sampler = adaptation.update(sampler, state, info) if adaptation else sampler
            if step == num_warmup - 1 and adaptation:
                sampler = adaptation.final(sampler)
        elif (step - num_warmup + 1) % thin == 0:
            draw = (step - num_warmup + 1) // thin - 1
            if store:
                samples[draw] = state.position
            if store_info:
                _store_info(info_store, info, draw, num_samples)
        if not sampler.adjusted:
            bad = info.num_nonfinite.bool() & (first_bad_step < 0)
            first_bad_step = torch.where(bad, step, first_bad_step)
        if progress and hasattr(info, "accept_prob"):
            accept_sum += info.accept_prob.double().mean()
        stop = callback is not None and callback(step, state, info) is True
        if stop:
            num_steps = step + 1
            num_draws = max(0, num_steps - num_warmup) // thin
        if stop or (step + 1) % REFRESH_EVERY == 0 or step + 1 == total:
            if not sampler.adjusted:
                _raise_if_nonfinite(first_bad_step, sampler)
            bar.update((step + 1) - bar.n)
            if progress and hasattr(info, "accept_prob"):
                bar.set_postfix(accept=f"{accept_sum.item() / (step + 1):.3f}", refresh=False)
        if stop:
            break
    bar.close()
    if x.device.type == "cuda":
        torch.cuda.synchronize(x.device)
    if isinstance(grad_evals, Tensor):  # per-chain counts: their mean
        grad_evals = float(grad_evals.double().mean())
    grad_evals += getattr(adaptation, "num_grad_evals", 0)  # the step-size heuristic's probes
    return Chains(
        samples=samples[:num_draws] if store else None,
        info={key: value[:num_draws] for key, value in info_store.items()},
        sampler=sampler,
        num_warmup=num_warmup,
        thin=thin,
        wall_time=time.perf_counter() - start,
        num_grad_evals=grad_evals,
        num_steps=num_steps,
        state=state,
        generator_state=generator.get_state(),
    )


def _check_sampler(sampler: object) -> None:
    if not isinstance(sampler, Sampler):
        raise TypeError(
            f"sampler must be a genmcmc sampler (genmcmc.samplers.build(name, ...)); "
            f"got {type(sampler).__name__}"
        )


def _resume(
    run: Chains | Checkpoint, sampler: Sampler | None, seed: int | torch.Generator | None
) -> tuple[Sampler, NamedTuple, torch.Generator]:
    """The sampler, state and generator that continue ``run``."""
    if run.state is None:
        raise ValueError("these Chains hold no final state to continue from")
    frozen = run.sampler
    if sampler is None:
        sampler = frozen
    _check_sampler(sampler)
    if type(sampler) is not type(frozen):
        raise TypeError(
            f"cannot continue a {frozen.name!r} run with a {sampler.name!r} sampler: its "
            f"states are {type(run.state).__name__}; pass sampler=None or a "
            f"{type(frozen).__name__}"
        )
    device = run.state.position.device
    if seed is None:
        generator = torch.Generator(device=device)
        generator.set_state(run.generator_state)
    else:
        generator = make_generator(seed, device)
    return sampler, run.state, generator


def _scanned(
    sampler, state, target, generator, adaptation, num_warmup, num_samples, thin,
    samples, info_store, bar, progress,
):  # fmt: skip
    """The steps of :func:`sample` through ``sampler.scan`` (several per compiled call;
    ``hmc``'s ``compile=True``): the warm-up in runs of at most ``REFRESH_EVERY`` steps
    within the adaptation's segments (its updates stream inside the loop), then runs of
    ``REFRESH_EVERY`` draws (the draws of a run are held at once). Returns the sampler, the
    state and the gradient evaluations per chain."""
    segments = adaptation.segments() if adaptation is not None else [(0, num_warmup)]
    warmup = [run for first, end in segments for run in _runs(first, end, REFRESH_EVERY)]
    total = num_warmup + num_samples * thin
    draws = _runs(num_warmup, total, thin * max(1, REFRESH_EVERY // thin))
    grad_evals: int | Tensor = 0
    accept_sum = 0.0
    for first, end in warmup + draws:
        warming = first < num_warmup
        sampler, state, info, positions = sampler.scan(
            state, target, generator, end - first,
            adaptation if warming else None, store=samples is not None and not warming,
        )  # fmt: skip
        used = sampler.num_grad_evals(info)
        grad_evals = grad_evals + (
            used.sum(0) if isinstance(used, Tensor) else used * (end - first)
        )
        if end == num_warmup and adaptation is not None:
            sampler = adaptation.final(sampler)
        if not warming:
            kept = slice(thin - 1, None, thin)
            drawn = slice((first - num_warmup) // thin, (end - num_warmup) // thin)
            if samples is not None:
                samples[drawn] = positions[kept]
            if info_store is not None:
                _store_info(info_store, info, drawn, num_samples, kept)
        bar.update(end - first)
        if progress:  # the mean acceptance so far, as sample()'s loop shows it
            accept_sum += float(info.accept_prob.double().mean(1).sum())
            bar.set_postfix(accept=f"{accept_sum / end:.3f}", refresh=False)
    return sampler, state, grad_evals


def _runs(first: int, end: int, size: int) -> list[tuple[int, int]]:
    """``[first, end)`` cut into runs of ``size`` steps; the last may be shorter, but a last
    run of one step joins the one before (a compiled loop is specialised to length 1)."""
    cuts = [*range(first, end, size), end]
    if len(cuts) > 2 and cuts[-1] - cuts[-2] == 1:
        del cuts[-2]
    return list(zip(cuts[:-1], cuts[1:], strict=False))


def _store_info(
    store: dict[str, Tensor],
    info: NamedTuple,
    draw: int | slice,
    num_samples: int,
    steps: slice | None = None,
) -> None:
    """Keep the per-chain ``[C]`` fields of ``info`` as draw ``draw`` (state-shaped fields,
    such as ChEES's proposal for its adaptation, are not stored). With ``steps``, the fields
    are ``[K, C]`` (a scan's) and their ``steps`` go to the draws ``draw``."""
    for key, value in info._asdict().items():
        if value is None:  # a scan's state-shaped fields
            continue
        if steps is not None:
            value = value[steps]
        if value.ndim != (1 if steps is None else 2):
            continue
        if key not in store:
            shape = value.shape[steps is not None :]
            store[key] = torch.empty((num_samples, *shape), device=value.device, dtype=value.dtype)
        store[key][draw] = value


def _raise_if_nonfinite(first_bad_step: Tensor, sampler: Sampler) -> None:
    bad = first_bad_step >= 0
    if bool(bad.any()):
        chains = bad.nonzero().flatten()
        step = int(first_bad_step[chains].min())
        raise FloatingPointError(
            f"{sampler.name}: the state became non-finite at step {step} for chains "
            f"{chains.tolist()[:20]}{' ...' if len(chains) > 20 else ''}; "
            f"reduce step_size (now {getattr(sampler, 'step_size', None)})"
        )
