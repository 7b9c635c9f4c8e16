"""THE sampler registry: MCMC kernels on batched torch chains and the ``sample()`` driver.

>>> from genmcmc.samplers import SAMPLERS, build, sample
>>> sampler = build("hmc", step_size=0.1, num_steps=10)
>>> chains = sample(target, sampler, x0, num_samples=1000, num_warmup=500, seed=0)

A new sampler is one module here, one ``configs/sampler/<name>.yaml`` and one line in
``SAMPLERS``.
"""

from __future__ import annotations

import dataclasses

from genmcmc.samplers.annealed_langevin import AnnealedLangevin
from genmcmc.samplers.base import Sampler
from genmcmc.samplers.chains import Chains, Checkpoint, Summary
from genmcmc.samplers.chees import ChEES
from genmcmc.samplers.compose import Compose
from genmcmc.samplers.driver import sample
from genmcmc.samplers.hmc import HMC
from genmcmc.samplers.initial import uniform_initial_state
from genmcmc.samplers.mala import MALA
from genmcmc.samplers.mh import MH
from genmcmc.samplers.nuts import NUTS
from genmcmc.samplers.proposals import (
    ExponentialPerturbation,
    GaussianRandomWalk,
    Independence,
    Mixture,
    Proposal,
)
from genmcmc.samplers.ula import ULA

SAMPLERS: dict[str, type[Sampler]] = {
    "mh": MH,
    "ula": ULA,
    "mala": MALA,
    "annealed_langevin": AnnealedLangevin,
    "hmc": HMC,
    "nuts": NUTS,
    "chees": ChEES,
    "compose": Compose,
}


def build(name: str, **params) -> Sampler:
    """The registry sampler ``name`` with ``params``; unknown names or parameters raise
    ``ValueError`` listing what is valid."""
    if name not in SAMPLERS:
        raise ValueError(f"unknown sampler {name!r}; registered samplers: {sorted(SAMPLERS)}")
    cls = SAMPLERS[name]
    valid = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise ValueError(f"sampler {name!r} has no parameter {unknown}; its parameters: {valid}")
    return cls(**params)


__all__ = [
    "SAMPLERS",
    "build",
    "sample",
    "Chains",
    "Checkpoint",
    "Summary",
    "Sampler",
    "MH",
    "ULA",
    "MALA",
    "AnnealedLangevin",
    "HMC",
    "NUTS",
    "ChEES",
    "Compose",
    "Proposal",
    "GaussianRandomWalk",
    "ExponentialPerturbation",
    "Independence",
    "Mixture",
    "uniform_initial_state",
]
