"""VAE, HVAE and latent-posterior completion: shapes, bounds, gradients, training, and
MCMC on a linear-Gaussian VAE whose latent posterior is known in closed form."""

from __future__ import annotations

import math
import re
from functools import partial
from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf
from torch.utils.data import DataLoader

from genmcmc.data.digits import load_digits
from genmcmc.diagnostics import mcse_mean, mcse_sd
from genmcmc.models.base import seeded
from genmcmc.models.hvae import HVAE
from genmcmc.models.nets.vae_nets import MLPDecoder, MLPEncoder
from genmcmc.models.vae import VAE, diag_normal_log_prob
from genmcmc.samplers import build, sample
from genmcmc.targets.base import log_prob_and_score
from genmcmc.targets.latent import LatentPosterior, half_mask

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
SHAPE = (1, 8, 8)
TOL = 4.0  # Monte Carlo standard errors
SMALL_NETS = {
    "encoder": partial(MLPEncoder, hidden_dim=64, num_layers=1),
    "decoder": partial(MLPDecoder, hidden_dim=64, num_layers=1),
}


@pytest.fixture(scope="module")
def digits() -> dict[str, torch.Tensor]:
    return {split: load_digits(split)[0].float() / 16 for split in ("train", "val")}


def make(cls, data_shape=SHAPE, **options):
    torch.manual_seed(0)
    latent = {"latent_dim": 4} if cls is VAE else {"latent_dims": [4, 3]}
    return cls(data_shape, **{**SMALL_NETS, **latent, "eval_iwae_samples": 4, **options})


def train(model, data, steps: int, batch_size: int = 64):
    torch.manual_seed(1)
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(steps):
        batch = data[torch.randint(0, len(data), (batch_size,))]
        optimizer.zero_grad(set_to_none=True)
        model.loss(batch)["loss"].backward()
        optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    return model


@pytest.fixture(scope="module")
def trained(digits) -> dict[str, object]:
    """A VAE (latent 8) and an HVAE briefly trained on the digits, with their untrained val
    losses."""
    out = {}
    for cls, latent in ((VAE, {"latent_dim": 8}), (HVAE, {"latent_dims": [8, 4]})):
        model = make(cls, **latent)
        with seeded(model.device, 0):
            before = model.evaluate(digits["val"])["loss"]
        out[cls.__name__] = (train(model, digits["train"], steps=300), before)
    return out


def no_grads(model) -> bool:
    return all(p.grad is None for p in model.parameters())


# --- shapes and API --------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [VAE, HVAE])
@pytest.mark.parametrize(
    ("data_shape", "options", "bpd"),
    [
        (SHAPE, {}, True),
        (SHAPE, {"likelihood": "gaussian", "num_levels": 17}, True),
        ((2,), {"likelihood": "gaussian", "data_range": None, "decoder_scale": "global"}, False),
    ],
)
def test_shapes(cls, data_shape, options, bpd):
    model = make(cls, data_shape, **options)
    x = torch.rand(5, *data_shape)
    terms = model.loss(x)
    assert terms["loss"].shape == () and {"loss", "rec", "kl"} <= set(terms)
    torch.testing.assert_close(terms["loss"], terms["rec"] + terms["kl"])
    if cls is HVAE:
        assert {"kl_1", "kl_2"} <= set(terms)
    metrics = model.evaluate(x)
    expected = {"elbo", "iwae"} | ({"elbo_bpd", "iwae_bpd"} if bpd else set())
    assert expected <= set(metrics) and all(v.shape == () for v in metrics.values())
    assert model.elbo(x).shape == (5,) and model.iwae_bound(x, num_samples=3).shape == (5,)
    state = torch.get_rng_state()
    draws = model.sample(3, generator=torch.Generator().manual_seed(0))
    assert draws.shape == (3, *data_shape)
    assert torch.equal(draws, model.sample(3, generator=torch.Generator().manual_seed(0)))
    assert torch.equal(state, torch.get_rng_state())  # sample() uses only its generator
    if model.likelihood == "bernoulli":
        assert draws.min() >= 0 and draws.max() <= 1


def test_bits_per_dim_formulas():
    x = torch.rand(3, *SHAPE)
    bern = make(VAE)
    log_px = torch.tensor([-10.0, -20.0, -30.0])
    torch.testing.assert_close(bern.bits_per_dim(log_px), -log_px / (64 * math.log(2)))
    gauss = make(VAE, likelihood="gaussian", num_levels=17, data_range=(-1.0, 1.0))
    expected = (-log_px - 64 * math.log(2.0) + 64 * math.log(17)) / (64 * math.log(2))
    torch.testing.assert_close(gauss.bits_per_dim(log_px), expected)
    assert "elbo_bpd" in gauss.evaluate(x * 2 - 1)


@pytest.mark.parametrize("cls", [VAE, HVAE])
def test_bernoulli_maps_the_data_range_to_the_unit_interval(cls):
    unit, signed = make(cls), make(cls, data_range=(-1.0, 1.0))
    y, logits = torch.rand(4, *SHAPE), torch.randn(4, *SHAPE)
    expected = unit.log_likelihood(y, logits)
    torch.testing.assert_close(signed.log_likelihood(2 * y - 1, logits), expected)
    torch.testing.assert_close(
        expected, y * logits.sigmoid().log() + (1 - y) * (-logits).sigmoid().log()
    )
    draws = signed.sample(3, generator=torch.Generator().manual_seed(0))
    unit_draws = unit.sample(3, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(draws, 2 * unit_draws - 1)


@pytest.mark.parametrize("cls", [VAE, HVAE])
def test_configs_instantiate(cls):
    cfg = OmegaConf.load(CONFIGS / "model" / f"{cls.__name__.lower()}.yaml")
    assert not {"data_shape", "sampler", "optimizer"} & set(cfg)
    model = instantiate(cfg, data_shape=SHAPE)
    assert type(model) is cls and model.data_range == (0.0, 1.0)
    assert model.loss(torch.rand(2, *SHAPE))["loss"].isfinite()


# --- bounds ----------------------------------------------------------------------------------


def _mean_and_se(d: torch.Tensor) -> tuple[float, float]:
    return d.mean().item(), (d.std() / math.sqrt(len(d))).item()


def test_iwae_increases_with_k_and_k1_is_the_elbo(trained, digits):
    model = trained["VAE"][0]
    x, repeats = digits["val"], 32  # per-datum means over independent repeats
    x_rep = x.repeat(repeats, 1, 1, 1)
    torch.manual_seed(0)
    with torch.no_grad():
        bounds = {k: model.iwae_bound(x_rep, num_samples=k) for k in (1, 10, 100)}
        bounds["elbo"] = model.elbo(x_rep)
    bounds = {k: v.view(repeats, len(x)).mean(0) for k, v in bounds.items()}
    # k = 1 equals the ELBO in expectation (per datum; the batch mean has an MC standard error)
    diff, se = _mean_and_se(bounds[1] - bounds["elbo"])
    assert abs(diff) < TOL * se, (diff, se)
    # the bound rises with k and lies above the ELBO; each check is the other's control
    for lower, upper in ((1, 10), (10, 100), ("elbo", 100)):
        diff, se = _mean_and_se(bounds[upper] - bounds[lower])
        assert diff > TOL * se, (lower, upper, diff, se)


def test_hvae_elbo_decomposes_exactly(digits):
    model = make(HVAE, latent_dims=[5, 4, 3]).double()
    x = digits["val"][:16].double()
    z = model.q_sample(x)
    terms = model.elbo_terms(x, z)
    assert set(terms) == {"rec", "kl_1", "kl_2", "kl_3"}
    assert all(v.shape == (16,) for v in terms.values())
    # rec − Σ kl_t  =  log p(x, z) − log q(z | x), the latter computed independently
    log_q, h = 0.0, x
    for net, z_t in zip(model.q_nets, z, strict=True):
        log_q = log_q + diag_normal_log_prob(z_t, *net(h))
        h = z_t
    full = torch.ones_like(x, dtype=torch.bool)
    log_joint = model.latent_log_joint(torch.cat(z, dim=-1), x, full)
    elbo = terms["rec"] - sum(terms[f"kl_{t}"] for t in (1, 2, 3))
    torch.testing.assert_close(elbo, log_joint - log_q, rtol=0, atol=1e-10)
    # elbo() is the same sum at the same draw
    with seeded(model.device, 5):
        terms = model.elbo_terms(x)
    with seeded(model.device, 5):
        torch.testing.assert_close(
            model.elbo(x), terms["rec"] - sum(terms[f"kl_{t}"] for t in (1, 2, 3))
        )


# --- training --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["VAE", "HVAE"])
def test_training_reduces_the_loss(trained, digits, name):
    model, before = trained[name]
    with seeded(model.device, 0):
        after = model.evaluate(digits["val"])["loss"]
    assert after < before - 5.0, (before.item(), after.item())


@pytest.mark.parametrize("cls", [VAE, HVAE])
def test_lightning_fast_dev_run(cls, digits, fast_dev_trainer):
    model = make(cls)
    trainer = fast_dev_trainer
    loader = DataLoader(digits["train"], batch_size=32, shuffle=True)
    trainer.fit(model, loader, DataLoader(digits["val"], batch_size=90))
    assert trainer.global_step == 2
    assert {"val/loss", "val/elbo_bpd", "val/iwae_bpd"} <= set(trainer.callback_metrics)


# --- latent posterior ------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [VAE, HVAE])
def test_latent_score_matches_finite_differences(cls, digits):
    model = make(cls).double()
    x_obs = digits["val"][:1].double()
    target = LatentPosterior(model, x_obs, half_mask(SHAPE))
    assert target.event_shape == (model.latent_dim_total,)
    z = torch.randn(3, model.latent_dim_total, dtype=torch.float64)
    value, score = log_prob_and_score(target, z)
    eye = torch.eye(z.shape[1], dtype=z.dtype)
    h = 1e-6
    fd = torch.stack(
        [(target.log_prob(z + h * e) - target.log_prob(z - h * e)) / (2 * h) for e in eye], dim=1
    )
    torch.testing.assert_close(score, fd, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(value, target.log_prob(z))
    assert no_grads(model)


@pytest.mark.parametrize("name", ["VAE", "HVAE"])
def test_complete_batches_inputs_in_one_run(trained, digits, name):
    """N inputs give N·k completions, input-major, each keeping its own observed pixels, from
    one sample() call of N·k chains (one datum per chain)."""
    model, x_obs, mask = trained[name][0], digits["val"][:3], half_mask(SHAPE, "right")
    out = model.complete(
        x_obs,
        mask,
        4,
        sampler=build("mala"),
        num_samples=3,
        num_warmup=5,
        generator=torch.Generator().manual_seed(0),
    )
    assert out.shape == (12, *SHAPE)
    rows = x_obs.repeat_interleave(4, dim=0)
    assert torch.equal(out[:, mask], rows[:, mask])
    assert not torch.equal(out[:4, ~mask], out[4:8, ~mask])


@pytest.mark.parametrize("name", ["VAE", "HVAE"])
@pytest.mark.parametrize("sampler", ["hmc", "mala", "mh"])
def test_complete_shapes_and_observed_pixels(trained, digits, name, sampler):
    model = trained[name][0]
    x_obs = digits["val"][:1]
    mask = half_mask(SHAPE, "bottom")

    def run(x):
        return model.complete(
            x,
            mask,
            6,
            sampler=build(sampler),
            num_samples=5,
            num_warmup=15,
            generator=torch.Generator().manual_seed(0),
        )

    out = run(x_obs)
    assert out.shape == (6, *SHAPE)
    assert torch.equal(out[:, mask], x_obs[:, mask].expand(6, -1))
    assert not torch.equal(out[:, ~mask], x_obs[:, ~mask].expand(6, -1))
    assert torch.equal(out, run(x_obs))  # reproducible
    assert torch.equal(out, run(torch.where(mask, x_obs, torch.nan)))  # hidden values ignored
    assert no_grads(model)


# --- linear-Gaussian VAE: the latent posterior in closed form ---------------------------------

NOISE_SD = 0.5
OBSERVED = 4  # of 6 coordinates


def linear_gaussian_vae() -> VAE:
    """x = W z + b + 0.5 ε, z ~ N(0, I_2), D = 6 (the decoder set by hand)."""
    model = make(
        VAE,
        (6,),
        latent_dim=2,
        likelihood="gaussian",
        decoder_scale="global",
        data_range=None,
        decoder=partial(MLPDecoder, num_layers=0),
        encoder=partial(MLPEncoder, hidden_dim=16, num_layers=1),
    ).double()
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        model.decoder.net[0].weight.copy_(torch.randn(6, 2, generator=g, dtype=torch.float64))
        model.decoder.net[0].bias.copy_(torch.randn(6, generator=g, dtype=torch.float64))
        model.log_scale.fill_(math.log(NOISE_SD))
    return model


def exact_posterior(model: VAE, x_obs: torch.Tensor, mask: torch.Tensor):
    """Mean [2] and covariance [2, 2] of p(z | x_obs[mask])."""
    w, b = model.decoder.net[0].weight, model.decoder.net[0].bias
    m = mask.reshape(-1)
    w_o, r = w[m], (x_obs.reshape(-1) - b)[m]
    cov = torch.linalg.inv(torch.eye(2, dtype=w.dtype) + w_o.T @ w_o / NOISE_SD**2)
    return cov @ w_o.T @ r / NOISE_SD**2, cov


@pytest.fixture(scope="module")
def linear_problem():
    model = linear_gaussian_vae()
    g = torch.Generator().manual_seed(4)
    z_true = torch.randn(1, 2, generator=g, dtype=torch.float64)
    with torch.no_grad():
        x = model.decoder(z_true) + NOISE_SD * torch.randn(1, 6, generator=g, dtype=torch.float64)
    mask = torch.arange(6) < OBSERVED
    return model, x, mask


def test_linear_latent_log_joint_is_the_exact_posterior(linear_problem):
    model, x, mask = linear_problem
    mean, cov = exact_posterior(model, x, mask)
    z = torch.randn(10, 2, dtype=torch.float64)
    exact = torch.distributions.MultivariateNormal(mean, cov).log_prob(z)
    with torch.no_grad():
        diff = LatentPosterior(model, x, mask).log_prob(z) - exact  # constant: log p(x_obs)
        torch.testing.assert_close(diff, diff[:1].expand(10))
        full = LatentPosterior(model, x, torch.ones(6, dtype=torch.bool)).log_prob(z) - exact
    assert full.std() > 1e-3  # observing the hidden entries too changes the posterior
    # one datum per chain: x_obs [C, *data_shape]
    pair = LatentPosterior(model, torch.cat([x, x + 1.0]), mask)
    with torch.no_grad():
        separate = [
            LatentPosterior(model, x + s, mask).log_prob(z[i : i + 1])
            for i, s in enumerate((0.0, 1.0))
        ]
        torch.testing.assert_close(pair.log_prob(z[:2]), torch.cat(separate))
        with pytest.raises(ValueError, match="one per chain"):
            pair.log_prob(z[:3])


def moments_within_mcse(draws: torch.Tensor, mean: torch.Tensor, cov: torch.Tensor) -> bool:
    """Posterior mean and sd of every coordinate within TOL MCSE of the exact ones."""
    mean_err = (draws.mean((0, 1)) - mean).abs() / mcse_mean(draws)
    sd_err = (draws.std((0, 1)) - cov.diagonal().sqrt()).abs() / mcse_sd(draws)
    return bool((mean_err < TOL).all() and (sd_err < TOL).all())


def run_hmc(model, x_obs, mask, seed=0):
    z0 = torch.randn(32, 2, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    target = LatentPosterior(model, x_obs, mask)
    hmc = build("hmc", num_steps=5)
    return sample(target, hmc, z0, 300, num_warmup=200, seed=seed, progress=False).samples


@pytest.mark.slow  # ~6 s; the fast tier samples the same posterior in the completion test
def test_linear_hmc_moments_match_the_exact_posterior(linear_problem):
    model, x, mask = linear_problem
    mean, cov = exact_posterior(model, x, mask)
    assert moments_within_mcse(run_hmc(model, x, mask), mean, cov)
    # negative controls: observing the hidden entries (set off-model), or a wrong x_obs
    x_off = torch.where(mask, x, x + 3.0)
    assert not moments_within_mcse(run_hmc(model, x_off, torch.ones_like(mask)), mean, cov)
    assert not moments_within_mcse(run_hmc(model, torch.where(mask, x + 1.0, x), mask), mean, cov)
    assert no_grads(model)


def completion_z_scores(model, x_obs, x_truth, mask, sampler, n=200) -> torch.Tensor:
    """z-scores of the completions' hidden-coordinate means against the exact predictive
    W_h E[z | x_truth] + b_h (completions are decoder means W_h z + b_h)."""
    out = model.complete(
        x_obs,
        mask,
        n,
        sampler=build(sampler),
        num_samples=20,
        num_warmup=150,
        generator=torch.Generator().manual_seed(0),
    )
    assert torch.equal(out[:, mask], x_obs[:, mask].expand(n, -1))
    mean, cov = exact_posterior(model, x_truth, mask)
    w, b = model.decoder.net[0].weight[~mask], model.decoder.net[0].bias[~mask]
    sd = (w @ cov @ w.T).diagonal().sqrt()
    return (out[:, ~mask].mean(0) - (w @ mean + b)) / (sd / math.sqrt(n))


@pytest.mark.parametrize("sampler", ["hmc", "mala", "mh"])
def test_linear_completion_matches_the_exact_predictive(linear_problem, sampler):
    model, x, mask = linear_problem
    assert (completion_z_scores(model, x, x, mask, sampler).abs() < TOL).all()
    wrong = torch.where(mask, x + 1.0, x)
    assert not (completion_z_scores(model, wrong, x, mask, sampler).abs() < TOL).all()
    assert no_grads(model)


# --- masks and errors ------------------------------------------------------------------------


def test_half_mask():
    bottom = half_mask(SHAPE)
    assert bottom.shape == SHAPE and bottom.dtype == torch.bool
    assert bottom[0, :4].all() and not bottom[0, 4:].any()
    right = half_mask(SHAPE, "right")
    assert right[0, :, :4].all() and not right[0, :, 4:].any()
    assert torch.equal(half_mask(SHAPE, "top"), ~bottom)
    assert torch.equal(half_mask(SHAPE, "left"), ~right)
    assert half_mask((5,), "right").tolist() == [True] * 3 + [False] * 2


@pytest.mark.parametrize(
    ("build_it", "error", "match"),
    [
        (lambda: make(VAE, likelihood="poisson"), ValueError, "likelihood"),
        (lambda: make(VAE, decoder_scale="diag"), ValueError, "decoder_scale"),
        (lambda: make(VAE, beta=0.0), ValueError, "beta"),
        (lambda: make(VAE, latent_dim=0), ValueError, "latent_dim"),
        (lambda: make(VAE, eval_iwae_samples=-1), ValueError, "eval_iwae_samples"),
        (lambda: make(VAE, num_levels=1), ValueError, "num_levels"),
        (lambda: make(VAE, likelihood="gaussian", data_range=(1.0, 0.0)), ValueError, "low < high"),
        (lambda: make(VAE, data_range=None), ValueError, "bernoulli"),
        (lambda: make(HVAE, latent_dims=[]), ValueError, "latent_dims"),
        (lambda: make(HVAE, latent_dims=[4, 0]), ValueError, "latent_dims"),
        (lambda: MLPEncoder(SHAPE, latent_dim=2, hidden_dim=0), ValueError, "hidden_dim"),
        (lambda: make(VAE).loss(torch.rand(2, 64)), ValueError, r"\[B, 1, 8, 8\]"),
        (
            lambda: make(VAE, likelihood="gaussian").bits_per_dim(torch.zeros(2)),
            ValueError,
            "num_levels",
        ),
        (
            lambda: LatentPosterior(make(VAE), torch.rand(1, *SHAPE), torch.ones(SHAPE)),
            TypeError,
            "mask",
        ),
        (
            lambda: LatentPosterior(make(VAE), torch.rand(1, 64), half_mask(SHAPE)),
            ValueError,
            "x_obs",
        ),
        (
            lambda: LatentPosterior(
                make(VAE), torch.rand(1, *SHAPE), torch.ones(1, 1, 8, dtype=torch.bool)
            ),
            ValueError,
            "mask",
        ),
        (
            lambda: LatentPosterior(object(), torch.rand(1, 2), torch.ones(1, 2)),
            TypeError,
            "latent_log_joint",
        ),
        (
            lambda: make(VAE).complete(torch.rand(1, *SHAPE), half_mask(SHAPE), 2),
            ValueError,
            "sampler",
        ),
        (
            lambda: make(VAE).complete(
                torch.rand(1, *SHAPE), half_mask(SHAPE), 0, sampler=build("mh")
            ),
            ValueError,
            "num_completions",
        ),
        (lambda: half_mask(SHAPE, "middle"), ValueError, "which"),
    ],
)
def test_bad_options_raise(build_it, error, match):
    with pytest.raises(error, match=match):
        build_it()


def test_docs_example_runs():
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "vae.md").read_text(), flags=re.S)
    assert blocks
    for block in blocks:
        exec(compile(block, "docs/vae.md", "exec"), {})
