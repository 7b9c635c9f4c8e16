"""Primary sample space Metropolis light transport (PSSMLT) on the sampler registry.

Kelemen et al. 2002, "A simple and robust mutation strategy for the Metropolis light
transport algorithm", https://doi.org/10.1111/1467-8659.00703. A path tracer is a map
Ψ(u) = (image position, RGB contribution f) of primary samples ``u ∈ [0,1)^n``; PSSMLT runs
the registry's ``mh`` sampler (or a gradient-based kernel) on u with the target density
``I(u) = luminance(f(u))`` (up to its normalisation ``b = ∫ I(u) du``) and estimates pixel
``j`` from the chains' draws:

    P_j = W·H · b · E_{u ~ I/b}[ f(u) 1{u in pixel j} / I(u) ]
        ≈ b / (M / (W·H)) · Σ_steps [ (1 − a) f(x)/I(x) 1_j(x) + a f(y)/I(y) 1_j(y) ]

with ``M`` mutations in all (so ``M / (W·H)`` per pixel), ``x`` the current and ``y`` the
proposed state and ``a`` the acceptance probability (expected-value splatting: both are
splatted, weighted by the probability of each being the next state; Veach 1997, §11.5.2).

The pieces, each usable alone:

- :class:`PrimarySampleTarget`: the target, ``log_prob(u) = log I(u)`` (``−inf`` for paths
  that carry no light); it remembers its last evaluation so the splatter reads the proposal's
  colour without tracing it twice. The splats are *not* accumulated in ``log_prob``.
- :func:`pssmlt_proposal`: the ``mh`` mixture — independent uniform large steps with
  probability 0.3 and small steps (Kelemen's exponential perturbation, s1 = 1/1024,
  s2 = 1/64, or a wrapped Gaussian, σ = 0.01) on the unit torus.
- :func:`gradient_mutations`: Kelemen's large steps mixed (a registry ``compose``) with the
  registry's ``mala`` or ``hmc`` on the unit torus, driven by the target's score
  ∇ᵤ log I (autograd through Ψ).
- :func:`bootstrap`: ``b`` from independent uniform paths and chain starts drawn in
  proportion to luminance (so chains start in the stationary law up to ``O(1/N)``).
- :class:`ExpectedValueSplatter`: the ``sample()`` callback that accumulates the image and
  the acceptance statistics, and stops at a wall-clock budget.
- :func:`render_pssmlt`: all of the above as one call, returning a :class:`PSSMLTResult`.

The bootstrap's paths and the large steps are independent uniform samples. By default they
are also splatted as ordinary Monte Carlo samples and combined with the chains' by the
balance heuristic (a generalisation of Kelemen et al.'s weights,
:class:`ExpectedValueSplatter`), so the bootstrap is not wasted and dim regions, which the
chains rarely visit, converge like path tracing.

Many chains make each step one large batch of Ψ (the point of a vectorised PSSMLT), but the
starts are a resample of the bootstrap, and a rare very bright bootstrap path (a caustic) is
copied into about ``C · I/ΣI`` chains that splat into the same few pixels for the whole run:
the bootstrap must be much larger than the number of chains (default
``BOOTSTRAP_PER_CHAIN = 128`` paths per chain; docs/render.md).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor

from genmcmc.samplers import HMC, MALA, MH, Chains, Compose, Sampler, build, sample
from genmcmc.samplers.driver import make_generator
from genmcmc.samplers.proposals import (
    ExponentialPerturbation,
    GaussianRandomWalk,
    Independence,
    Mixture,
    Proposal,
)
from genmcmc.targets import Uniform
from genmcmc.validation import (
    check_choice,
    check_count,
    check_float_dtype,
    check_number,
    check_probability,
)

from .image import luminance, pixel_index
from .integrators import PathTracer
from .scene import Scene

__all__ = [
    "BOOTSTRAP_PER_CHAIN",
    "SMALL_STEPS",
    "PrimarySampleTarget",
    "Evaluation",
    "pssmlt_proposal",
    "MUTATIONS",
    "gradient_mutations",
    "pssmlt_sampler",
    "large_steps",
    "large_step_component",
    "Bootstrap",
    "bootstrap",
    "ExpectedValueSplatter",
    "PSSMLTResult",
    "render_pssmlt",
]

BOOTSTRAP_PER_CHAIN = 128
"""Default bootstrap paths per chain (docs/render.md: duplicated starts)."""

STEP_OVERHEAD = 1.3
"""An ``mh`` step's time over one Ψ of the chains (proposal, acceptance, splats): only used
to plan the sample counts of a time-limited run, which set the combination's weights."""

SMALL_STEPS = ("kelemen", "gaussian")
"""Small-step kernels: Kelemen's exponential perturbation, or a wrapped Gaussian."""

MUTATIONS = ("kelemen", "mala", "hmc")
"""``render_pssmlt``'s mutations: Kelemen's ``mh`` mixture, or :func:`gradient_mutations`."""

INITIAL_STEP_SIZE = {"mala": 1e-4, "hmc": 1e-3}
"""Where the warm-up's step-size heuristic starts: near what it adapts to on the built-in
scenes (``mala`` 6e-5, ``hmc`` 1e-3 on ``caustic``, ``pt_mis``), so that it needs few probes
(each a gradient of all chains) instead of halving down from the registry's default."""

GRADIENT_WARMUP = 16
"""Default warm-up steps (not splatted) that adapt a gradient kernel's step size: the
acceptance is pooled over the chains, so dual averaging settles in a few steps (16 and 64
steps gave step sizes within 12% of each other on ``caustic``, 4096 chains)."""


class Evaluation(NamedTuple):
    u: Tensor  # [C, n] primary samples
    pos: Tensor  # [C, 2] image positions
    rgb: Tensor  # [C, 3] contributions f(u)
    luminance: Tensor  # [C] I(u)
    version: int  # u._version when traced (an in-place write to u invalidates the memo)
    score: Tensor | None = None  # [C, n] ∇ᵤ log I(u) (0 where I = 0), if it was asked for


class PrimarySampleTarget:
    """The PSSMLT target on ``u [C, n]``: ``log_prob(u) = log luminance(Ψ(u))`` ``[C]``,
    ``−inf`` where the path carries no light. ``event_shape = (tracer.dim,)``.

    ``score(u) = ∇ᵤ log I(u)`` is autograd through Ψ along each path's own branch (the hit
    spheres, the glass choices, the roulette outcomes): Ψ is piecewise smooth, and this is
    the gradient of the piece ``u`` lies in. Where ``I(u) = 0`` or the gradient is not
    finite (a measure-zero set: the tent filter's or a cosine sample's square root at 0) the
    score is 0. Any deterministic drift keeps a Metropolis-adjusted proposal (``mala``,
    ``hmc``) exact, so the discontinuities only cost acceptance, never bias.

    ``evaluate(u)`` returns the full :class:`Evaluation`; when ``u`` is (a view of the same
    unmodified storage as) the tensor evaluated last — a sampler's proposal — the memo is
    returned instead of tracing again.
    """

    def __init__(self, tracer: PathTracer):
        if not isinstance(tracer, PathTracer):
            raise TypeError(
                f"tracer must be a genmcmc.render.PathTracer, got {type(tracer).__name__}"
            )
        self.tracer = tracer
        self.event_shape = torch.Size([tracer.dim])
        self.last: Evaluation | None = None

    def __repr__(self) -> str:
        return f"PrimarySampleTarget({self.tracer!r})"

    def evaluate(self, u: Tensor, score: bool = False) -> Evaluation:
        """Ψ(u), its luminance and (``score=True``) ∇ᵤ log I; memoised (see the class)."""
        last = self.last
        if last is not None and _same_tensor(u, last) and (last.score is not None or not score):
            return last
        if not score:
            pos, rgb = self.tracer(u)
            lum, grad = luminance(rgb), None
        else:
            self.tracer.check(u)
            with torch.enable_grad():
                leaf = u.detach().requires_grad_(True)
                pos, rgb = self.tracer.trace(leaf)
                lum = luminance(rgb)
                lit = lum > 0
                log_lum = torch.where(lit, torch.where(lit, lum, 1.0).log(), 0.0)
                (grad,) = torch.autograd.grad(log_lum.sum(), leaf)
            ok = lit.unsqueeze(-1) & torch.isfinite(grad)
            grad = torch.where(ok, grad, 0.0)
            pos, rgb, lum = pos.detach(), rgb.detach(), lum.detach()
        self.last = Evaluation(u, pos, rgb, lum, u._version, grad)
        return self.last

    def log_prob(self, u: Tensor) -> Tensor:
        return self.evaluate(u).luminance.log()

    def log_prob_and_score(self, u: Tensor) -> tuple[Tensor, Tensor]:
        e = self.evaluate(u, score=True)
        return e.luminance.log(), e.score

    def score(self, u: Tensor) -> Tensor:
        return self.evaluate(u, score=True).score


def _same_tensor(u: Tensor, memo: Evaluation) -> bool:
    """``u`` views the memo's storage identically, and nothing wrote to it since."""
    m = memo.u
    return (
        u.data_ptr() == m.data_ptr()
        and u.shape == m.shape
        and u.stride() == m.stride()
        and u.dtype == m.dtype
        and u.device == m.device
        and u._version == memo.version
    )


def pssmlt_proposal(
    dim: int,
    large_step_prob: float = 0.3,
    small_step: str = "kelemen",
    s1: float = 1.0 / 1024.0,
    s2: float = 1.0 / 64.0,
    sigma: float = 0.01,
) -> Mixture:
    """Kelemen's mixture on ``[0,1)^dim``: component 0 is the large step (an independent
    uniform draw, probability ``large_step_prob``), component 1 the small step
    (``"kelemen"``: :class:`ExponentialPerturbation` ``(s1, s2)``; ``"gaussian"``: a
    Gaussian random walk of standard deviation ``sigma`` wrapped on the torus, as pbrt-v4's
    ``MLTSampler``). Both components are symmetric on the torus."""
    check_choice("small_step", small_step, list(SMALL_STEPS))
    check_count("dim", dim)
    small: Proposal = (
        ExponentialPerturbation(s1, s2)
        if small_step == "kelemen"
        else GaussianRandomWalk(sigma, wrap=True)
    )
    large = Independence(Uniform(0.0, 1.0, event_shape=dim))
    return Mixture([large, small], [large_step_prob, 1.0 - large_step_prob])


def gradient_mutations(
    dim: int,
    kernel: str = "mala",
    large_step_prob: float = 0.3,
    **kernel_options,
) -> Compose:
    """Gradient-based PSSMLT mutations: a random mixture (:class:`~genmcmc.samplers.Compose`)
    of Kelemen's large step (``mh`` with an independent uniform ``u``, probability
    ``large_step_prob``) and the registry's ``mala`` or ``hmc`` on the unit torus
    (``wrap=True``; ``hmc``: 4 leapfrog steps), whose step size the warm-up adapts from
    ``INITIAL_STEP_SIZE``.
    ``kernel_options`` go to that kernel (``step_size``, ``target_accept``, ...).

    The drift ``∇ᵤ log I`` (:meth:`PrimarySampleTarget.score`) steers the small steps along
    the path's piece of Ψ — the Langevin/Hamiltonian MLT of Luan et al. 2020
    (https://doi.org/10.1145/3386569.3392382) and Li et al. 2015
    (https://doi.org/10.1145/2816795.2818084), without their Hessian preconditioning; the
    large steps jump between pieces and disconnected lit regions.
    """
    check_count("dim", dim)
    kernel = check_choice("kernel", kernel, ["mala", "hmc"])
    check_probability("large_step_prob", large_step_prob)
    options = {"wrap": True, "adapt_mass_matrix": False, **kernel_options}
    options.setdefault("step_size", INITIAL_STEP_SIZE[kernel])
    if kernel == "hmc":
        options.setdefault("num_steps", 4)
    small = build(kernel, **options)
    if large_step_prob == 0:
        return Compose([small])
    large = MH(proposal=Independence(Uniform(0.0, 1.0, event_shape=dim)))
    return Compose([large, small], weights=[large_step_prob, 1.0 - large_step_prob])


def pssmlt_sampler(
    dim: int, sampler: Sampler | None = None, mutation: str = "kelemen", **proposal_options
) -> Sampler:
    """The registry sampler PSSMLT runs on ``[0,1)^dim``.

    ``sampler=None`` builds it from ``mutation``: ``"kelemen"`` is ``mh`` with
    :func:`pssmlt_proposal` ``(dim, **proposal_options)``; ``"mala"`` and ``"hmc"`` are
    :func:`gradient_mutations` (of ``proposal_options`` only ``large_step_prob`` applies).
    A given ``sampler`` may be ``mh`` (without a proposal it gets Kelemen's mixture: MH's
    default Gaussian random walk would leave the unit cube), ``mala`` or ``hmc`` with
    ``wrap=True``, or a :class:`~genmcmc.samplers.Compose` of those.
    """
    mutation = check_choice("mutation", mutation, list(MUTATIONS))
    if sampler is not None and mutation != "kelemen":
        raise ValueError(
            f"give a sampler or a mutation, not both (sampler {type(sampler).__name__}, "
            f"mutation={mutation!r})"
        )
    if sampler is None:
        if mutation != "kelemen":
            large_step_prob = proposal_options.get("large_step_prob", 0.3)
            return gradient_mutations(dim, mutation, large_step_prob)
        sampler = MH()
    if isinstance(sampler, Compose):
        kernels = [pssmlt_sampler(dim, k, **proposal_options) for k in sampler.kernels]
        return dataclasses.replace(sampler, kernels=kernels)
    if isinstance(sampler, MALA | HMC):
        if not sampler.wrap:
            raise ValueError(
                f"{sampler.name} on primary sample space needs wrap=True (its moves would "
                f"leave the unit cube [0, 1)^{dim}); got wrap=False"
            )
        return sampler
    if not isinstance(sampler, MH):
        raise TypeError(
            f"PSSMLT runs the registry's mh, mala or hmc (wrap=True) or a compose of them; "
            f"got {type(sampler).__name__}"
        )
    if sampler.proposal is not None:
        return sampler
    return dataclasses.replace(sampler, proposal=pssmlt_proposal(dim, **proposal_options))


def large_steps(sampler: Sampler) -> tuple[Callable[[NamedTuple], Tensor] | None, float]:
    """Which of a step's proposals are large steps (independent uniform ``u``), as a
    function of the step's Info ``-> [C]`` bool, and their probability per step; ``(None,
    0.0)`` when there are none. ``mh``: its proposal's large-step component
    (:func:`large_step_component`); ``compose``: the ``mh`` kernels whose whole proposal is
    the large step (a mixture inside a compose is not told apart)."""
    if isinstance(sampler, MH):
        component = large_step_component(sampler.kernel)
        if component is None:
            return None, 0.0
        prob = sampler.proposal.probs[component] if isinstance(sampler.proposal, Mixture) else 1.0
        return (lambda info: info.proposal_component == component), float(prob)
    if isinstance(sampler, Compose):
        which = [
            i
            for i, k in enumerate(sampler.kernels)
            if isinstance(k, MH)
            and not isinstance(k.kernel, Mixture)
            and large_step_component(k.kernel) == 0
        ]
        if not which:
            return None, 0.0
        weights = sampler.weights or [1.0 / len(sampler.kernels)] * len(sampler.kernels)
        index = torch.tensor(which)
        prob = sum(weights[i] for i in which)
        return (lambda info: torch.isin(info.kernel, index.to(info.kernel.device))), float(prob)
    return None, 0.0


def _has_gradient_kernel(sampler: Sampler) -> bool:
    if isinstance(sampler, Compose):
        return any(map(_has_gradient_kernel, sampler.kernels))
    return isinstance(sampler, MALA | HMC)


def large_step_component(proposal: Proposal) -> int | None:
    """The mixture component of ``proposal`` that draws ``u`` uniformly on the unit cube
    independently of the state (0 for such a proposal alone); ``None`` if there is none.
    Only those proposals' luminances are unbiased samples of ``b``."""

    def is_large(p: Proposal) -> bool:
        d = getattr(p, "distribution", None)
        return (
            isinstance(p, Independence)
            and isinstance(d, Uniform)
            and bool((d.low == 0).all() and (d.high == 1).all())
        )

    if isinstance(proposal, Mixture):
        return next((k for k, p in enumerate(proposal.proposals) if is_large(p)), None)
    return 0 if is_large(proposal) else None


class Bootstrap(NamedTuple):
    normalization: Tensor  # [] b̂ = mean luminance of the bootstrap paths
    stderr: Tensor  # [] its Monte Carlo standard error
    starts: Tensor  # [C, n] chain starts, drawn ∝ luminance from the bootstrap paths
    luminance_sum: Tensor  # [] Σ I(u_i) (to pool with the large steps)
    num_paths: int  # N, the paths traced (fewer than asked when the time limit struck)


def bootstrap(
    target: PrimarySampleTarget,
    num_paths: int,
    num_chains: int,
    generator: torch.Generator,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float64,
    batch_paths: int = 1 << 16,
    time_limit_s: float | None = None,
    on_batch: Callable[[int, Evaluation], None] | None = None,
) -> Bootstrap:
    """Trace ``num_paths`` uniform primary samples in batches: ``b̂ = mean I(u_i)`` and
    ``num_chains`` starts drawn with probabilities ``I(u_i) / Σ I`` (with replacement),
    streaming — each start switches to a path of the new batch with probability
    ``batch's Σ I / running Σ I`` — so only ``[C, n]`` starts are kept.

    ``time_limit_s`` stops after the first batch that ends past it; ``on_batch(index,
    evaluation)`` sees every batch (PSSMLT splats them as uniform samples). Raises
    ``ValueError`` when no bootstrap path carries light."""
    check_count("num_bootstrap", num_paths)
    check_count("num_chains", num_chains)
    tracer = target.tracer
    start_time = time.perf_counter()
    starts = torch.zeros(num_chains, tracer.dim, device=device, dtype=dtype)
    total = torch.zeros((), device=device, dtype=torch.float64)
    total_sq = torch.zeros_like(total)
    done = 0
    for index, first in enumerate(range(0, num_paths, batch_paths)):
        m = min(batch_paths, num_paths - first)
        u = torch.rand(m, tracer.dim, generator=generator, device=device, dtype=dtype)
        evaluation = target.evaluate(u)
        lum = evaluation.luminance.double()
        batch_sum = lum.sum()
        total += batch_sum
        total_sq += lum.square().sum()
        switch = torch.rand(num_chains, generator=generator, device=device, dtype=torch.float64)
        switch = switch * total < batch_sum  # P = batch Σ I / running Σ I (0/0: no switch)
        cdf = lum.cumsum(0)
        pick = torch.rand(num_chains, generator=generator, device=device, dtype=torch.float64)
        chosen = torch.searchsorted(cdf, pick * cdf[-1], right=True).clamp(max=m - 1)
        starts = torch.where(switch.unsqueeze(-1), u[chosen], starts)
        if on_batch is not None:
            on_batch(index, evaluation)
        done += m
        if time_limit_s is not None and time.perf_counter() - start_time >= time_limit_s:
            break
    if not total > 0:
        raise ValueError(
            f"none of the {done} bootstrap paths carries light in {tracer!r}; raise "
            f"num_bootstrap or check the scene's lights"
        )
    mean = total / done
    var = (total_sq / done - mean.square()).clamp(min=0) * done / max(done - 1, 1)
    return Bootstrap(mean, (var / done).sqrt(), starts, total, done)


class ExpectedValueSplatter:
    """The ``sample()`` callback of PSSMLT: after every step, splats the current state
    ``x`` and the proposal ``y`` into an image, keeps the chains' colours in step with their
    states, and tallies acceptance, large steps and their luminance (all on the device).
    Returns ``True`` (stop) once ``time_limit_s`` seconds have passed since :meth:`start`.
    ``y`` is the target's memo (:attr:`PrimarySampleTarget.last`): the sampler's last
    evaluation in a step must be its proposal, as it is for ``mh``, ``mala``, ``hmc`` (the
    trajectory's end) and a ``compose`` of them (which completes a missing score first).

    Two strategies estimate the image, combined by fixed weights that sum to one (so the sum
    is consistent whatever ``k`` is; Veach 1997, ch. 9):

    - the chains (density ``I/b``), by expected-value splatting: ``x`` with ``(1 − a)`` and
      ``y`` with ``a`` (``a`` the acceptance probability), each weighted ``1 / (I + k)``,
      and the sum scaled by ``b̂ · W·H / M`` (``M`` mutations);
    - uniform samples (density 1): the bootstrap's paths (:meth:`add_uniform`) and the
      large-step proposals, each weighted ``k / (I + k)``, the sum scaled by
      ``W·H / (number of uniform samples)``.

    ``k = 0`` is plain PSSMLT (the chains alone); ``k > 0`` is Kelemen et al.'s combination
    (there ``k = b·p_L``), which lets dim regions, rarely visited by the chains, converge like
    path tracing. :func:`render_pssmlt` takes the balance heuristic's
    ``k = b̂ · n_uniform / M`` from the planned sample counts (for a time limit, ``M`` is
    estimated from the time of one step).

    Args:
        target: the :class:`PrimarySampleTarget` that ``mh`` samples.
        k: the weights' constant (``0``: no uniform strategy).
        large_step: which proposals are large steps: ``mh``'s proposal component of them
            (:func:`large_step_component`), a function of the step's Info ``-> [C]`` bool
            (:func:`large_steps`), or ``None`` when there are none.
        time_limit_s: wall-clock budget, or ``None``.
    """

    def __init__(
        self,
        target: PrimarySampleTarget,
        k: float = 0.0,
        large_step: int | Callable[[NamedTuple], Tensor] | None = 0,
        time_limit_s: float | None = None,
    ):
        if time_limit_s is not None:
            check_number("time_limit_s", time_limit_s, 0.0, strict=True)
        self.k = check_number("k", k, 0.0)
        self.target, self.large_step = target, large_step
        self.time_limit_s = time_limit_s
        self.width, self.height = target.tracer.width, target.tracer.height
        self.chain_splat: Tensor | None = None
        self.uniform_splat: Tensor | None = None
        self.num_uniform = 0
        self.num_steps = 0

    def _zeros(self, like: Tensor) -> Tensor:
        return torch.zeros(self.width * self.height, 3, device=like.device, dtype=like.dtype)

    def add_uniform(self, pos: Tensor, rgb: Tensor, lum: Tensor, count: Tensor | None = None):
        """Splat uniform samples ``pos [N, 2]``, ``rgb [N, 3]``, ``lum [N]`` (those with
        ``count`` 0, if given, are not samples) with weights ``k / (I + k)``."""
        if self.k == 0:
            return
        if self.uniform_splat is None:
            self.uniform_splat = self._zeros(rgb)
        ok = torch.isfinite(lum) & torch.isfinite(rgb).all(-1)
        if count is not None:
            ok = ok & (count > 0)
        weight = self.k / (torch.where(ok, lum, 0.0) + self.k)
        values = torch.where(ok.unsqueeze(-1), rgb * weight.unsqueeze(-1), 0.0)
        self.uniform_splat.index_add_(0, pixel_index(pos, self.width, self.height), values)
        self.num_uniform += int(ok.sum()) if count is None else 0

    def start(self, starts: Tensor) -> None:
        """The chains' initial ``u [C, n]`` (e.g. :attr:`Bootstrap.starts`); starts the clock."""
        current = self.target.evaluate(starts)
        if not bool((current.luminance > 0).all()):
            raise ValueError("every chain must start on a light-carrying path (I(u) > 0)")
        self.pos, self.rgb, self.lum = current.pos, current.rgb, current.luminance
        self.chain_splat = self._zeros(current.rgb)
        zeros = torch.zeros((), device=starts.device, dtype=torch.float64)
        self.accept_sum, self.large_accept_sum = zeros.clone(), zeros.clone()
        self.num_large, self.large_luminance_sum = zeros.clone(), zeros.clone()
        self.start_time = time.perf_counter()

    @property
    def num_chains(self) -> int:
        return self.lum.shape[0]

    def _add_chain(self, pos: Tensor, rgb: Tensor, count: Tensor, lum: Tensor) -> None:
        """Splat ``rgb · count / (I + k)``; nothing where ``count`` is 0 (I = 0 or NaN)."""
        some = count > 0
        weight = torch.where(some, count / torch.where(some, lum + self.k, 1.0), 0.0)
        values = torch.where(some.unsqueeze(-1), rgb * weight.unsqueeze(-1), 0.0)
        self.chain_splat.index_add_(0, pixel_index(pos, self.width, self.height), values)

    def __call__(self, step: int, state, info) -> bool:
        if self.chain_splat is None:
            raise RuntimeError("call ExpectedValueSplatter.start(starts) before sampling")
        y = self.target.last
        if y is None or y.u.shape != state.position.shape:
            raise RuntimeError("ExpectedValueSplatter needs the target's last evaluation")
        a = info.accept_prob.to(self.lum.dtype)
        if self.large_step is None:
            large = torch.zeros_like(info.accepted)
        elif callable(self.large_step):
            large = self.large_step(info)
        else:
            large = info.proposal_component == self.large_step
        self._add_chain(self.pos, self.rgb, 1 - a, self.lum)
        self._add_chain(y.pos, y.rgb, torch.where(y.luminance > 0, a, 0.0), y.luminance)
        if self.k > 0 and self.large_step is not None:
            self.add_uniform(y.pos, y.rgb, y.luminance, count=large.to(a.dtype))

        moved = info.accepted.unsqueeze(-1)
        self.pos = torch.where(moved, y.pos, self.pos)
        self.rgb = torch.where(moved, y.rgb, self.rgb)
        self.lum = torch.where(info.accepted, y.luminance, self.lum)

        self.num_steps += 1
        self.accept_sum += a.double().sum()
        self.large_accept_sum += torch.where(large, a, 0.0).double().sum()
        self.num_large += large.double().sum()
        self.large_luminance_sum += torch.where(large, y.luminance.nan_to_num(0.0), 0.0).sum()
        elapsed = time.perf_counter() - self.start_time
        return self.time_limit_s is not None and elapsed >= self.time_limit_s

    def image(self, normalization: Tensor | float) -> Tensor:
        """The linear HDR image ``[H, W, 3]``: ``W·H · (b̂ · chains / M + uniform / n_u)``."""
        mutations = self.num_steps * self.num_chains
        if mutations == 0:
            raise ValueError("no mutations were made; nothing to normalise")
        image = self.chain_splat * (float(normalization) / mutations)
        num_uniform = self.num_uniform + (int(self.num_large.item()) if self.k > 0 else 0)
        if self.uniform_splat is not None and num_uniform > 0:
            image = image + self.uniform_splat / num_uniform
        return (image * (self.width * self.height)).view(self.height, self.width, 3)


class PSSMLTResult(NamedTuple):
    image: Tensor  # [H, W, 3] linear HDR image
    normalization: Tensor  # [] b̂ over the bootstrap and the large-step proposals
    bootstrap_time: float  # seconds spent in the bootstrap
    num_bootstrap: int  # bootstrap paths traced
    bootstrap_normalization: Tensor  # [] b̂ from the bootstrap alone
    bootstrap_stderr: Tensor  # [] its standard error
    acceptance: float  # mean acceptance probability, all steps
    large_step_acceptance: float  # mean acceptance probability of large steps (NaN: none)
    num_mutations: int  # steps · chains
    mutations_per_pixel: float
    wall_time: float  # seconds, bootstrap included


def render_pssmlt(
    scene: Scene,
    width: int,
    height: int,
    spp: int,
    method: str = "pt_mis",
    max_depth: int = 16,
    *,
    mutation: str = "kelemen",
    sampler: Sampler | None = None,
    proposal_options: dict | None = None,
    num_chains: int = 1 << 12,
    num_bootstrap: int | None = None,
    num_warmup: int | None = None,
    seed: int | torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float64,
    time_limit_s: float | None = None,
    bootstrap_fraction: float = 0.25,
    progress: bool = False,
    batch_paths: int = 1 << 16,
    combine_large_steps: bool = True,
    compile: bool = False,
) -> PSSMLTResult:
    """Render ``[H, W, 3]`` with PSSMLT: ``spp`` mutations per pixel on average
    (``W·H·spp / num_chains`` steps per chain, rounded up) over Ψ of ``method``
    (``"pt"`` or ``"pt_mis"``), after a bootstrap of ``num_bootstrap`` paths.

    Args:
        mutation: ``"kelemen"`` (``mh`` with Kelemen's mixture), ``"mala"`` or ``"hmc"``
            (:func:`gradient_mutations`); see :func:`pssmlt_sampler`.
        sampler: a registry sampler instead (``mh``, ``mala``/``hmc`` with ``wrap=True``, or
            a ``compose`` of them); an ``mh`` without a proposal gets Kelemen's mixture.
        proposal_options: :func:`pssmlt_proposal`'s options (``large_step_prob``,
            ``small_step``, ``s1``, ``s2``, ``sigma``) for that mixture.
        num_bootstrap: uniform paths for ``b̂`` and the starts; default
            ``BOOTSTRAP_PER_CHAIN · num_chains`` (a rare bright path is copied into about
            ``C · I / ΣI`` chains; docs/render.md).
        num_warmup: adaptation steps before the splatting ones (they are not splatted;
            the sampler is then frozen); default 0 for a sampler without adaptation,
            ``GRADIENT_WARMUP`` for one with (a gradient kernel's step size).
        seed: an int, a generator on ``device``, or ``None``; same seed, same image.
        time_limit_s: stop at this wall-clock budget (bootstrap and warm-up included; the
            bootstrap stops early at ``bootstrap_fraction · time_limit_s``); the image is
            then normalised by the samples actually drawn.
        progress: ``sample()``'s progress bar.
        batch_paths: bootstrap paths traced at once.
        combine_large_steps: also use the bootstrap's paths and the large steps as uniform
            Monte Carlo samples, combined with the chains by the balance heuristic
            (:class:`ExpectedValueSplatter`); ``False``: the chains alone.
        compile: trace Ψ with ``torch.compile`` (:class:`PathTracer`'s ``compile``).
    """
    check_float_dtype("dtype", dtype)
    check_number("bootstrap_fraction", bootstrap_fraction, 0.0, 1.0, strict=True)
    start_time = time.perf_counter()
    device = torch.device(device) if device is not None else torch.device("cpu")
    tracer = PathTracer(scene, width, height, method, max_depth, compile)
    spp = check_count("spp", spp)
    num_chains = check_count("num_chains", num_chains)
    if num_bootstrap is None:
        num_bootstrap = BOOTSTRAP_PER_CHAIN * num_chains
    num_bootstrap = check_count("num_bootstrap", num_bootstrap)
    if time_limit_s is not None:
        check_number("time_limit_s", time_limit_s, 0.0, strict=True)
    target = PrimarySampleTarget(tracer)
    sampler = pssmlt_sampler(tracer.dim, sampler, mutation, **(proposal_options or {}))
    large_step, large_step_prob = large_steps(sampler)
    if num_warmup is None:
        num_warmup = GRADIENT_WARMUP if _has_gradient_kernel(sampler) else 0
    num_warmup = check_count("num_warmup", num_warmup, minimum=0)
    planned_mutations = width * height * spp
    uniform: list[Evaluation] = []  # the bootstrap's paths, splatted once k is known

    def keep(index: int, batch: Evaluation) -> None:
        if combine_large_steps:
            uniform.append(batch._replace(u=batch.u[:0]))

    generator = make_generator(seed, device)
    boot = bootstrap(
        target,
        num_bootstrap,
        num_chains,
        generator,
        device=device,
        dtype=dtype,
        batch_paths=batch_paths,
        time_limit_s=None if time_limit_s is None else bootstrap_fraction * time_limit_s,
        on_batch=keep,
    )
    bootstrap_time = time.perf_counter() - start_time
    chains: Tensor | Chains = boot.starts
    if num_warmup:  # adapt, then go on from the adapted states with the frozen sampler
        chains = sample(
            target,
            sampler,
            boot.starts,
            0,
            num_warmup=num_warmup,
            seed=generator,
            progress=progress,
        )
        step_time = chains.wall_time / num_warmup
        sampler = None
    mutations = planned_mutations
    if time_limit_s is not None:
        if not num_warmup:
            tic = time.perf_counter()
            target.evaluate(boot.starts)  # one step's Ψ (memoised for splatter.start)
            step_time = STEP_OVERHEAD * (time.perf_counter() - tic)
        budget = time_limit_s - (time.perf_counter() - start_time)
        mutations = min(planned_mutations, num_chains * max(1.0, budget / step_time))
    # Balance heuristic: k = b̂ · (uniform samples) / (chain samples), from the plan (b̂ is
    # the bootstrap's own mean, so its paths' weights are off by O(1/N)).
    k = 0.0
    if combine_large_steps:
        num_uniform = boot.num_paths + large_step_prob * mutations
        k = boot.normalization.item() * num_uniform / mutations
    splatter = ExpectedValueSplatter(target, k, large_step)
    for batch in uniform:
        splatter.add_uniform(batch.pos, batch.rgb, batch.luminance)
    uniform.clear()
    if time_limit_s is not None:
        splatter.time_limit_s = max(time_limit_s - (time.perf_counter() - start_time), 1e-9)
    splatter.start(chains if isinstance(chains, Tensor) else chains.state.position)
    sample(
        target,
        sampler,
        chains,
        math.ceil(planned_mutations / num_chains),
        seed=generator if sampler is not None else None,
        progress=progress,
        callback=splatter,
        store=False,
        store_info=False,
    )
    normalization = (boot.luminance_sum + splatter.large_luminance_sum) / (
        boot.num_paths + splatter.num_large
    )
    mutations = splatter.num_steps * num_chains
    num_large = splatter.num_large.item()
    return PSSMLTResult(
        image=splatter.image(normalization),
        normalization=normalization,
        bootstrap_time=bootstrap_time,
        num_bootstrap=boot.num_paths,
        bootstrap_normalization=boot.normalization,
        bootstrap_stderr=boot.stderr,
        acceptance=splatter.accept_sum.item() / mutations,
        large_step_acceptance=splatter.large_accept_sum.item() / num_large
        if num_large
        else math.nan,
        num_mutations=mutations,
        mutations_per_pixel=mutations / (width * height),
        wall_time=time.perf_counter() - start_time,
    )
