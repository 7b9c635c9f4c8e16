"""benchmarks/loops.py's cross-check: the package's ancestral and DDIM loops draw the same
samples as diffusers' DDPMScheduler / DDIMScheduler loops around the same network from the
same generator (skipped without diffusers, of the ``bench`` extra)."""

from __future__ import annotations

import importlib.util
import sys
from functools import partial
from pathlib import Path

import pytest
import torch

from genmcmc.models.ddpm import DDPM, NoiseSchedule
from genmcmc.models.diffusion_samplers import DDIM, Ancestral
from genmcmc.models.nets import MLP

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.fixture(scope="module")
def loops():
    pytest.importorskip("diffusers")
    sys.path.insert(0, str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location("bench_loops", BENCHMARKS / "loops.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    yield module
    sys.path.remove(str(BENCHMARKS))


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    net = partial(MLP, hidden_dim=32, num_layers=2, time_scale=1.0)
    schedule = NoiseSchedule(kind="linear", num_timesteps=40, beta_start=1e-3, beta_end=0.2)
    return DDPM((2,), net, schedule=schedule, data_range=(-1.0, 1.0)).eval()


def test_ancestral_equals_diffusers_ddpm_scheduler(loops, model):
    ddpm, _ = loops.diffusers_schedulers(model)
    theirs = loops.diffusers_loop(model, ddpm, model.num_timesteps, 64, seed=3)
    ours = loops.package_loop(model, Ancestral(), 64, seed=3)
    torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=0)
    other_seed = loops.package_loop(model, Ancestral(), 64, seed=4)
    assert (other_seed - theirs).abs().max() > 0.1  # the check can fail


def test_ddim_equals_diffusers_ddim_scheduler_on_its_steps(loops, model):
    _, ddim = loops.diffusers_schedulers(model)
    ddim.set_timesteps(10)
    trailing = torch.cat([ddim.timesteps.float(), torch.tensor([-1.0])])
    theirs = loops.diffusers_loop(model, ddim, 10, 64, seed=3, eta=0.0)
    model.sampling_times = lambda n: trailing
    try:
        ours = loops.package_loop(model, DDIM(num_steps=10), 64, seed=3)
    finally:
        del model.sampling_times
    torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=0)
    default_steps = loops.package_loop(model, DDIM(num_steps=10), 64, seed=3)
    assert (default_steps - theirs).abs().max() > 1e-3  # its own spacing differs
