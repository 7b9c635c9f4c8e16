"""Primary sample space Metropolis light transport (PSSMLT) on the sampler registry.

Kelemen et al. 2002, "A simple and robust mutation strategy for the Metropolis light
transport algorithm", https://doi.org/10.1111/1467-8659.00703. A path tracer is a map
Ψ(u) = (image position, RGB contribution f) of primary samples ``u ∈ [0,1)^n``; PSSMLT runs
the registry's ``mh`` sampler on u with the target density ``I(u) = luminance(f(u))`` (up to
its normalisation ``b = ∫ I(u) du``) and estimates pixel ``j`` from the chains' draws:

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
- :func:`bootstrap`: ``b`` from independent uniform paths and chain starts drawn in
  proportion to luminance (so chains start in the stationary law up to ``O(1/N)``).
- :class:`ExpectedValueSplatter`: the ``sample()`` callback that accumulates the image and
  the acceptance statistics, and stops at a wall-clock budget.
- :func:`render_pssmlt`: all of the above as one call, returning a :class:`PSSMLTResult`.

The large steps are independent uniform samples. By default they also count as ordinary
Monte Carlo samples, combined with the chains' by the balance heuristic (Kelemen et al.'s
weights, :class:`ExpectedValueSplatter`), which keeps dim regions from depending on rare
visits; with plain weights their luminances instead refine ``b`` for the final scaling.

Many chains make each step one large batch of Ψ (the point of a vectorised PSSMLT), but the
starts are a resample of the bootstrap, and a rare very bright bootstrap path (a caustic) is
copied into about ``C · I/ΣI`` chains that then splat into the same few pixels: keep
``num_chains ≲ num_bootstrap / 32`` (the defaults: 4096 and 131072; docs/render.md).
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import torch
from torch import Tensor

from genmcmc.samplers import MH, sample
from genmcmc.samplers.driver import make_generator
from genmcmc.samplers.proposals import (
    ExponentialPerturbation,
    GaussianRandomWalk,
    Independence,
    Mixture,
    Proposal,
)
from genmcmc.targets import Uniform

from .image import luminance, pixel_index
from .integrators import PathTracer, _check_int
from .scene import Scene

__all__ = [
    "SMALL_STEPS",
    "PrimarySampleTarget",
    "Evaluation",
    "pssmlt_proposal",
    "large_step_component",
    "Bootstrap",
    "bootstrap",
    "ExpectedValueSplatter",
    "PSSMLTResult",
    "render_pssmlt",
]

SMALL_STEPS = ("kelemen", "gaussian")
"""Small-step kernels: Kelemen's exponential perturbation, or a wrapped Gaussian."""


class Evaluation(NamedTuple):
    u: Tensor  # [C, n] primary samples
    pos: Tensor  # [C, 2] image positions
    rgb: Tensor  # [C, 3] contributions f(u)
    luminance: Tensor  # [C] I(u)
    version: int  # u._version when traced (an in-place write to u invalidates the memo)


class PrimarySampleTarget:
    """The PSSMLT target on ``u [C, n]``: ``log_prob(u) = log luminance(Ψ(u))`` ``[C]``,
    ``−inf`` where the path carries no light. No score (Ψ is discontinuous), so only ``mh``
    samples it. ``event_shape = (tracer.dim,)``.

    ``evaluate(u)`` returns the full :class:`Evaluation`; when ``u`` is (a view of the same
    unmodified storage as) the tensor evaluated last — MH's proposal — the memo is returned
    instead of tracing again.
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

    def evaluate(self, u: Tensor) -> Evaluation:
        if self.last is not None and _same_tensor(u, self.last):
            return self.last
        pos, rgb = self.tracer(u)
        self.last = Evaluation(u, pos, rgb, luminance(rgb), u._version)
        return self.last

    def log_prob(self, u: Tensor) -> Tensor:
        return self.evaluate(u).luminance.log()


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
    if small_step not in SMALL_STEPS:
        raise ValueError(f"small_step must be one of {list(SMALL_STEPS)}, got {small_step!r}")
    _check_int(dim, "dim")
    small: Proposal = (
        ExponentialPerturbation(s1, s2)
        if small_step == "kelemen"
        else GaussianRandomWalk(sigma, wrap=True)
    )
    large = Independence(Uniform(0.0, 1.0, event_shape=dim))
    return Mixture([large, small], [large_step_prob, 1.0 - large_step_prob])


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
    num_paths: int  # N


def bootstrap(
    target: PrimarySampleTarget,
    num_paths: int,
    num_chains: int,
    generator: torch.Generator,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float64,
    batch_paths: int = 1 << 16,
) -> Bootstrap:
    """Trace ``num_paths`` uniform primary samples: ``b̂ = mean I(u_i)`` and ``num_chains``
    starts resampled with probabilities ``I(u_i) / Σ I`` (with replacement).

    Raises ``ValueError`` when no bootstrap path carries light."""
    _check_int(num_paths, "num_bootstrap")
    _check_int(num_chains, "num_chains")
    tracer = target.tracer
    kept_u, kept_lum = [], []
    total = torch.zeros((), device=device, dtype=torch.float64)
    total_sq = torch.zeros_like(total)
    for start in range(0, num_paths, batch_paths):
        m = min(batch_paths, num_paths - start)
        u = torch.rand(m, tracer.dim, generator=generator, device=device, dtype=dtype)
        lum = target.evaluate(u).luminance
        total += lum.double().sum()
        total_sq += lum.double().square().sum()
        light = lum > 0
        kept_u.append(u[light])
        kept_lum.append(lum[light].double())
    lum = torch.cat(kept_lum)
    if lum.numel() == 0:
        raise ValueError(
            f"none of the {num_paths} bootstrap paths carries light in {tracer!r}; raise "
            f"num_bootstrap or check the scene's lights"
        )
    mean = total / num_paths
    var = (total_sq / num_paths - mean.square()).clamp(min=0) * num_paths / max(num_paths - 1, 1)
    cdf = lum.cumsum(0)
    draws = torch.rand(num_chains, generator=generator, device=device, dtype=torch.float64)
    index = torch.searchsorted(cdf, draws * cdf[-1], right=True).clamp(max=lum.numel() - 1)
    return Bootstrap(mean, (var / num_paths).sqrt(), torch.cat(kept_u)[index], total, num_paths)


class ExpectedValueSplatter:
    """The ``sample()`` callback of PSSMLT: after every ``mh`` step, splats the current state
    ``x`` and the proposal ``y`` into an image, keeps the chains' colours in step with their
    states, and tallies acceptance, large steps and their luminance (all on the device).
    Returns ``True`` (stop) once ``time_limit_s`` seconds have passed since construction.

    Weights, with ``b₀`` the bootstrap's normalisation and ``a`` the acceptance probability:

    - plain (``large_step_prob=0``): ``(1 − a) / (I(x)/b₀)`` and ``a / (I(y)/b₀)``;
    - combined (``large_step_prob = p_L > 0``; Kelemen et al. 2002): the large steps are also
      ordinary uniform Monte Carlo samples, combined with the chain's samples (density
      ``I/b``) by the balance heuristic: ``(1 − a) / (I(x)/b₀ + p_L)`` and
      ``(a + 1{large step}) / (I(y)/b₀ + p_L)``. Dim regions, which the chains visit
      rarely, then converge like path tracing.

    Args:
        target: the :class:`PrimarySampleTarget` that ``mh`` samples.
        start: the chains' initial ``u [C, n]`` (e.g. :attr:`Bootstrap.starts`).
        normalization: ``b₀``, e.g. :attr:`Bootstrap.normalization`.
        large_step: the proposal component of the large steps
            (:func:`large_step_component`), or ``None`` when there are none.
        large_step_prob: ``p_L`` to combine the large steps, or 0.
        time_limit_s: wall-clock budget, or ``None``.
    """

    def __init__(
        self,
        target: PrimarySampleTarget,
        start: Tensor,
        normalization: Tensor | float = 1.0,
        large_step: int | None = 0,
        large_step_prob: float = 0.0,
        time_limit_s: float | None = None,
    ):
        if time_limit_s is not None and not time_limit_s > 0:
            raise ValueError(f"time_limit_s must be > 0 or None, got {time_limit_s!r}")
        if not 0 <= large_step_prob <= 1 or (large_step_prob > 0 and large_step is None):
            raise ValueError(
                f"large_step_prob must be in [0, 1] and needs a large_step component; got "
                f"{large_step_prob!r} with large_step={large_step!r}"
            )
        if not float(normalization) > 0:
            raise ValueError(f"normalization must be > 0, got {float(normalization)!r}")
        self.target, self.large_step, self.time_limit_s = target, large_step, time_limit_s
        self.normalization, self.large_step_prob = float(normalization), float(large_step_prob)
        tracer = target.tracer
        self.width, self.height = tracer.width, tracer.height
        current = target.evaluate(start)
        if not bool((current.luminance > 0).all()):
            raise ValueError("every chain must start on a light-carrying path (I(u) > 0)")
        self.pos, self.rgb, self.lum = current.pos, current.rgb, current.luminance
        zeros = torch.zeros((), device=start.device, dtype=torch.float64)
        self.splat = torch.zeros(
            self.width * self.height, 3, device=start.device, dtype=start.dtype
        )
        self.num_steps = 0
        self.accept_sum, self.large_accept_sum = zeros.clone(), zeros.clone()
        self.num_large, self.large_luminance_sum = zeros.clone(), zeros.clone()
        self.start_time = time.perf_counter()

    @property
    def num_chains(self) -> int:
        return self.lum.shape[0]

    def _add(self, pos: Tensor, rgb: Tensor, count: Tensor, lum: Tensor) -> None:
        """Splat ``rgb · count / (lum/b₀ + p_L)``; nothing where ``count`` is 0."""
        density = lum / self.normalization + self.large_step_prob
        some = count > 0  # count = 0 where I = 0 or log I is NaN: never divide there
        weight = torch.where(some, count / torch.where(some, density, 1.0), 0.0)
        values = torch.where(some.unsqueeze(-1), rgb * weight.unsqueeze(-1), 0.0)
        self.splat.index_add_(0, pixel_index(pos, self.width, self.height), values)

    def __call__(self, step: int, state, info) -> bool:
        y = self.target.last
        if y is None or y.u.shape != state.position.shape:
            raise RuntimeError("ExpectedValueSplatter needs the target's last evaluation (mh)")
        a = info.accept_prob.to(self.lum.dtype)
        if self.large_step is None:
            large = torch.zeros_like(info.accepted)
        else:
            large = info.proposal_component == self.large_step
        self._add(self.pos, self.rgb, 1 - a, self.lum)
        count_y = a + large.to(a.dtype) if self.large_step_prob > 0 else a
        self._add(y.pos, y.rgb, torch.where(y.luminance > 0, count_y, 0.0), y.luminance)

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

    def image(self, normalization: Tensor | float | None = None) -> Tensor:
        """The linear HDR image ``[H, W, 3]``: ``splat · W·H / M``; for plain weights
        ``normalization`` may replace ``b₀`` by a better estimate of ``b``."""
        mutations = self.num_steps * self.num_chains
        if mutations == 0:
            raise ValueError("no mutations were made; nothing to normalise")
        scale = self.width * self.height / mutations
        if normalization is not None:
            if self.large_step_prob > 0:
                raise ValueError("combined weights fix b at b₀; pass no normalization")
            scale = scale * float(normalization) / self.normalization
        return (self.splat * scale).view(self.height, self.width, 3)


class PSSMLTResult(NamedTuple):
    image: Tensor  # [H, W, 3] linear HDR image
    normalization: Tensor  # [] b̂ over the bootstrap and the large-step proposals
    bootstrap_time: float  # seconds spent in the bootstrap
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
    sampler: MH | None = None,
    num_chains: int = 1 << 12,
    num_bootstrap: int = 1 << 17,
    seed: int | torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float64,
    time_limit_s: float | None = None,
    progress: bool = False,
    batch_paths: int = 1 << 16,
    combine_large_steps: bool = True,
) -> PSSMLTResult:
    """Render ``[H, W, 3]`` with PSSMLT: ``spp`` mutations per pixel on average
    (``W·H·spp / num_chains`` ``mh`` steps per chain, rounded up) over Ψ of ``method``
    (``"pt"`` or ``"pt_mis"``), after a bootstrap of ``num_bootstrap`` paths.

    Args:
        sampler: an ``MH`` whose proposal lives on the unit cube; default
            ``MH(proposal=pssmlt_proposal(tracer.dim))``.
        seed: an int, a generator on ``device``, or ``None``; same seed, same image.
        time_limit_s: stop at this wall-clock budget (bootstrap included); the image is then
            normalised by the mutations actually made.
        progress: ``sample()``'s progress bar.
        batch_paths: bootstrap paths traced at once.
        combine_large_steps: weigh the splats as Kelemen et al. (the large steps also count
            as uniform Monte Carlo samples; see :class:`ExpectedValueSplatter`); ``False``:
            plain expected-value weights, the image scaled by ``b̂`` over the bootstrap and
            the large steps.
    """
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise ValueError(f"dtype must be a floating torch.dtype, got {dtype!r}")
    start_time = time.perf_counter()
    device = torch.device(device) if device is not None else torch.device("cpu")
    tracer = PathTracer(scene, width, height, method, max_depth)
    spp = _check_int(spp, "spp")
    num_chains = _check_int(num_chains, "num_chains")
    target = PrimarySampleTarget(tracer)
    if sampler is None:
        sampler = MH(proposal=pssmlt_proposal(tracer.dim))
    if not isinstance(sampler, MH):
        raise TypeError(
            f"PSSMLT runs the registry's mh sampler; got {type(sampler).__name__} (the "
            f"renderer has no score, so gradient-based samplers cannot sample it)"
        )
    if sampler.proposal is None:
        raise ValueError(
            "PSSMLT needs an mh proposal on the unit cube, e.g. "
            "MH(proposal=genmcmc.render.pssmlt_proposal(tracer.dim)); MH's default Gaussian "
            "random walk leaves [0, 1)^n"
        )
    generator = make_generator(seed, device)
    boot = bootstrap(
        target,
        num_bootstrap,
        num_chains,
        generator,
        device=device,
        dtype=dtype,
        batch_paths=batch_paths,
    )
    bootstrap_time = time.perf_counter() - start_time
    budget = None
    if time_limit_s is not None:
        budget = time_limit_s - (time.perf_counter() - start_time)
        if budget <= 0:
            raise ValueError(
                f"the bootstrap of {num_bootstrap} paths used all of time_limit_s="
                f"{time_limit_s}; lower num_bootstrap or raise the limit"
            )
    large_step = large_step_component(sampler.proposal)
    large_step_prob = 0.0
    if combine_large_steps and large_step is not None:
        probs = getattr(sampler.proposal, "probs", [1.0])
        large_step_prob = probs[large_step]
    splatter = ExpectedValueSplatter(
        target, boot.starts, boot.normalization, large_step, large_step_prob, budget
    )
    num_steps = math.ceil(width * height * spp / num_chains)
    sample(
        target,
        sampler,
        boot.starts,
        num_steps,
        seed=generator,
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
        image=splatter.image(None if large_step_prob > 0 else normalization),
        normalization=normalization,
        bootstrap_time=bootstrap_time,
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
