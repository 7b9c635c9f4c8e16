"""Kernel composition: a random mixture or a cycle of registry kernels (Tierney 1994,
https://doi.org/10.1214/aos/1176325750).

When every kernel leaves the target invariant, so does a state-independent random choice
among them (``order="random"``: each transition draws one kernel with probabilities
``weights``) and so does applying them in turn (``order="cycle"``: kernel ``t mod K`` at
transition ``t``). In a random mixture ONE kernel, drawn from the explicit generator, moves
every chain in a transition: a choice per chain would be just as valid, but every kernel
would then run on its share of the chains at every transition, costing all K kernels' work
per step instead of one. Dispatching the drawn kernel is one host sync per transition on
CUDA.

**State sharing.** The kernels' States differ (``mh``: position, log_prob; ``mala``,
``hmc``, ``nuts``: position, log_prob, score; ``ula``: position, score; ``chees``: also its
iteration). :class:`ComposeState` keeps the fields shared by name (position, log_prob,
score) as the last kernel left them and each kernel's other fields in that kernel's own
State. The next kernel's State is built from the shared fields, so nothing is evaluated twice;
only a field the last kernel does not keep is evaluated (the score after an ``mh`` step when
``mala`` runs next: one score evaluation, counted in ``num_grad_evals``; the log density
after a ``ula`` step: no gradient). ``init`` runs every kernel's ``init`` (each checks ``x0``
against its own parameters and sets its own fields): one evaluation per kernel, once per run.

**Warm-up.** Each kernel's own adaptation runs on the transitions where that kernel ran and
is frozen at the end of warm-up. The warm-up's kernel sequence is fixed when it starts (drawn
from the generator for ``"random"``, and then used by the warm-up steps), so each kernel's
adaptation is told the number of steps it really gets; a kernel that gets none keeps its
parameters.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import torch
from torch import Tensor

from genmcmc.samplers.annealed_langevin import AnnealedLangevin
from genmcmc.samplers.base import Adaptation, Sampler
from genmcmc.targets import base as evaluate
from genmcmc.validation import check_choice, check_number

__all__ = ["Compose", "ComposeState", "ComposeInfo", "ComposeWarmupInfo", "ComposeAdaptation"]

ORDERS = ("random", "cycle")
SHARED = ("position", "log_prob", "score")  # State fields every kernel reads alike


class ComposeState(NamedTuple):
    position: Tensor  # [C, *event]
    log_prob: Tensor | None  # [C] log p(position); None after a kernel that keeps none (ula)
    score: Tensor | None  # [C, *event] ∇log p(position); None after a kernel that keeps none (mh)
    kernel_states: tuple[NamedTuple, ...]  # each kernel's State with the shared fields None:
    # its own fields (ChEES's iteration)
    step: int  # transitions so far; a cycle runs kernel step mod K next


class ComposeInfo(NamedTuple):
    kernel: Tensor  # [C] int64, index of the kernel that ran (the same for every chain)
    accept_prob: Tensor  # [C] the kernel's accept_prob; 1 for an unadjusted kernel (ula)
    accepted: Tensor  # [C] bool, the kernel's accepted; for nuts and ula: the chain moved
    divergent: Tensor  # [C] bool, the kernel's divergent (hmc, nuts, chees); else False
    num_nonfinite: Tensor  # [C] int64, the kernel's num_nonfinite
    num_grad_evals: Tensor  # [C] int64, the kernel's score evaluations + one where its State
    # needed a score the previous kernel did not keep


class ComposeWarmupInfo(NamedTuple):
    """A warm-up step's Info: :class:`ComposeInfo`'s fields and the kernel's own Info, which
    its adaptation reads (``sample()`` stores Info only for draws, after warm-up)."""

    kernel: Tensor
    accept_prob: Tensor
    accepted: Tensor
    divergent: Tensor
    num_nonfinite: Tensor
    num_grad_evals: Tensor
    kernel_info: NamedTuple  # the Info of the kernel that ran


@dataclass(frozen=True)
class Compose(Sampler):
    """One kernel made of registry kernels that are each invariant for the target.

    Args:
        kernels: registry samplers (a list from Hydra is kept as a tuple); not
            ``annealed_langevin``, whose target changes along its schedule.
        weights: probabilities of the kernels in a random mixture, normalised
            (``None``: uniform); only with ``order="random"``.
        order: ``"random"`` (one kernel drawn per transition, the same for all chains) or
            ``"cycle"`` (the kernels in turn).

    ``requires`` is the union of the kernels' requirements; ``adjusted`` holds when every
    kernel is adjusted (otherwise ``sample()`` raises on a non-finite state).
    """

    kernels: Sequence[Sampler]
    weights: Sequence[float] | None = None
    order: str = "random"

    name: ClassVar[str] = "compose"
    # the kernel of the next warm-up step, drawn up front; warm-up copies set it (with_adapted)
    warmup_kernel: ClassVar[int | None] = None

    def __post_init__(self):
        kernels = self.kernels
        if isinstance(kernels, str | Sampler) or not isinstance(kernels, Sequence) or not kernels:
            raise ValueError(
                f"compose needs a non-empty sequence of registry samplers as kernels, e.g. "
                f"[MH(), MALA()]; got {kernels!r}"
            )
        for i, kernel in enumerate(kernels):
            if not isinstance(kernel, Sampler):
                raise TypeError(
                    f"kernels[{i}] must be a registry sampler (genmcmc.samplers.build(name, "
                    f"...)); got {type(kernel).__name__} {kernel!r}"
                )
            if isinstance(kernel, AnnealedLangevin):
                raise ValueError(
                    f"kernels[{i}] is annealed_langevin, whose target changes along its "
                    f"schedule (time-inhomogeneous), so it leaves no fixed target invariant; "
                    f"compose kernels invariant for the target (mh, mala, hmc, nuts, chees, "
                    f"compose; ula approximately)"
                )
        object.__setattr__(self, "kernels", tuple(kernels))
        check_choice("order", self.order, ORDERS)
        if self.weights is not None:
            if self.order == "cycle":
                raise ValueError(
                    f"weights are the probabilities of order='random'; order='cycle' runs the "
                    f"kernels in turn, so weights must be None; got weights={self.weights!r}"
                )
            object.__setattr__(self, "weights", normalised(self.weights, len(self.kernels)))

    @property
    def requires(self) -> frozenset[str]:
        return frozenset().union(*(kernel.requires for kernel in self.kernels))

    @property
    def adjusted(self) -> bool:
        return all(kernel.adjusted for kernel in self.kernels)

    def num_grad_evals(self, info: ComposeInfo) -> Tensor:
        return info.num_grad_evals

    def params(self) -> dict[str, Any]:
        """``order``, ``weights`` and each kernel's parameters as ``kernels.<i>.<name>`` (the
        Hydra override path: ``sampler.kernels.1.step_size``)."""
        out: dict[str, Any] = {"order": self.order, "weights": self.weights}
        for i, kernel in enumerate(self.kernels):
            out |= {f"kernels.{i}.{name}": value for name, value in kernel.params().items()}
        return out

    def init(self, x0: Tensor, target: object) -> ComposeState:
        states = [kernel.init(x0, target) for kernel in self.kernels]
        shared = {
            name: next((getattr(s, name) for s in states if name in s._fields), None)
            for name in SHARED
        }
        return ComposeState(**shared, kernel_states=tuple(map(private, states)), step=0)

    def step(
        self, state: ComposeState, target: object, generator: torch.Generator
    ) -> tuple[ComposeState, ComposeInfo | ComposeWarmupInfo]:
        k = self.next_kernel(state, generator)
        kernel = self.kernels[k]
        state, state_grad_evals = self.complete(state, state.kernel_states[k]._fields, target)
        before = self.kernel_state(state, k)
        after, kernel_info = kernel.step(before, target, generator)
        new_state = ComposeState(
            after.position,
            getattr(after, "log_prob", None),
            getattr(after, "score", None),
            state.kernel_states[:k] + (private(after),) + state.kernel_states[k + 1 :],
            state.step + 1,
        )
        info = compose_info(k, kernel, kernel_info, before, after, state_grad_evals)
        if self.warmup_kernel is None:
            return new_state, info
        return new_state, ComposeWarmupInfo(*info, kernel_info)

    def next_kernel(self, state: ComposeState, generator: torch.Generator) -> int:
        """The index of the kernel that moves the chains from ``state``."""
        if self.warmup_kernel is not None:
            return self.warmup_kernel
        if self.order == "cycle":
            return state.step % len(self.kernels)
        return self.draw_kernels(1, generator)[0]

    def draw_kernels(self, num: int, generator: torch.Generator) -> list[int]:
        """``num`` kernel indices drawn with probabilities ``weights`` (one uniform each)."""
        probs = self.weights or (1.0 / len(self.kernels),) * len(self.kernels)
        last = max(i for i, p in enumerate(probs) if p > 0)  # never past it, whatever rounding
        bounds = list(itertools.accumulate(probs[:last]))
        u = torch.rand(num, generator=generator, device=generator.device, dtype=torch.float64)
        return [bisect.bisect_right(bounds, value) for value in u.tolist()]

    def complete(
        self, state: ComposeState, fields: Iterable[str], target: object
    ) -> tuple[ComposeState, int]:
        """``state`` with the shared ``fields`` it lacks evaluated, and the score evaluations
        per chain that cost (0 or 1)."""
        fields = set(fields)
        need_log_prob = "log_prob" in fields and state.log_prob is None
        need_score = "score" in fields and state.score is None
        x = state.position
        if need_score and need_log_prob:
            log_prob, score = evaluate.log_prob_and_score(target, x)
            return state._replace(log_prob=log_prob, score=score), 1
        if need_score:
            return state._replace(score=evaluate.score(target, x)), 1
        if need_log_prob:
            return state._replace(log_prob=evaluate.log_prob(target, x)), 0
        return state, 0

    def kernel_state(self, state: ComposeState, k: int) -> NamedTuple:
        """Kernel ``k``'s State: its own fields with the shared ones of ``state`` (which must
        hold those it needs: :meth:`complete`)."""
        own = state.kernel_states[k]
        shared = {"position": state.position, "log_prob": state.log_prob, "score": state.score}
        return own._replace(**{name: shared[name] for name in SHARED if name in own._fields})

    def adaptation(self, num_warmup, state, target, generator):
        if num_warmup < 1:
            return None
        return ComposeAdaptation(self, num_warmup, state, target, generator)


def compose_info(
    k: int,
    kernel: Sampler,
    kernel_info: NamedTuple,
    before: NamedTuple,
    after: NamedTuple,
    state_grad_evals: int,
) -> ComposeInfo:
    """The :class:`ComposeInfo` of a step of kernel ``k`` from State ``before`` to
    ``after``, of which ``state_grad_evals`` were spent completing ``before``."""
    x, num_chains = after.position, after.position.shape[0]
    accept_prob = getattr(kernel_info, "accept_prob", None)
    if accept_prob is None:  # unadjusted: the move is always taken
        accept_prob = torch.ones(num_chains, device=x.device, dtype=x.dtype)
    accepted = getattr(kernel_info, "accepted", None)
    if accepted is None:  # nuts draws from its trajectory; ula always moves
        accepted = (x != before.position).reshape(num_chains, -1).any(1)
    divergent = getattr(kernel_info, "divergent", None)
    if divergent is None:
        divergent = torch.zeros(num_chains, device=x.device, dtype=torch.bool)
    grad_evals = torch.full((num_chains,), state_grad_evals, device=x.device, dtype=torch.long)
    return ComposeInfo(
        torch.full((num_chains,), k, device=x.device, dtype=torch.long),
        accept_prob,
        accepted,
        divergent,
        kernel_info.num_nonfinite.long(),
        grad_evals + kernel.num_grad_evals(kernel_info),
    )


def private(state: NamedTuple) -> NamedTuple:
    """``state`` with its shared fields set to ``None``: its type and its own fields."""
    return state._replace(**{name: None for name in SHARED if name in state._fields})


def normalised(weights: Any, num_kernels: int) -> tuple[float, ...]:
    """``weights`` as probabilities: one finite, non-negative number per kernel with a
    positive sum, divided by that sum."""
    if isinstance(weights, str) or not isinstance(weights, Sequence) or len(weights) != num_kernels:
        raise ValueError(
            f"weights must be a sequence of {num_kernels} numbers, one per kernel; got {weights!r}"
        )
    values = [check_number(f"weights[{i}]", w, 0.0) for i, w in enumerate(weights)]
    total = math.fsum(values)
    if total <= 0:
        raise ValueError(f"weights must have a positive sum; got {values}")
    return tuple(w / total for w in values)


class ComposeAdaptation:
    """Every kernel's own warm-up, fed only on the transitions where that kernel ran.

    The warm-up's kernel sequence ``schedule`` is fixed here (``"random"``: drawn from the
    generator; ``"cycle"``: in turn from the state's position in the cycle) and the warm-up
    steps follow it, so kernel k's adaptation is built for exactly ``schedule.count(k)``
    steps (none: no adaptation). ``num_grad_evals`` (per chain) adds the kernels' step-size
    heuristic probes and a score evaluated for their initial States.
    """

    def __init__(
        self,
        sampler: Compose,
        num_warmup: int,
        state: ComposeState,
        target: object,
        generator: torch.Generator,
    ):
        num_kernels = len(sampler.kernels)
        if sampler.order == "cycle":
            self.schedule = [(state.step + i) % num_kernels for i in range(num_warmup)]
        else:
            self.schedule = sampler.draw_kernels(num_warmup, generator)
        counts = [self.schedule.count(k) for k in range(num_kernels)]
        needed = {f for k, own in enumerate(state.kernel_states) if counts[k] for f in own._fields}
        state, self.state_grad_evals = sampler.complete(state, needed, target)
        self.adaptations: list[Adaptation | None] = [
            kernel.adaptation(count, sampler.kernel_state(state, k), target, generator)
            if count
            else None
            for k, (kernel, count) in enumerate(zip(sampler.kernels, counts, strict=True))
        ]
        self.iteration = 0

    @property
    def num_grad_evals(self) -> float:
        probes = sum(getattr(a, "num_grad_evals", 0) for a in self.adaptations if a is not None)
        return self.state_grad_evals + probes

    def start(self, sampler: Compose) -> Compose:
        kernels = tuple(
            kernel if a is None else a.start(kernel)
            for kernel, a in zip(sampler.kernels, self.adaptations, strict=True)
        )
        return sampler.with_adapted(kernels=kernels, warmup_kernel=self.schedule[0])

    def update(self, sampler: Compose, state: ComposeState, info: ComposeWarmupInfo) -> Compose:
        k = self.schedule[self.iteration]
        self.iteration += 1
        kernels, adaptation = sampler.kernels, self.adaptations[k]
        if adaptation is not None:
            kernel = adaptation.update(kernels[k], sampler.kernel_state(state, k), info.kernel_info)
            kernels = kernels[:k] + (kernel,) + kernels[k + 1 :]
        following = self.schedule[self.iteration] if self.iteration < len(self.schedule) else None
        return sampler.with_adapted(kernels=kernels, warmup_kernel=following)

    def final(self, sampler: Compose) -> Compose:
        kernels = tuple(
            kernel if a is None else a.final(kernel)
            for kernel, a in zip(sampler.kernels, self.adaptations, strict=True)
        )
        return sampler.with_adapted(kernels=kernels, warmup_kernel=None)
