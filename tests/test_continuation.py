"""Chains that continue (DESIGN.md, "Samplers"): ``sample(target, None, chains, n)`` goes on
from every chain's final state and the random stream, so split runs equal a whole run bit for
bit — for every registry sampler, from ``Chains``, from its ``checkpoint()`` and from a saved
file, on the CPU (and CUDA when present)."""

from __future__ import annotations

import pytest
import torch

import genmcmc
from genmcmc.samplers import HMC, MALA, MH, SAMPLERS, Chains, Checkpoint, build, sample
from genmcmc.targets import Gaussian

f64 = torch.float64
CUDA = torch.cuda.is_available()

# One configuration per sampler (two for annealed Langevin, for HMC's jitter / dense metric and
# for compose's orders).
SPECS = {
    "mh": ("mh", {"scale": 0.5}),
    "ula": ("ula", {"step_size": 0.05}),
    "mala": ("mala", {"step_size": 0.1}),
    "mala_dense": ("mala", {"step_size": 0.1, "metric": "dense"}),
    "annealed_tempered": (
        "annealed_langevin",
        {"step_size": 0.05, "num_levels": 3, "steps_per_level": 4, "initial_temperature": 4.0},
    ),
    "annealed_noise": (
        "annealed_langevin",
        {
            "step_size": 0.01,
            "num_levels": 3,
            "steps_per_level": 4,
            "sigma_max": 1.0,
            "sigma_min": 0.1,
        },
    ),
    "hmc": ("hmc", {"step_size": 0.3, "num_steps": 4}),
    "hmc_jitter_per_chain": (
        "hmc",
        {"step_size": 0.3, "num_steps": 4, "jitter_num_steps": True, "per_chain_step_size": True},
    ),
    "hmc_dense": ("hmc", {"step_size": 0.3, "num_steps": 4, "metric": "dense"}),
    "nuts": ("nuts", {"step_size": 0.3, "max_tree_depth": 5}),
    "chees": ("chees", {"step_size": 0.3}),
    "compose_random": ("compose", {"kernels": (MH(scale=0.5), MALA(step_size=0.1))}),
    "compose_cycle": (
        "compose",
        {"kernels": (MH(scale=0.5), MALA(step_size=0.1), HMC(num_steps=4)), "order": "cycle"},
    ),
}
WARMUP, DRAWS = 30, 12  # 30 warm-up steps: Stan's windows (4 / 23 / 3) and every adaptation


class Noised(Gaussian):
    """A correlated Gaussian that also answers ``score(x, sigma)`` (noise-conditional mode)."""

    def score(self, x, *sigma):
        if not sigma:
            return super().score(x)
        return -(x - self.mean.to(x)) / (1.0 + sigma[0][:, None] ** 2)


def target() -> Noised:
    return Noised(torch.tensor([0.5, -1.0], dtype=f64), torch.tensor([[1.0, 0.6], [0.6, 2.0]]))


def x0(device="cpu") -> torch.Tensor:
    return torch.randn(6, 2, generator=torch.Generator().manual_seed(3), dtype=f64).to(device)


def make(key: str):
    name, params = SPECS[key]
    return build(name, **params)


def run(key, device="cpu", draws=2 * DRAWS, thin=1) -> Chains:
    return sample(
        target(), make(key), x0(device), draws, num_warmup=WARMUP, thin=thin, seed=5, progress=False
    )


def assert_same(whole: Chains, parts: list[Chains]) -> None:
    torch.testing.assert_close(torch.cat([p.samples for p in parts]), whole.samples, rtol=0, atol=0)
    assert sorted(whole.info) == sorted(parts[0].info)
    for key, value in whole.info.items():
        assert torch.equal(torch.cat([p.info[key] for p in parts]), value), key
    for a, b in zip(whole.state, parts[-1].state, strict=True):
        assert torch.equal(a, b) if isinstance(a, torch.Tensor) else a == b
    assert torch.equal(whole.generator_state, parts[-1].generator_state)


def test_every_sampler_is_covered():
    assert {name for name, _ in SPECS.values()} == set(SAMPLERS)


@pytest.mark.parametrize("key", list(SPECS))
def test_split_runs_equal_the_whole_run(key):
    """warm-up + 12 draws, then 12 more from the Chains (the frozen adapted sampler and the
    stream continue), equal warm-up + 24 draws; so does continuing from ``checkpoint()``."""
    whole = run(key)
    first = run(key, draws=DRAWS)
    assert first.state is not None
    for name, value in whole.params.items():  # the same frozen adapted sampler
        same = first.params[name]
        assert torch.equal(value, same) if isinstance(value, torch.Tensor) else value == same
    second = sample(target(), None, first, DRAWS, progress=False)
    assert_same(whole, [first, second])
    assert second.num_warmup == 0 and second.sampler is first.sampler
    from_checkpoint = sample(target(), None, first.checkpoint(), DRAWS, progress=False)
    assert_same(whole, [first, from_checkpoint])
    # Negative control: a fresh seed is another stream, not the continuation.
    other = sample(target(), None, first, DRAWS, seed=99, progress=False)
    assert not torch.equal(other.samples, second.samples)


@pytest.mark.parametrize("key", ["mh", "nuts", "annealed_tempered"])
def test_three_parts_with_thinning(key):
    whole = run(key, draws=6, thin=2)
    parts = [run(key, draws=2, thin=2)]
    for _ in range(2):
        parts.append(sample(target(), None, parts[-1], 2, thin=2, progress=False))
    assert_same(whole, parts)


@pytest.mark.parametrize("key", ["hmc", "nuts", "chees", "mala_dense"])
def test_continue_from_a_saved_file(key, tmp_path):
    """``torch.save`` of ``Chains`` or of its checkpoint, loaded in a fresh object graph."""
    whole = run(key)
    first = run(key, draws=DRAWS)
    torch.save(first, tmp_path / "chains.pt")
    torch.save(first.checkpoint(), tmp_path / "checkpoint.pt")
    for name in ("chains.pt", "checkpoint.pt"):
        loaded = torch.load(tmp_path / name, weights_only=False)
        assert isinstance(loaded, Chains | Checkpoint)
        assert_same(whole, [first, sample(target(), None, loaded, DRAWS, progress=False)])


def test_continuing_with_another_step_size_or_class():
    """Another sampler of the same class continues the states (PC does this); another class
    cannot read them."""
    first = run("mala", draws=3)
    smaller = first.sampler.replace(step_size=1e-6)
    moved = sample(target(), smaller, first, 3, progress=False)
    assert (moved.samples[-1] - first.state.position).abs().max() < 1e-2
    with pytest.raises(TypeError, match="cannot continue a 'mala' run with a 'hmc' sampler"):
        sample(target(), build("hmc"), first, 3, progress=False)
    with pytest.raises(TypeError, match="build"):
        sample(target(), "mala", first, 3, progress=False)


def test_continuing_with_warmup_adapts_again():
    first = run("hmc", draws=2)
    again = sample(target(), None, first, 4, num_warmup=30, progress=False)
    assert again.num_warmup == 30 and again.samples.shape == (4, 6, 2)
    assert again.sampler.step_size != first.sampler.step_size


def test_chains_without_state_cannot_continue():
    chains = run("mh", draws=2)
    stateless = Chains(chains.samples, chains.info, chains.sampler, 0, 1, 0.0, 0, 2)
    with pytest.raises(ValueError, match="no final state"):
        sample(target(), None, stateless, 2, progress=False)
    with pytest.raises(ValueError, match="no final state"):
        stateless.checkpoint()


@pytest.mark.skipif(not CUDA, reason="CUDA is not available")
@pytest.mark.parametrize("key", list(SPECS))
def test_split_runs_equal_the_whole_run_on_cuda(key):
    whole = run(key, "cuda")
    first = run(key, "cuda", draws=DRAWS)
    second = genmcmc.sample(target(), None, first, DRAWS, progress=False)
    assert second.samples.device.type == "cuda"
    assert_same(whole, [first, second])
