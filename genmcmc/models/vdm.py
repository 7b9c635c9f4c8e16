"""Variational diffusion model (Kingma, Salimans, Poole & Ho 2021,
https://arxiv.org/abs/2107.00630): a continuous-time, variance-preserving Gaussian diffusion
trained on its variational bound, with a fixed or learned log-SNR schedule γ(t).

``z_t = α_t x + σ_t ε`` with ``α_t² = sigmoid(−γ(t))``, ``σ_t² = sigmoid(γ(t))``, t ∈ [0, 1]
(the paper's forward process). Its variational bound on ``−log p(x)``, in the continuous-time
limit, is

    prior:      KL(q(z_1 | x) ‖ N(0, I))
    diffusion:  ½ E_{t ~ U(0,1), ε} [γ'(t) ‖ε − ε̂(z_t, t)‖²]
    recon:      −E_{q(z_0 | x)} log p(x | z_0)

with the paper's per-pixel discrete decoder when ``num_levels`` is set, and a
Gaussian decoder ``N(x; z_0/α_0, σ_0²/α_0²)`` for continuous data. The model implements the
diffusion process interface (``sampling_times``, ``alpha_sigma``, ``predict_eps``,
``num_timesteps``, ``clip_range``) of :mod:`genmcmc.models.diffusion_samplers`, whose
samplers draw from it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from genmcmc.models.base import GenerativeModel, OptimizerFactory, check_levels_and_range
from genmcmc.models.diffusion_samplers import DATA_END, Ancestral, DiffusionSampler
from genmcmc.validation import check_bool, check_choice, check_count, check_number

__all__ = ["VDM", "MonotoneNet", "LogSNRSchedule", "default_gamma_min"]

NetFactory = Callable[..., nn.Module]
SCHEDULES = ("fixed", "learned")
GRID_TOLERANCE = 1e-3  # max distance (in grey levels) of the data from the level grid
LOG_2PI = math.log(2 * math.pi)
# γ(0) for continuous data: the −13.3 of Kingma et al.'s experiments (γ_max = 5 likewise).
GAMMA_MIN_CONTINUOUS = -13.3
# With K grey levels, γ(0) puts the decoder's noise σ_0/α_0 = exp(γ_0/2) at a sixth of a level:
# γ_0 = 2 ln(bin / 6), bin = (high − low)/(K − 1). On 8-bit data in [-1, 1] this is the paper's
# −13.3; on the digits' 17 levels −7.74. Below a sixth of a level the discrete decoder is
# already exact (its term ~0.01 bits/dim) and the bound only pays for denoising noise far
# finer than the grid (measured: 6.95 against 3.05 bits/dim after 300 steps, docs/vdm.md).
DECODER_NOISE_PER_LEVEL = 1 / 6


def default_gamma_min(
    num_levels: int | None, data_range: Sequence[float] | None = (-1.0, 1.0)
) -> float:
    """γ(0) for data on ``num_levels`` grey levels spanning ``data_range``:
    ``2 ln(DECODER_NOISE_PER_LEVEL · (high − low)/(K − 1))``; ``GAMMA_MIN_CONTINUOUS`` (−13.3)
    for continuous data (``num_levels=None``)."""
    if num_levels is None:
        return GAMMA_MIN_CONTINUOUS
    low, high = data_range
    return 2 * math.log(DECODER_NOISE_PER_LEVEL * (high - low) / (num_levels - 1))


class MonotoneNet(nn.Module):
    """The paper's monotone schedule network (App. H), rescaled to ``g(0) = 0, g(1) = 1``.

    ``g̃(t) = l1(t) + l3(φ(l2(2t − 1))) / n`` with ``φ(h) = 2 sigmoid(h) − 1`` and every weight
    kept positive (``|w|``), so ``g̃`` is increasing; ``g(t) = (g̃(t) − g̃(0)) / (g̃(1) − g̃(0))``.
    The input scaling, centred sigmoid and 1/n follow the paper's code
    (https://github.com/google-research/vdm, ``NoiseSchedule_NNet``). ``l1``'s bias cancels
    in the rescaling and is left out. Initialised near ``g(t) = t``.
    """

    def __init__(self, num_features: int = 1024):
        super().__init__()
        self.num_features = num_features
        self.w1 = nn.Parameter(torch.ones(()))
        self.w2 = nn.Parameter(0.01 * torch.randn(num_features))
        self.b2 = nn.Parameter(torch.zeros(num_features))
        self.w3 = nn.Parameter(0.01 * torch.randn(num_features))

    @staticmethod
    def positive(w: Tensor) -> Tensor:
        """The weight actually used: ``|w|`` (what makes the network monotone)."""
        return w.abs()

    def unnormalised(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """``(g̃(t), g̃'(t))`` for ``t [B]``."""
        w1, w2, w3 = self.positive(self.w1), self.positive(self.w2), self.positive(self.w3)
        s = torch.sigmoid((2 * t - 1)[:, None] * w2 + self.b2)  # [B, n]
        value = w1 * t + ((2 * s - 1) * w3).sum(-1) / self.num_features
        rate = w1 + (2 * s * (1 - s) * 2 * w2 * w3).sum(-1) / self.num_features
        return value, rate

    def forward(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """``(g(t), g'(t))`` for ``t [B]`` in [0, 1]."""
        value, rate = self.unnormalised(t)
        ends, _ = self.unnormalised(torch.tensor([0.0, 1.0], dtype=t.dtype, device=t.device))
        span = ends[1] - ends[0]
        return (value - ends[0]) / span, rate / span


class LogSNRSchedule(nn.Module):
    """Log-SNR ``γ(t) = γ_0 + (γ_1 − γ_0) g(t)`` on t ∈ [0, 1], increasing.

    ``learned=False``: ``g(t) = t`` and ``γ_0, γ_1`` fixed at ``gamma_min, gamma_max`` (the
    paper's linear schedule). ``learned=True``: ``g`` is a :class:`MonotoneNet` and the
    endpoints are parameters initialised at ``gamma_min, gamma_max``
    (``γ_1 = γ_0 + exp(log_range)`` keeps them ordered), as in the paper's App. H.
    """

    def __init__(self, gamma_min: float, gamma_max: float, learned: bool, num_features: int = 1024):
        super().__init__()
        self.learned = learned
        if learned:
            self.gamma_0 = nn.Parameter(torch.tensor(float(gamma_min)))
            self.log_range = nn.Parameter(torch.tensor(math.log(gamma_max - gamma_min)))
            self.profile_net = MonotoneNet(num_features)
        else:
            self.register_buffer("gamma_0", torch.tensor(float(gamma_min)), persistent=False)
            self.register_buffer("gamma_1", torch.tensor(float(gamma_max)), persistent=False)

    def endpoints(self) -> tuple[Tensor, Tensor]:
        """``(γ_0, γ_1) = (γ(0), γ(1))`` as scalars."""
        if self.learned:
            return self.gamma_0, self.gamma_0 + self.log_range.exp()
        return self.gamma_0, self.gamma_1

    def profile(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """``(g(t), g'(t))`` for ``t [B]``: the shape of the schedule between its endpoints."""
        if self.learned:
            return self.profile_net(t)
        return t, torch.ones_like(t)

    def forward(self, t: Tensor) -> Tensor:
        """``γ(t) [B]`` for ``t [B]`` in [0, 1]."""
        gamma_0, gamma_1 = self.endpoints()
        return gamma_0 + (gamma_1 - gamma_0) * self.profile(t)[0]


class VDM(GenerativeModel):
    """Variational diffusion model trained on the continuous-time bound.

    ``loss(x)`` and ``evaluate(x)`` (the base class's: the loss under no_grad) return batch
    means of the bound and its terms
    ``{"loss", "bpd", "diffusion", "prior", "recon", "gamma_0", "gamma_1"}``. With
    ``num_levels`` set (discrete decoder) every term is in bits/dim and ``loss == bpd``; with
    ``num_levels=None`` (Gaussian decoder, continuous data) ``loss`` and the terms are in
    nats/dim and ``bpd = loss / ln 2`` is the continuous density's −log₂ p(x) per dimension.

    Args:
        data_shape: event shape of one datum.
        net: factory ``net(data_shape=...)`` of an ε-prediction net ``(z [B, *shape], τ [B])``;
            it gets ``τ = (γ(t) − gamma_min) / (gamma_max − gamma_min)`` (= t for the fixed
            schedule; configs scale it by the net's ``time_scale: 1000``).
        sampler: a diffusion sampler from :mod:`genmcmc.models.diffusion_samplers` (default
            ``Ancestral()``; a registry sampler is a ``TypeError`` naming the valid ones).
        optimizer, lr: as :class:`~genmcmc.models.base.GenerativeModel`.
        noise_schedule: ``"fixed"`` (linear γ from ``gamma_min`` to ``gamma_max``) or
            ``"learned"`` (:class:`LogSNRSchedule` with a :class:`MonotoneNet`).
        gamma_min, gamma_max: γ(0) and γ(1), initial values if learned (paper: −13.3 and 5.0).
            ``gamma_min=None``: :func:`default_gamma_min` (−13.3 for continuous and 8-bit
            data, −7.74 for the digits' 17 levels).
        num_levels: grey levels K of the data: x must lie on the grid
            ``low + (high − low) k / (K − 1)``; None for continuous data (Gaussian decoder).
        data_range: ``(low, high)`` of the data, also the ``clip_range`` of the samplers'
            x̂₀; None for unbounded data (then no clipping; needs ``num_levels=None``).
        antithetic_time_sampling: draw the batch's times as ``(u + i/B) mod 1`` (the paper's
            low-discrepancy sampler) instead of i.i.d. uniform.
        num_timesteps: steps of the ancestral sampler.
        minimise_variance: learned schedule only: train the schedule's shape ``g`` to minimise
            the variance of the bound's estimator (the paper's variance minimisation) instead
            of the bound, which does not depend on it; the endpoints always follow the bound.
    """

    sampler_types = (DiffusionSampler,)
    sampler_group = "diffusion_sampler"

    def __init__(
        self,
        data_shape: Sequence[int],
        net: NetFactory,
        sampler: DiffusionSampler | None = None,
        optimizer: OptimizerFactory | None = None,
        lr: float = 1e-3,
        *,
        noise_schedule: str = "fixed",
        gamma_min: float | None = None,
        gamma_max: float = 5.0,
        num_levels: int | None = None,
        data_range: Sequence[float] | None = (-1.0, 1.0),
        antithetic_time_sampling: bool = True,
        num_timesteps: int = 1000,
        minimise_variance: bool = True,
    ):
        super().__init__(data_shape, sampler=sampler, optimizer=optimizer, lr=lr)
        if not callable(net):
            raise TypeError(f"net must be a factory net(data_shape=...); got {net!r}")
        check_choice("noise_schedule", noise_schedule, SCHEDULES)
        num_levels, data_range = check_levels_and_range(num_levels, data_range)
        if gamma_min is None:
            gamma_min = default_gamma_min(num_levels, data_range)
        gamma_min = check_number("gamma_min", gamma_min)
        gamma_max = check_number("gamma_max", gamma_max)
        if not gamma_min < gamma_max:
            raise ValueError(
                f"gamma_min must be < gamma_max; got gamma_min={gamma_min!r}, "
                f"gamma_max={gamma_max!r}"
            )
        check_bool("antithetic_time_sampling", antithetic_time_sampling)
        check_bool("minimise_variance", minimise_variance)
        check_count("num_timesteps", num_timesteps)

        self.net = net(data_shape=self.data_shape)
        self.schedule = LogSNRSchedule(gamma_min, gamma_max, learned=noise_schedule == "learned")
        self.noise_schedule = noise_schedule
        self.gamma_min, self.gamma_max = float(gamma_min), float(gamma_max)
        self.num_levels = num_levels
        self.data_range = data_range
        self.clip_range = data_range
        self.antithetic_time_sampling = antithetic_time_sampling
        self.num_timesteps = num_timesteps
        self.minimise_variance = minimise_variance
        dim = math.prod(self.data_shape)
        # nats per datum -> the reported unit per dimension
        self.unit = "bits/dim" if num_levels is not None else "nats/dim"
        self.per_dim = 1 / (dim * math.log(2)) if num_levels is not None else 1 / dim
        self.bits_per_nat_dim = 1 / (dim * math.log(2))

    # -- diffusion process interface --------------------------------------------------------
    def gamma(self, t: Tensor) -> Tensor:
        """Log-SNR ``γ(t) [B]`` for ``t [B]`` in [0, 1]. A learned schedule is evaluated once
        per distinct time (the samplers pass one level for the whole batch)."""
        if not self.schedule.learned:
            return self.schedule(t)
        levels, index = torch.unique(t, return_inverse=True)
        return self.schedule(levels)[index]

    def sampling_times(self, num_steps: int) -> Tensor:
        """``[num_steps + 1]`` times ``linspace(1, 0, num_steps)`` followed by ``DATA_END``
        (-1): ``num_steps`` transitions, the last from t = 0 (z_0) to the data x."""
        check_count("num_steps", num_steps)
        times = torch.linspace(1.0, 0.0, num_steps, device=self.device, dtype=self.dtype)
        return torch.cat([times, times.new_full((1,), DATA_END)])

    def alpha_sigma(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """``(α_t, σ_t)`` for ``t [B]``; any ``t < 0`` (``DATA_END``) gives ``(1, 0)``."""
        t = torch.as_tensor(t, device=self.device, dtype=self.dtype)
        gamma = self.gamma(t.clamp(0.0, 1.0))
        data_end = t < 0
        alpha = torch.where(data_end, 1.0, torch.sigmoid(-gamma).sqrt())
        sigma = torch.where(data_end, 0.0, torch.sigmoid(gamma).sqrt())
        return alpha, sigma

    def predict_eps(self, x: Tensor, t: Tensor) -> Tensor:
        """``ε̂(z_t, t) [B, *shape]`` for ``x = z_t [B, *shape]`` and ``t [B]`` (or a scalar);
        t is clamped to [0, 1], so ``DATA_END`` is read as t = 0."""
        t = torch.as_tensor(t, device=x.device, dtype=x.dtype).expand(x.shape[0])
        return self.net(x, self.net_time(self.gamma(t.clamp(0.0, 1.0))))

    def net_time(self, gamma: Tensor) -> Tensor:
        """The net's time input ``(γ − gamma_min) / (gamma_max − gamma_min)`` (the paper's
        ScoreUNet), in [0, 1] on the initial schedule."""
        return (gamma - self.gamma_min) / (self.gamma_max - self.gamma_min)

    # -- the variational bound --------------------------------------------------------------
    def levels(self, x: Tensor) -> Tensor:
        """Grey levels ``k = (K − 1)(x − low)/(high − low)`` as int64; raises if ``x`` is off the
        grid (e.g. dequantised data)."""
        low, high = self.data_range
        k = (x - low) / (high - low) * (self.num_levels - 1)
        rounded = k.round()
        off_grid = (k - rounded).abs().max()
        if off_grid > GRID_TOLERANCE or rounded.min() < 0 or rounded.max() > self.num_levels - 1:
            raise ValueError(
                f"the discrete decoder needs data on the grid low + (high - low) k / (K - 1), "
                f"k in 0..{self.num_levels - 1}, data_range {self.data_range}: got values up to "
                f"{off_grid.item():.3g} levels off the grid, range [{x.min().item():.4g}, "
                f"{x.max().item():.4g}] (turn dequantisation off, or set num_levels=None)"
            )
        return rounded.long()

    def decoder_log_prob(self, x: Tensor, z_0: Tensor, gamma_0: Tensor) -> Tensor:
        """``log p(x | z_0)`` per datum ``[B]`` (nats).

        Discrete (``num_levels`` K): per pixel, the softmax over the K levels ``x_k`` of
        ``−½ (z_0/α_0 − x_k)² / (σ_0²/α_0²)`` (the paper's decoder; exact when the data dimensions
        are independent given z_0). Gaussian: ``N(x; z_0/α_0, σ_0²/α_0²)``. Note
        ``σ_0²/α_0² = exp(γ_0)``.
        """
        x_hat = z_0 / torch.sigmoid(-gamma_0).sqrt()
        if self.num_levels is None:
            return (
                (-0.5 * ((x - x_hat) ** 2 * torch.exp(-gamma_0) + gamma_0 + LOG_2PI))
                .flatten(1)
                .sum(1)
            )
        low, high = self.data_range
        values = torch.linspace(low, high, self.num_levels, device=x.device, dtype=x.dtype)
        logits = -0.5 * ((x_hat.unsqueeze(-1) - values) * torch.exp(-0.5 * gamma_0)) ** 2
        log_probs = F.log_softmax(logits, dim=-1)
        return log_probs.gather(-1, self.levels(x).unsqueeze(-1)).flatten(1).sum(1)

    def sample_times(self, batch: int, device: torch.device, dtype: torch.dtype) -> Tensor:
        """Training times ``[batch]`` in [0, 1) from the global RNG: antithetic
        ``(u + i/B) mod 1`` (the paper's low-discrepancy sampler) or i.i.d. uniform."""
        if self.antithetic_time_sampling:
            u = torch.rand((), device=device, dtype=dtype)
            return torch.remainder(u + torch.arange(batch, device=device, dtype=dtype) / batch, 1.0)
        return torch.rand(batch, device=device, dtype=dtype)

    def bound_terms(self, x: Tensor) -> tuple[dict[str, Tensor], tuple[Tensor, Tensor]]:
        """One-sample estimate of the bound's terms per datum ``{"diffusion", "prior",
        "recon"}: [B]`` in nats (global RNG), and the schedule profile ``(g(t), g'(t))`` at the
        sampled times (for the variance-minimising gradient)."""
        gamma_0, gamma_1 = self.schedule.endpoints()
        # reconstruction: z_0 ~ q(z_0 | x)
        z_0 = torch.sigmoid(-gamma_0).sqrt() * x + torch.sigmoid(gamma_0).sqrt() * torch.randn_like(
            x
        )
        recon = -self.decoder_log_prob(x, z_0, gamma_0)
        # prior: KL(N(α_1 x, σ_1²) ‖ N(0, 1)) per dimension, σ_1² = sigmoid(γ_1)
        kl = 0.5 * (
            torch.sigmoid(-gamma_1) * x**2 + torch.sigmoid(gamma_1) - 1 - F.logsigmoid(gamma_1)
        )
        prior = kl.flatten(1).sum(1)
        # diffusion: ½ γ'(t) ‖ε − ε̂(z_t, t)‖², t ~ U(0, 1)
        t = self.sample_times(x.shape[0], x.device, x.dtype)
        g, dg = self.schedule.profile(t)
        gamma_t = gamma_0 + (gamma_1 - gamma_0) * g
        dgamma_t = (gamma_1 - gamma_0) * dg
        shape = (-1,) + (1,) * len(self.data_shape)
        eps = torch.randn_like(x)
        z_t = (
            torch.sigmoid(-gamma_t).sqrt().view(shape) * x
            + torch.sigmoid(gamma_t).sqrt().view(shape) * eps
        )
        eps_hat = self.net(z_t, self.net_time(gamma_t))
        diffusion = 0.5 * dgamma_t * ((eps - eps_hat) ** 2).flatten(1).sum(1)
        return {"diffusion": diffusion, "prior": prior, "recon": recon}, (g, dg)

    def loss(self, x: Tensor) -> dict[str, Tensor]:
        """The bound and its terms as batch means (see the class docstring for units).

        With the learned schedule and ``minimise_variance``, gradient hooks on ``(g, g')``
        turn the shape parameters' gradient into that of ``mean_i (L_i − L̄)²``, L_i the
        per-datum bound (L̄ held fixed): ``∂/∂g_i`` is multiplied by ``2 (L_i − L̄)``."""
        self._check_batch(x)
        terms, profile = self.bound_terms(x)
        nll = sum(terms.values())
        if self.schedule.learned and self.minimise_variance:
            scale = (2 * self.per_dim * (nll - nll.mean())).detach()
            for tensor in profile:
                if tensor.requires_grad:
                    tensor.register_hook(lambda grad: grad * scale)
        gamma_0, gamma_1 = self.schedule.endpoints()
        out = {"loss": nll.mean() * self.per_dim, "bpd": nll.mean() * self.bits_per_nat_dim}
        out.update({k: v.mean() * self.per_dim for k, v in terms.items()})
        out.update({"gamma_0": gamma_0.detach(), "gamma_1": gamma_1.detach()})
        return out

    def _check_batch(self, x: Tensor) -> None:
        if tuple(x.shape[1:]) != self.data_shape:
            raise ValueError(
                f"VDM expects data [B, {', '.join(map(str, self.data_shape))}]; "
                f"got shape {tuple(x.shape)}"
            )

    # -- sampling ---------------------------------------------------------------------------
    @torch.no_grad()
    def sample(
        self, num_samples: int, *, generator: torch.Generator | None = None, progress: bool = False
    ) -> Tensor:
        """``[num_samples, *data_shape]`` from the model's diffusion sampler (default
        ``Ancestral()``, ``num_timesteps`` steps). With ``num_levels`` the result is snapped
        to the nearest grey level (the discrete decoder's mode at the final x̂₀)."""
        check_count("num_samples", num_samples)
        sampler = Ancestral() if self.sampler is None else self.sampler
        x = sampler.sample(self, num_samples, generator=generator, progress=progress)
        if self.num_levels is None:
            return x
        low, high = self.data_range
        k = ((x - low) / (high - low) * (self.num_levels - 1)).round().clamp(0, self.num_levels - 1)
        return low + (high - low) * k / (self.num_levels - 1)
