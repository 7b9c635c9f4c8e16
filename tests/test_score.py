"""NCSN (genmcmc.models.score) and its registry target (genmcmc.targets.noise_conditional):
the score matching losses' minimiser on Gaussian data, annealed Langevin on an exact noised mixture
score, the energy parametrisation under MALA, shapes, errors and the experiments."""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from torch import Tensor, nn
from torch.utils.data import DataLoader

import genmcmc.targets.base as evaluate
from genmcmc.models.base import SampleRequests
from genmcmc.models.diffusion_samplers import DDIM
from genmcmc.models.nets import MLP, UNet
from genmcmc.models.score import NCSN
from genmcmc.samplers import MALA, ULA, AnnealedLangevin, build
from genmcmc.targets.noise_conditional import NoiseConditionalEnergy, NoiseConditionalScore

ROOT = Path(__file__).resolve().parents[1]
TOL = 4.0  # Monte Carlo standard errors


def annealed(model: NCSN, step_size: float, steps_per_level: int) -> AnnealedLangevin:
    """Noise-conditional annealed Langevin on ``model``'s levels."""
    return AnnealedLangevin(
        step_size=step_size,
        num_levels=model.num_scales,
        steps_per_level=steps_per_level,
        sigma_max=model.sigma_max,
        sigma_min=model.sigma_min,
    )


# -- the losses' minimiser ---------------------------------------------------------------------
MEAN, STD = torch.tensor([1.0, -0.5]), 0.7  # data N(MEAN, STD² I)


class LinearNet(nn.Module):
    """NCSNv2 output σ·s(x, σ) = a_i x + b_i with one (a_i, b_i) per level i."""

    def __init__(self, data_shape, sigmas: Tensor):
        super().__init__()
        self.log_sigmas = sigmas.log()
        self.a = nn.Parameter(torch.zeros(len(sigmas)))
        self.b = nn.Parameter(torch.zeros(len(sigmas), *data_shape))

    def forward(self, x: Tensor, t: Tensor) -> Tensor:
        i = (t[:, None] - self.log_sigmas).abs().argmin(1)
        return self.a[i, None] * x + self.b[i]

    def set_score(self, slope: Tensor, offset: Tensor) -> None:
        """s(x, σ_i) = slope_i · x + offset_i."""
        sigmas = self.log_sigmas.exp()
        with torch.no_grad():
            self.a.copy_(sigmas * slope)
            self.b.copy_(sigmas[:, None] * offset)


def gaussian_model(**kw) -> NCSN:
    sigmas = AnnealedLangevin(num_levels=3, sigma_max=2.0, sigma_min=0.1).levels().float()
    return NCSN((2,), partial(LinearNet, sigmas=sigmas), sigma_max=2.0, sigma_min=0.1,
                num_scales=3, **kw)  # fmt: skip


def mean_gradient_z(model: NCSN, num_batches: int = 40, batch_size: int = 1000) -> Tensor:
    """Mean loss gradient over ``num_batches`` fresh batches, in its Monte Carlo standard
    errors (batch means), for every parameter: ``[num_params]``."""
    torch.manual_seed(0)
    params = list(model.net.parameters())
    grads = []
    for _ in range(num_batches):
        x = MEAN + STD * torch.randn(batch_size, 2)
        grads.append(
            torch.cat([g.flatten() for g in torch.autograd.grad(model.loss(x)["loss"], params)])
        )
    grads = torch.stack(grads)
    return grads.mean(0) / (grads.std(0) / math.sqrt(num_batches))


@pytest.mark.parametrize(
    "loss",
    [
        {"loss_type": "dsm"},
        {"loss_type": "ssm", "projection": "rademacher"},
        {"loss_type": "ssm", "projection": "gaussian", "num_projections": 2},
    ],
    ids=["dsm", "ssm-rademacher", "ssm-gaussian"],
)
def test_loss_is_stationary_at_the_noised_gaussian_score(loss):
    """For data N(μ, s²I) the noised score is −(x − μ)/(s² + σ²): the expected gradient of the
    loss vanishes there (within MCSE). Controls: the data score −(x − μ)/s² (the noise level
    ignored) and the sign-flipped score are detectably not minimisers."""
    model = gaussian_model(**loss)
    variance = STD**2 + model.sigmas**2
    model.net.set_score(-1 / variance, MEAN / variance[:, None])
    assert mean_gradient_z(model).abs().max() < TOL
    data_score = torch.full_like(model.sigmas, 1 / STD**2)
    model.net.set_score(-data_score, MEAN * data_score[:, None])
    assert mean_gradient_z(model).abs().max() > 3 * TOL
    model.net.set_score(1 / variance, -MEAN / variance[:, None])
    assert mean_gradient_z(model).abs().max() > 3 * TOL


# -- annealed Langevin on the exact noised score of a mixture ----------------------------------
WEIGHTS, MEANS, VARIANCES = (
    torch.tensor([0.2, 0.8]),
    torch.tensor([[-3.0, 0.0], [3.0, 0.0]]),
    torch.tensor([0.25, 0.09]),
)


def mixture_score(x: Tensor, sigma: Tensor) -> Tensor:
    """∇log p_σ(x) for p_σ = Σₖ wₖ N(μₖ, (sₖ² + σ²) I), the mixture convolved with N(0, σ²I)."""
    variance = VARIANCES + sigma[:, None] ** 2  # [C, K]
    offset = x[:, None, :] - MEANS  # [C, K, 2]
    log_joint = WEIGHTS.log() - offset.square().sum(-1) / (2 * variance) - variance.log()
    responsibility = log_joint.softmax(-1)
    return -(responsibility[..., None] * offset / variance[..., None]).sum(1)


class MixtureNet(nn.Module):
    """The exact NCSNv2 output σ ∇log p_σ(x) of the mixture."""

    def __init__(self, data_shape):
        super().__init__()

    def forward(self, x: Tensor, t: Tensor) -> Tensor:
        sigma = t.exp()
        return sigma[:, None] * mixture_score(x, sigma)


def right_mode_z(x: Tensor, weight: float = 0.8) -> float:
    """The share of draws in the right mode, in binomial standard errors from ``weight``."""
    share = (x[:, 0] > 0).double().mean().item()
    return (share - weight) / math.sqrt(weight * (1 - weight) / len(x))


def mixture_model() -> NCSN:
    return NCSN((2,), MixtureNet, sigma_max=10.0, sigma_min=0.1, num_scales=20,
                fixed_level_steps=300)  # fmt: skip


def test_annealed_langevin_recovers_the_mode_weights():
    """Chains from N(0, σ_max²I) annealed down 20 levels (Song & Ermon's 0.1 σ_min² step)
    end with the mixture's 0.2/0.8 mode weights. Control: Langevin at σ_min alone, with a step
    that mixes within a mode, keeps the weights of the starting basins (Song & Ermon 2019,
    Sec. 3.2) and fails the same check."""
    model = mixture_model()
    model.sampler = annealed(model, step_size=0.1 * 0.1**2, steps_per_level=50)
    generator = torch.Generator().manual_seed(0)
    assert abs(right_mode_z(model.sample(1000, generator=generator))) < TOL
    model.sampler = ULA(step_size=0.01)
    assert abs(right_mode_z(model.sample(1000, generator=generator))) > 3 * TOL


@pytest.mark.slow
def test_annealed_langevin_tracks_every_noised_law():
    """At the end of every level the share of chains right of 0 equals P(x₁ > 0) under the
    noised mixture of that level, Σₖ wₖ Φ(μₖ₁/√(sₖ² + σ²)) (Bonferroni over the levels), and
    Control: the same draws checked against the levels in reverse order."""
    from genmcmc.samplers import sample

    model = mixture_model()
    sampler = annealed(model, step_size=0.1 * 0.1**2, steps_per_level=100)
    x0 = 10.0 * torch.randn(2000, 2, generator=torch.Generator().manual_seed(1))
    run = sample(model.target(), sampler, x0, model.num_scales, thin=100, seed=2, progress=False)

    def level_z(draws: Tensor, sigma: float) -> float:
        normal = torch.distributions.Normal(0.0, 1.0)
        std = (VARIANCES + sigma**2).sqrt()
        exact = (WEIGHTS * normal.cdf(MEANS[:, 0] / std)).sum().item()
        return right_mode_z(draws, exact)

    bonferroni = TOL + 0.5  # 20 levels
    sigmas = model.sigmas.tolist()
    assert max(abs(level_z(run.samples[i], s)) for i, s in enumerate(sigmas)) < bonferroni
    # control: the same check against the laws of the levels in reverse order
    assert max(abs(level_z(run.samples[i], s)) for i, s in enumerate(sigmas[::-1])) > 3 * TOL


# -- the energy parametrisation ----------------------------------------------------------------
class QuadraticNet(nn.Module):
    """net(x, t) = B x + d, so that E = −⟨x, Bx + d⟩/σ and −∇E = ((B + Bᵀ) x + d)/σ."""

    def __init__(self, data_shape):
        super().__init__()
        self.B = nn.Parameter(torch.tensor([[-0.6, 0.3], [-0.1, -0.4]]))
        self.d = nn.Parameter(torch.tensor([0.2, -0.3]))

    def forward(self, x: Tensor, t: Tensor) -> Tensor:
        return x @ self.B.T + self.d


def test_energy_score_is_minus_grad_energy_for_the_model_target_and_registry():
    model = NCSN((2,), QuadraticNet, parametrization="energy", sigma_max=2.0, sigma_min=0.5)
    x, sigma = torch.randn(5, 2, dtype=torch.float64), torch.full((5,), 0.7, dtype=torch.float64)
    model = model.double()
    B, d = model.net.B.detach(), model.net.d.detach()
    expected = (x @ (B + B.T).T + d) / 0.7
    torch.testing.assert_close(model.score(x, sigma), expected)
    torch.testing.assert_close(model.energy(x, sigma), -(x * (x @ B.T + d)).sum(1) / 0.7)
    target = model.target()
    assert isinstance(target, NoiseConditionalEnergy) and not hasattr(target, "score")
    torch.testing.assert_close(target.log_prob(x, sigma), -model.energy(x, sigma))
    torch.testing.assert_close(evaluate.score(target, x, sigma), expected)
    torch.testing.assert_close(evaluate.score(target.at(0.7), x), expected)
    assert model.net.B.grad is None  # sampling never touches the parameters' gradients
    score_model = NCSN((2,), QuadraticNet)
    assert isinstance(score_model.target(), NoiseConditionalScore)
    with pytest.raises(TypeError, match="parametrization='energy'"):
        score_model.energy(x.float(), sigma.float())


class GaussianEnergyNet(nn.Module):
    """net = −σ x/(2v): E = ‖x‖²/(2v) at every level, the energy of N(0, v I)."""

    variance = 0.25

    def __init__(self, data_shape):
        super().__init__()

    def forward(self, x: Tensor, t: Tensor) -> Tensor:
        return -t.exp()[:, None] * x / (2 * self.variance)


def test_mala_samples_an_energy_model_at_sigma_min():
    """MALA at σ_min on E = ‖x‖²/(2v), from N(0, σ_max²I): the draws' variance is v within
    MCSE (v·√(2/n)). Control: ULA with the same step is biased, v/(1 − ε/(2v)), and fails."""
    model = NCSN((2,), GaussianEnergyNet, parametrization="energy", sigma_max=3.0,
                 sigma_min=0.5, denoise=False, fixed_level_steps=200)  # fmt: skip
    v, n = GaussianEnergyNet.variance, 2000

    def variance_z(sampler) -> float:
        model.sampler = sampler
        x = model.sample(n // 2, generator=torch.Generator().manual_seed(0))
        return (x.square().mean().item() - v) / (v * math.sqrt(2 / n))

    fixed = {"adapt_step_size": False, "adapt_mass_matrix": False}
    assert abs(variance_z(MALA(step_size=0.2, **fixed))) < TOL
    assert abs(variance_z(ULA(step_size=0.2))) > 3 * TOL


def test_lightning_validates_and_predicts_an_energy_ssm_model(fast_dev_trainer):
    """Validation and predict run under inference_mode; the energy's score and SSM's
    x-gradient still work there."""
    model = NCSN((2,), partial(MLP, hidden_dim=16, num_layers=1, time_dim=8),
                 parametrization="energy", loss_type="ssm", sigma_max=2.0, sigma_min=0.1,
                 num_scales=3)  # fmt: skip
    model.sampler = annealed(model, step_size=1e-3, steps_per_level=2)
    data = DataLoader(torch.randn(64, 2), batch_size=16)
    fast_dev_trainer.fit(model, data, data)
    assert torch.isfinite(fast_dev_trainer.callback_metrics["val/loss"])
    out = fast_dev_trainer.predict(model, SampleRequests(6, 4).loader())
    assert [tuple(o.shape) for o in out] == [(4, 2), (2, 2)]


# -- shapes, reproducibility, errors -----------------------------------------------------------
@pytest.mark.parametrize("parametrization", ["score", "energy"])
@pytest.mark.parametrize(
    ("shape", "net"),
    [
        ((2,), partial(MLP, hidden_dim=16, num_layers=1, time_dim=8)),
        ((1, 8, 8), partial(UNet, base_channels=8, channel_mults=(1,), time_dim=8)),
    ],
    ids=["toy", "image"],
)
def test_sample_shapes_and_reproducibility(shape, net, parametrization):
    model = NCSN(shape, net, parametrization=parametrization, sigma_max=1.0, sigma_min=0.1,
                 num_scales=2, sample_batch_size=3, fixed_level_steps=2)  # fmt: skip
    model.sampler = annealed(model, step_size=1e-4, steps_per_level=2)
    loss = model.loss(torch.randn(4, *shape))["loss"]
    loss.backward()
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert all(p.grad is not None for p in model.net.parameters() if p.requires_grad)
    a = model.sample(5, generator=torch.Generator().manual_seed(3))
    b = model.sample(5, generator=torch.Generator().manual_seed(3))
    assert a.shape == (5, *shape) and torch.isfinite(a).all() and torch.equal(a, b)
    model.sampler = build("ula", step_size=1e-4)
    assert model.sample(2, generator=torch.Generator().manual_seed(3)).shape == (2, *shape)


def test_the_default_sampler_is_song_and_ermon_annealed_langevin():
    model = NCSN((2,), MLP, sigma_max=1.0, sigma_min=0.01, num_scales=10)
    assert model.sampler is None and isinstance(model.default_sampler, AnnealedLangevin)
    torch.testing.assert_close(model.sigmas.double(), torch.logspace(0, -2, 10).double())
    sampler = model.default_sampler
    assert (sampler.step_size, sampler.steps_per_level) == pytest.approx((1e-5, 100))  # ε = 2e-5


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"sigma_min": 0.0}, ValueError, "sigma_min must be a finite number > 0"),
        ({"sigma_max": 0.005}, ValueError, "sigma_max must be a finite number > 0.01"),
        ({"num_scales": 1}, ValueError, "num_scales must be an int >= 2"),
        ({"loss_type": "nce"}, ValueError, r"loss_type must be one of \['dsm', 'ssm'\]"),
        ({"projection": "sphere"}, ValueError, "projection must be one of"),
        ({"parametrization": "flow"}, ValueError, "parametrization must be one of"),
        ({"num_projections": 0}, ValueError, "num_projections must be an int >= 1"),
        ({"denoise": "yes"}, ValueError, "denoise must be true or false"),
        ({"data_range": [1.0, -1.0]}, ValueError, "data_range must be two finite numbers"),
        ({"sampler": build("mala")}, TypeError, "'mala' needs a log density.*parametrization"),
        (
            {"sampler": DDIM()},
            TypeError,
            "Valid sampler configs for NCSN: annealed_langevin, chees, compose, hmc, mala, mh, "
            "nuts, ula ",
        ),
        (
            {"sampler": build("annealed_langevin", initial_temperature=10.0)},
            ValueError,
            r"tempered mode.*sampler.initial_temperature=null sampler.sigma_max=1.0",
        ),
        (
            {"sampler": AnnealedLangevin(num_levels=10, sigma_max=1.0, sigma_min=0.02)},
            ValueError,
            r"sigma_min=0.02\. Set .*sampler.sigma_min=0.01 sampler.num_levels=10",
        ),
        (
            {"sampler": AnnealedLangevin(num_levels=12, sigma_max=1.0, sigma_min=0.01)},
            ValueError,
            "has num_levels=12",
        ),
    ],
)
def test_bad_arguments_are_clear_errors(kwargs, error, match):
    with pytest.raises(error, match=match):
        NCSN((2,), MLP, **kwargs)


def test_bad_calls_are_clear_errors():
    model = NCSN((2,), MLP)
    with pytest.raises(ValueError, match="num_samples must be an int >= 1"):
        model.sample(0)
    with pytest.raises(ValueError, match="sigma must be finite and > 0"):
        model.target().at(-1.0)
    with pytest.raises(TypeError, match="'hmc' needs a log density"):
        model.sampler = build("hmc")
    assert model.sampler is None  # unchanged
    energy = NCSN((2,), MLP, parametrization="energy")
    energy.sampler = build("hmc")  # a density: fine


# -- the experiments ---------------------------------------------------------------------------
def compose_train(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


@pytest.mark.slow  # tests/test_train.py runs every experiment in the fast tier
@pytest.mark.parametrize("experiment", ["ncsn_toy", "ncsn_digits"])
def test_experiment_fast_dev_run(experiment, tmp_path, monkeypatch):
    """One batch of training and validation, then the final grid through annealed Langevin
    (one step per level). The sample metric is stubbed: the digits Fréchet distance trains its
    classifier first (tests/test_metrics.py; tests/test_train.py runs every experiment with it)."""
    import sys

    sys.path.insert(0, str(ROOT))
    import train as train_script

    monkeypatch.setattr(train_script, "sample_quality", lambda samples, datamodule, seed: {})
    cfg = compose_train(
        [
            f"experiment={experiment}",
            "trainer.fast_dev_run=1",
            "num_grid_samples=4",
            "sampler.steps_per_level=1",
            "trainer.enable_progress_bar=false",
            "logger=none",
            f"output_dir={tmp_path}",
        ]
    )
    assert cfg.sampler.sigma_max == cfg.model.sigma_max  # the configs share the levels
    metrics = train_script.train(cfg)
    assert (tmp_path / "samples.png").is_file() and (tmp_path / "metrics.json").is_file()
    assert torch.load(tmp_path / "samples.pt").shape[0] == 4
    assert all(math.isfinite(v) for v in metrics.values())
