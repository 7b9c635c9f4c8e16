"""Proposals for the Metropolis–Hastings sampler.

A proposal maps the current states ``x [C, *event]`` to a :class:`Proposed` draw: the new
states, the Hastings correction ``log q(x | x') − log q(x' | x)`` per chain (0 for symmetric
kernels) and the index of the component that produced it (0 unless it is a mixture).

With ``wrap=True`` a proposal lives on the unit torus ``[0, 1)^d`` (primary sample space):
moves wrap around, which keeps translation-invariant kernels symmetric.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor

from genmcmc.samplers.base import check_state, per_chain, randn_like
from genmcmc.validation import check_positive, check_probability

__all__ = [
    "Proposed",
    "Proposal",
    "GaussianRandomWalk",
    "ExponentialPerturbation",
    "Independence",
    "Mixture",
    "wrap_unit",
    "on_unit_torus",
]


class Proposed(NamedTuple):
    position: Tensor  # [C, *event] proposed states
    log_correction: Tensor  # [C] log q(x | x') − log q(x' | x)
    component: Tensor  # [C] int64, mixture component used (0 for a single proposal)


class Proposal:
    """Base class: subclasses implement ``propose(x, generator) -> Proposed``."""

    symmetric: bool = True

    def propose(self, x: Tensor, generator: torch.Generator) -> Proposed:
        raise NotImplementedError

    @staticmethod
    def _symmetric(position: Tensor) -> Proposed:
        zeros = torch.zeros(position.shape[0], device=position.device, dtype=position.dtype)
        return Proposed(position, zeros, zeros.long())


def wrap_unit(x: Tensor) -> Tensor:
    """Map onto ``[0, 1)``; guards the float case where ``remainder`` returns exactly 1."""
    x = torch.remainder(x, 1.0)
    return torch.where(x >= 1.0, x - 1.0, x)


def on_unit_torus(x0: Tensor, target: object, sampler: str) -> Tensor:
    """``x0 [C, *event]`` checked to lie in ``[0, 1]`` and wrapped onto ``[0, 1)`` (1 is the
    point 0), for a sampler with ``wrap=True``; ``ValueError`` naming the chains outside."""
    check_state(x0, target)
    flat = x0.detach().reshape(x0.shape[0], -1)
    outside = (flat < 0) | (flat > 1)
    bad = outside.any(dim=1)
    if bool(bad.any()):
        chains = bad.nonzero().flatten().tolist()
        values = [flat[c][outside[c]][0].item() for c in chains[:5]]
        raise ValueError(
            f"{sampler} with wrap=True samples the unit torus [0, 1)^event, so x0 must lie in "
            f"[0, 1]; chains {chains[:20]}{' ...' if len(chains) > 20 else ''} are outside "
            f"(values {values})"
        )
    return wrap_unit(x0)


class GaussianRandomWalk(Proposal):
    """``x' = x + scale · ξ``, ξ ~ N(0, I); ``scale`` a float or ``[C]`` tensor. Symmetric."""

    def __init__(self, scale: float | Tensor = 1.0, wrap: bool = False):
        check_positive("scale", scale)
        self.scale, self.wrap = scale, wrap

    def propose(self, x: Tensor, generator: torch.Generator) -> Proposed:
        y = x + per_chain(self.scale, x) * randn_like(x, generator)
        return self._symmetric(wrap_unit(y) if self.wrap else y)

    @classmethod
    def unchecked(cls, scale: float | Tensor, wrap: bool = False) -> GaussianRandomWalk:
        """Build without validating ``scale`` (no device sync in a sampler's step)."""
        walk = cls.__new__(cls)
        walk.scale, walk.wrap = scale, wrap
        return walk

    def __repr__(self) -> str:
        return f"GaussianRandomWalk(scale={self.scale}, wrap={self.wrap})"


class ExponentialPerturbation(Proposal):
    """Kelemen et al. 2002's small step on the unit torus: every coordinate moves by
    ``±s2 · exp(−log(s2 / s1) · u)``, u ~ U(0, 1), so offsets span ``[s1, s2]`` log-uniformly.
    Symmetric. https://doi.org/10.1111/1467-8659.00703 (Sec. 4.2)."""

    def __init__(self, s1: float = 1.0 / 1024.0, s2: float = 1.0 / 64.0):
        check_positive("s1", s1)
        check_positive("s2", s2)
        if s1 >= s2:
            raise ValueError(f"ExponentialPerturbation needs s1 < s2; got s1={s1}, s2={s2}")
        self.s1, self.s2 = s1, s2

    def propose(self, x: Tensor, generator: torch.Generator) -> Proposed:
        # One uniform per coordinate: its first half picks the sign, and 2u mod 1 (uniform
        # and independent of the sign) the log-uniform magnitude.
        u = 2 * torch.rand(x.shape, generator=generator, device=x.device, dtype=x.dtype)
        negative = u < 1
        offset = self.s2 * torch.exp(-math.log(self.s2 / self.s1) * (u - (~negative).to(u)))
        return self._symmetric(wrap_unit(torch.where(negative, x - offset, x + offset)))

    def __repr__(self) -> str:
        return f"ExponentialPerturbation(s1={self.s1}, s2={self.s2})"


class Independence(Proposal):
    """``x' ~ q`` independently of ``x``; ``distribution`` has ``sample(num, generator)`` and
    ``log_prob(x)`` (any :mod:`genmcmc.targets` analytic target, e.g. ``Uniform``)."""

    symmetric = False

    def __init__(self, distribution: object):
        for method in ("sample", "log_prob"):
            if not callable(getattr(distribution, method, None)):
                raise TypeError(
                    f"Independence needs a distribution with sample(num, generator) and "
                    f"log_prob(x); {type(distribution).__name__} has no {method}"
                )
        self.distribution = distribution
        self._moved: dict[tuple[torch.device, torch.dtype], object] = {}

    def _on(self, x: Tensor) -> object:
        """The distribution on the chains' device and dtype (moved once, when it has ``to``)."""
        key = (x.device, x.dtype)
        if key not in self._moved:
            to = getattr(self.distribution, "to", None)
            self._moved[key] = (
                to(device=x.device, dtype=x.dtype) if callable(to) else self.distribution
            )
        return self._moved[key]

    def propose(self, x: Tensor, generator: torch.Generator) -> Proposed:
        distribution = self._on(x)
        y = distribution.sample(x.shape[0], generator=generator).to(x.device, x.dtype)
        if y.shape != x.shape:
            raise ValueError(
                f"the independence proposal drew shape {tuple(y.shape)}; the chains have "
                f"{tuple(x.shape)}"
            )
        log_correction = distribution.log_prob(x) - distribution.log_prob(y)
        log_correction = torch.where(torch.isnan(log_correction), -torch.inf, log_correction)
        return Proposed(y, log_correction, torch.zeros_like(log_correction, dtype=torch.long))

    def __repr__(self) -> str:
        return f"Independence({self.distribution!r})"


class Mixture(Proposal):
    """Each chain picks component ``k`` with probability ``probs[k]``, independently of its
    state, and uses that component's kernel and Hastings correction. Each component leaves the
    target invariant, so the state-independent mixture does too (Tierney 1994). For PSSMLT:
    ``Mixture([Independence(Uniform(...)), ExponentialPerturbation()], [0.3, 0.7])``.

    Each component proposes only for the chains that picked it (splitting the chains is one
    host sync per step on CUDA); per-chain tensors in a component (a ``[C]`` scale) are not
    supported, as the component sees a subset of the chains."""

    def __init__(self, proposals: Sequence[Proposal], probs: Sequence[float]):
        if len(proposals) == 0 or len(proposals) != len(probs):
            raise ValueError(
                f"Mixture needs one probability per proposal; got {len(proposals)} proposals "
                f"and {len(probs)} probabilities"
            )
        for p in probs:
            check_probability("mixture probability", p)
        if abs(sum(probs) - 1.0) > 1e-6:
            raise ValueError(f"mixture probabilities must sum to 1; got {list(probs)}")
        for p in proposals:
            scale = getattr(p, "scale", None)
            if isinstance(scale, Tensor) and scale.ndim > 0:
                raise ValueError(
                    f"a Mixture component sees only the chains that picked it, so it cannot "
                    f"have per-chain parameters; {p!r} has a scale of shape "
                    f"{tuple(scale.shape)}"
                )
        self.proposals, self.probs = list(proposals), [float(p) for p in probs]
        self.symmetric = all(p.symmetric for p in self.proposals)
        self._cumulative = torch.tensor(self.probs, dtype=torch.float64).cumsum(0)[:-1]

    def propose(self, x: Tensor, generator: torch.Generator) -> Proposed:
        u = torch.rand(x.shape[0], generator=generator, device=x.device, dtype=torch.float64)
        component = torch.searchsorted(self._cumulative.to(x.device), u, right=True)
        position = torch.empty_like(x)
        log_correction = torch.zeros(x.shape[0], device=x.device, dtype=x.dtype)
        for k, proposal in enumerate(self.proposals):
            chains = (component == k).nonzero().squeeze(1)
            if chains.numel() == 0:
                continue
            draw = proposal.propose(x[chains], generator)
            position[chains] = draw.position
            log_correction[chains] = draw.log_correction.to(x.dtype)
        return Proposed(position, log_correction, component)

    def __repr__(self) -> str:
        return f"Mixture({self.proposals!r}, probs={self.probs})"
