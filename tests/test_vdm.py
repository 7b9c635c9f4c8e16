"""VDM: the schedule, the process interface, the continuous-time bound against the closed form
of a Gaussian data distribution, training, sampling through the diffusion samplers, options."""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf
from torch import Tensor, nn

from genmcmc.models.diffusion_samplers import DATA_END, DDIM, Ancestral
from genmcmc.models.nets import MLP
from genmcmc.models.vdm import VDM, LogSNRSchedule, MonotoneNet, default_gamma_min

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "model"
M = torch.tensor([0.5, -1.0])  # the Gaussian data N(M, diag S²) of the closed-form checks
S = torch.tensor([0.7, 1.5])


class ExactEps(nn.Module):
    """ε̂(z_t) = E[ε | z_t] for data N(mean, diag std²): ``σ (z − α mean) / (α² std² + σ²)``.
    It reads γ back from the net time τ, so it is exact under any schedule."""

    def __init__(self, data_shape, gamma_min: float, gamma_max: float, mean: Tensor, std: Tensor):
        super().__init__()
        self.gamma_min, self.gamma_max, self.mean, self.std = gamma_min, gamma_max, mean, std

    def forward(self, z: Tensor, tau: Tensor) -> Tensor:
        gamma = (self.gamma_min + tau * (self.gamma_max - self.gamma_min))[:, None]
        alpha2, sigma2 = torch.sigmoid(-gamma), torch.sigmoid(gamma)
        return sigma2.sqrt() * (z - alpha2.sqrt() * self.mean) / (alpha2 * self.std**2 + sigma2)


def gaussian_vdm(gamma_min=-13.3, gamma_max=5.0, mean=M, std=S, **kwargs) -> VDM:
    net = partial(ExactEps, gamma_min=gamma_min, gamma_max=gamma_max, mean=mean, std=std)
    kwargs.setdefault("data_range", None)
    return VDM((2,), net, gamma_min=gamma_min, gamma_max=gamma_max, **kwargs)


def closed_form_bound(gamma_0: float, gamma_1: float) -> float:
    """E_x[bound] (nats per datum) with the exact ε̂ for x ~ N(M, diag S²): per dimension
    diffusion ½[γ₁ − γ₀ + log(s² + e^γ₀) − log(s² + e^γ₁)] (∫ of ½ γ' s²/(s² + e^γ)),
    recon ½(log 2π + γ₀ + 1), prior ½(σ₁² + α₁²(s² + m²) − 1 − log σ₁²)."""
    s2 = S.double() ** 2
    diffusion = 0.5 * (gamma_1 - gamma_0 + torch.log(s2 + math.exp(gamma_0)))
    diffusion = diffusion - 0.5 * torch.log(s2 + math.exp(gamma_1))
    recon = 0.5 * (math.log(2 * math.pi) + gamma_0 + 1)
    var_1 = 1 / (1 + math.exp(-gamma_1))
    prior = 0.5 * (var_1 + (1 - var_1) * (s2 + M.double() ** 2) - 1 - math.log(var_1))
    return float((diffusion + recon + prior).sum())


ENTROPY = float((0.5 * torch.log(2 * math.pi * math.e * S.double() ** 2)).sum())


def mc_bound(model: VDM, num_batches: int, batch: int, seed: int = 0) -> tuple[float, float]:
    """Mean and MCSE (over independent batches) of the bound in nats per datum."""
    torch.manual_seed(seed)
    values = torch.stack(
        [model.evaluate(M + S * torch.randn(batch, 2))["loss"] * 2 for _ in range(num_batches)]
    ).double()
    return values.mean().item(), (values.std() / math.sqrt(num_batches)).item()


def is_increasing(schedule: LogSNRSchedule, num: int = 2001) -> bool:
    t = torch.linspace(0, 1, num, dtype=torch.float64)
    gamma = schedule(t)
    _, rate = schedule.profile(t)
    return bool((gamma.diff() > 0).all() and (rate > 0).all())


def randomise(schedule: LogSNRSchedule, seed: int) -> None:
    """Random shape parameters with a strong nonlinear part (steep sigmoids inside [0, 1])."""
    net, generator = schedule.profile_net, torch.Generator().manual_seed(seed)
    scales = {"w1": 0.1, "w2": 10.0, "b2": 10.0, "w3": float(net.num_features)}
    with torch.no_grad():
        for name, p in net.named_parameters():
            p.copy_(scales[name] * torch.randn(p.shape, generator=generator, dtype=p.dtype))


# -- schedule ------------------------------------------------------------------------------
def test_fixed_schedule_is_linear_with_its_endpoints():
    schedule = LogSNRSchedule(-13.3, 5.0, learned=False)
    t = torch.linspace(0, 1, 11)
    torch.testing.assert_close(schedule(t), -13.3 + 18.3 * t)
    assert list(schedule.parameters()) == []
    torch.testing.assert_close(schedule.profile(t)[1], torch.ones(11))


@pytest.mark.parametrize("seed", range(5))
def test_learned_schedule_is_monotone_with_fixed_endpoints_for_random_parameters(seed):
    schedule = LogSNRSchedule(-13.3, 5.0, learned=True, num_features=64).double()
    randomise(schedule, seed)
    torch.testing.assert_close(
        schedule(torch.tensor([0.0, 1.0]).double()).float(), torch.tensor([-13.3, 5.0])
    )
    assert is_increasing(schedule)
    t = torch.rand(50, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    t.requires_grad_(True)
    g, rate = schedule.profile(t)
    (autograd_rate,) = torch.autograd.grad(g.sum(), t)
    torch.testing.assert_close(rate, autograd_rate)


def test_monotone_check_catches_signed_weights():
    """Negative control: the same net with signed instead of positive weights is not monotone
    for some random parameters, and the check above says so."""

    class Signed(MonotoneNet):
        @staticmethod
        def positive(w: Tensor) -> Tensor:
            return w

    schedule = LogSNRSchedule(-13.3, 5.0, learned=True, num_features=64).double()
    schedule.profile_net = Signed(64).double()
    verdicts = []
    for seed in range(5):
        randomise(schedule, seed)
        verdicts.append(is_increasing(schedule))
    assert not all(verdicts)


def test_learned_schedule_starts_near_linear():
    model = gaussian_vdm(noise_schedule="learned")
    t = torch.linspace(0, 1, 11)
    torch.testing.assert_close(model.gamma(t), -13.3 + 18.3 * t, atol=0.05, rtol=0)
    assert {n for n, _ in model.named_parameters()} >= {"schedule.gamma_0", "schedule.log_range"}


# -- diffusion process interface -----------------------------------------------------------
@pytest.mark.parametrize("noise_schedule", ["fixed", "learned"])
def test_alpha_sigma_and_sampling_times(noise_schedule):
    model = gaussian_vdm(noise_schedule=noise_schedule)
    times = model.sampling_times(10)
    assert times.shape == (11,) and times[0] == 1 and times[-2] == 0 and times[-1] == DATA_END
    assert (times.diff() < 0).all()
    assert model.sampling_times(1).tolist() == [1.0, DATA_END]
    with torch.no_grad():
        alpha, sigma = model.alpha_sigma(times)
    torch.testing.assert_close(alpha**2 + sigma**2, torch.ones(11))
    assert alpha[-1] == 1 and sigma[-1] == 0
    assert (alpha.diff() > 0).all() and (sigma.diff() < 0).all()
    torch.testing.assert_close(sigma[:-1] ** 2, torch.sigmoid(model.gamma(times[:-1])))
    eps = model.predict_eps(torch.randn(4, 2), times[3].expand(4))
    assert eps.shape == (4, 2)
    assert model.num_timesteps == 1000 and model.clip_range is None


# -- the bound on a Gaussian data distribution ---------------------------------------------
@pytest.mark.parametrize(
    ("noise_schedule", "gammas", "num_batches"),
    [("fixed", (-13.3, 5.0), 200), ("fixed", (-3.0, 1.0), 100), ("learned", (-3.0, 1.0), 50)],
)
def test_bound_with_exact_eps_matches_closed_form(noise_schedule, gammas, num_batches):
    """With the exact ε̂, the MC bound equals its closed form within 4 MCSE (for the learned
    schedule with random shape too: the bound depends on the endpoints only), the closed form
    is ≥ the data entropy, and close to it for the wide γ range."""
    model = gaussian_vdm(*gammas, noise_schedule=noise_schedule)
    if noise_schedule == "learned":
        randomise(model.schedule, 0)
    mean, mcse = mc_bound(model, num_batches, 2000)
    expected = closed_form_bound(*gammas)
    assert abs(mean - expected) < 4 * mcse, (mean, expected, mcse)
    assert expected >= ENTROPY
    if gammas == (-13.3, 5.0):
        assert expected - ENTROPY < 0.01
    else:
        assert expected - ENTROPY > 0.2 and mean - ENTROPY > 4 * mcse


@pytest.mark.parametrize("error", ["mean", "std"])
def test_bound_with_wrong_eps_is_larger(error):
    """Negative control: an ε̂ exact for another Gaussian fails the closed-form check: its bound
    is above the exact one by many MCSEs (by ≈ the KL of the two Gaussians)."""
    mean, std = (M + 1.0, S) if error == "mean" else (M, 2 * S)
    model = gaussian_vdm(mean=mean, std=std)
    value, mcse = mc_bound(model, 100, 2000)
    assert value - closed_form_bound(-13.3, 5.0) > 10 * mcse


def test_terms_and_units():
    """Gaussian decoder: loss and terms in nats/dim, bpd = loss / ln 2; the recon term is
    ½(log 2π + γ₀ + ε₀²) per dimension and the prior is the closed-form KL on the batch."""
    model = gaussian_vdm()
    x = M + S * torch.randn(4000, 2)
    out = model.evaluate(x)
    assert model.unit == "nats/dim"
    assert set(out) == {"loss", "bpd", "diffusion", "prior", "recon", "gamma_0", "gamma_1"}
    torch.testing.assert_close(out["loss"], out["diffusion"] + out["prior"] + out["recon"])
    torch.testing.assert_close(out["bpd"], out["loss"] / math.log(2))
    recon = 0.5 * (math.log(2 * math.pi) - 13.3 + 1)
    assert abs(out["recon"].item() - recon) < 4 * math.sqrt(0.5 / 8000)
    var_1 = torch.sigmoid(torch.tensor(5.0))
    prior = 0.5 * ((1 - var_1) * x**2 + var_1 - 1 - var_1.log()).mean()
    torch.testing.assert_close(out["prior"], prior)


def test_discrete_decoder_in_bits_per_dim():
    """Discrete decoder: bits/dim (loss == bpd); the recon term is ≈ 0 at γ₀ = −13.3 (the
    levels are far apart at σ₀/α₀ ≈ 0.0013) and ≈ 1 bit/dim for K = 2 at γ₀ = 10 (a nearly
    uniform decoder); data off the level grid are refused."""
    levels = torch.randint(0, 17, (64, 2), generator=torch.Generator().manual_seed(0))
    x = -1 + 2 * levels / 16
    model = gaussian_vdm(num_levels=17, data_range=(-1.0, 1.0))
    out = model.evaluate(x)
    assert model.unit == "bits/dim" and out["loss"] == out["bpd"]
    assert 0 <= out["recon"].item() < 1e-6
    torch.testing.assert_close(out["loss"], out["diffusion"] + out["prior"] + out["recon"])
    binary = gaussian_vdm(10.0, 12.0, num_levels=2, data_range=(-1.0, 1.0))
    signs = torch.randint(0, 2, (4096, 2), generator=torch.Generator().manual_seed(1))
    recon = binary.evaluate(2.0 * signs - 1)["recon"].item()
    assert abs(recon - 1) < 1e-3  # > 4 MCSE: per-dim sd ≈ e^(−γ₀/2)/ln 2 ≈ 0.01 bits
    with pytest.raises(ValueError, match="dequantisation"):
        model.evaluate(x + 0.01)
    with pytest.raises(ValueError, match="grid"):
        model.evaluate(x * 1.5)


def test_default_gamma_min_puts_the_decoder_noise_at_a_sixth_of_a_level():
    """gamma_min=None: σ₀/α₀ = exp(γ₀/2) is a sixth of a grey level, the paper's −13.3 on
    8-bit data; on the digits' 17 levels −7.74, where the discrete decoder still costs
    < 0.02 bits/dim (−13.3 there spends the bound on noise 16× finer than that, which made
    the VDM worse than uniform after 600 steps); −13.3 for continuous data."""
    paper = VDM((2,), LinearEps, num_levels=256, data_range=(-1.0, 1.0))
    assert abs(paper.gamma_min + 13.3) < 0.05
    digits = VDM((2,), LinearEps, num_levels=17, data_range=(-1.0, 1.0))
    assert math.isclose(math.exp(digits.gamma_min / 2), 0.125 / 6)
    assert digits.schedule.endpoints()[0].item() == pytest.approx(digits.gamma_min)
    assert math.isclose(default_gamma_min(17, (0.0, 1.0)), 2 * math.log(1 / 96))
    assert VDM((2,), LinearEps, data_range=None).gamma_min == -13.3
    assert VDM((2,), LinearEps, num_levels=17, gamma_min=-10.0).gamma_min == -10.0
    levels = torch.randint(0, 17, (4096, 2), generator=torch.Generator().manual_seed(0))
    torch.manual_seed(0)
    recon = digits.evaluate(-1 + 2 * levels / 16)["recon"].item()
    assert 0.001 < recon < 0.02


class LinearEps(nn.Module):
    """A small trainable ε̂ net ``Linear([z, τ])`` for gradient checks."""

    def __init__(self, data_shape):
        super().__init__()
        self.linear = nn.Linear(data_shape[0] + 1, data_shape[0])

    def forward(self, z: Tensor, tau: Tensor) -> Tensor:
        return self.linear(torch.cat([z, tau[:, None]], dim=1))


def test_variance_minimising_gradient():
    """Learned schedule: the shape parameters get the gradient of mean (L_i − L̄)² (L̄ fixed),
    the endpoints and the net the gradient of the bound itself; without minimise_variance all
    get the bound's gradient."""
    model = VDM((2,), LinearEps, noise_schedule="learned", data_range=None).double()
    x = (M + S * torch.randn(256, 2)).double()

    def grads(objective):
        model.zero_grad()
        torch.manual_seed(1)
        objective().backward()
        return {n: p.grad.clone() for n, p in model.named_parameters()}

    def per_datum():
        terms, _ = model.bound_terms(x)
        return sum(terms.values()) * model.per_dim

    hooked = grads(lambda: model.loss(x)["loss"])
    variance = grads(lambda: (lambda v: ((v - v.mean().detach()) ** 2).mean())(per_datum()))
    bound = grads(lambda: per_datum().mean())
    for name, grad in hooked.items():
        want = variance if name.startswith("schedule.profile_net") else bound
        torch.testing.assert_close(grad, want[name], msg=name)
    assert hooked["schedule.profile_net.w2"].abs().sum() > 0
    model.minimise_variance = False
    plain = grads(lambda: model.loss(x)["loss"])
    for name, grad in plain.items():
        torch.testing.assert_close(grad, bound[name], msg=name)


# -- configs, Lightning, training ----------------------------------------------------------
def load_config(name: str, **overrides):
    cfg = OmegaConf.load(CONFIGS / f"{name}.yaml")
    for key, value in overrides.items():
        OmegaConf.update(cfg, key, value)
    return cfg


@pytest.mark.parametrize(
    ("name", "shape", "overrides"),
    [
        ("vdm", (1, 8, 8), {"net.base_channels": 8}),
        ("vdm", (1, 8, 8), {"net.base_channels": 8, "noise_schedule": "learned"}),
        ("vdm_mlp", (2,), {}),
        ("vdm_mlp", (2,), {"noise_schedule": "learned"}),
    ],
)
def test_config_trains_with_lightning(name, shape, overrides, fast_dev_trainer):
    """The configs instantiate as train.py does (data_shape, num_levels and data_range from
    the data module: digits' 17 levels in [-1, 1]; toys' None) and run Lightning's loop."""
    image = len(shape) == 3
    info = (
        {"num_levels": 17, "data_range": [-1.0, 1.0]}
        if image
        else {"num_levels": None, "data_range": None}
    )
    model = instantiate(load_config(name, **overrides), data_shape=list(shape), **info)
    assert isinstance(model, VDM)
    generator = torch.Generator().manual_seed(0)
    if len(shape) == 3:
        data = -1 + 2 * torch.randint(0, 17, (32, *shape), generator=generator) / 16
    else:
        data = torch.randn(32, *shape, generator=generator)
    loader = torch.utils.data.DataLoader(data, batch_size=8)
    trainer = fast_dev_trainer
    trainer.fit(model, train_dataloaders=loader, val_dataloaders=loader)
    metrics = trainer.callback_metrics
    assert torch.isfinite(metrics["train/loss"]) and torch.isfinite(metrics["val/bpd"])
    assert model.unit == ("bits/dim" if len(shape) == 3 else "nats/dim")


@pytest.mark.parametrize(
    "noise_schedule", ["fixed", pytest.param("learned", marks=pytest.mark.slow)]
)
def test_short_training_lowers_the_bound(noise_schedule):
    """200 Adam steps on a 2-D mixture lower the held-out bound by many MCSEs."""
    torch.manual_seed(0)
    net = partial(MLP, hidden_dim=64, num_layers=2, time_scale=1000.0)
    model = VDM((2,), net, noise_schedule=noise_schedule, data_range=None)
    centres = torch.tensor([[-2.0, 0.0], [2.0, 0.0]])

    def data(n: int, generator=None) -> Tensor:
        pick = torch.randint(0, 2, (n,), generator=generator)
        return centres[pick] + 0.3 * torch.randn(n, 2, generator=generator)

    held_out = data(4000, torch.Generator().manual_seed(1))

    def bound() -> tuple[float, float]:
        with torch.random.fork_rng():
            torch.manual_seed(2)
            values = torch.stack([model.evaluate(held_out)["loss"] for _ in range(10)])
        return values.mean().item(), (values.std() / math.sqrt(10)).item()

    before, se_before = bound()
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3)
    for _ in range(200):
        optimizer.zero_grad()
        model.loss(data(256))["loss"].backward()
        optimizer.step()
    after, se_after = bound()
    assert before - after > 10 * math.hypot(se_before, se_after), (before, after)


# -- options -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"noise_schedule": "cosine"}, "noise_schedule"),
        ({"gamma_min": 5.0, "gamma_max": -13.3}, "gamma_min must be < gamma_max"),
        ({"gamma_max": float("inf")}, "gamma_max"),
        ({"num_levels": 1}, "num_levels"),
        ({"num_levels": 17, "data_range": None}, "data_range"),
        ({"data_range": (1.0, -1.0)}, "data_range"),
        ({"num_timesteps": 0}, "num_timesteps"),
        ({"antithetic_time_sampling": "yes"}, "antithetic_time_sampling"),
        ({"lr": -1.0}, "lr"),
    ],
)
def test_bad_options_are_named(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        VDM((2,), LinearEps, **kwargs)


def test_bad_calls_are_named():
    model = VDM((2,), LinearEps, data_range=None)
    with pytest.raises(TypeError, match="net"):
        VDM((2,), None)
    with pytest.raises(ValueError, match=r"VDM expects data \[B, 2\]"):
        model.loss(torch.randn(4, 3))
    with pytest.raises(ValueError, match="num_steps"):
        model.sampling_times(0)
    with pytest.raises(ValueError, match="num_samples"):
        model.sample(0)


# -- sampling through the diffusion samplers -----------------------------------------------
def moments_within_mcse(x: Tensor, mean: Tensor, std: Tensor, k: float = 4.0) -> bool:
    """Sample mean and variance per coordinate within k MCSE of N(mean, std²)'s
    (MCSE std/√N and std²·√(2/N))."""
    n = x.shape[0]
    mean_ok = ((x.mean(0) - mean).abs() < k * std / math.sqrt(n)).all()
    var_ok = ((x.var(0) - std**2).abs() < k * std**2 * math.sqrt(2 / n)).all()
    return bool(mean_ok and var_ok)


@pytest.mark.parametrize("sampler", [Ancestral(), DDIM(num_steps=200)], ids=["ancestral", "ddim"])
def test_samplers_draw_the_gaussian_with_exact_eps(sampler):
    """Through the diffusion process interface, Ancestral (500 steps) and DDIM draw
    N(M, diag S²) with the exact ε̂: moments within 4 MCSE. gamma_max = 10 makes the start
    N(0, I) ≈ q(z_1) (at 5 the mismatch shifts the mean by ≈ α_1 m s ≈ 0.06 s). Negative
    control: the same check fails for an ε̂ exact for N(M + 0.3, S²)."""
    right = gaussian_vdm(-13.3, 10.0, sampler=sampler, num_timesteps=500)
    wrong = gaussian_vdm(-13.3, 10.0, mean=M + 0.3, sampler=sampler, num_timesteps=500)
    draws = [m.sample(4000, generator=torch.Generator().manual_seed(0)) for m in (right, wrong)]
    assert draws[0].shape == (4000, 2)
    assert moments_within_mcse(draws[0], M, S)
    assert not moments_within_mcse(draws[1], M, S)


def test_default_sampler_is_ancestral_with_num_timesteps():
    model = gaussian_vdm(num_timesteps=3)
    calls = []
    predict_eps = model.predict_eps
    model.predict_eps = lambda x, t: calls.append(float(t[0])) or predict_eps(x, t)
    x = model.sample(5, generator=torch.Generator().manual_seed(0))
    assert x.shape == (5, 2) and calls == [1.0, 0.5, 0.0]


def test_samples_of_the_discrete_model_are_on_the_level_grid():
    model = gaussian_vdm(
        mean=torch.zeros(2),
        std=torch.full((2,), 0.5),
        num_levels=5,
        data_range=(-1.0, 1.0),
        sampler=DDIM(num_steps=20),
    )
    x = model.sample(500, generator=torch.Generator().manual_seed(0))
    k = (x + 1) / 2 * 4
    torch.testing.assert_close(k, k.round())
    assert x.min() >= -1 and x.max() <= 1 and len(x.unique()) > 2
