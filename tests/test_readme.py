"""The README's Python examples run as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
from scipy import stats

from genmcmc.samplers import SAMPLERS

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
STREAMING = next(i for i, block in enumerate(BLOCKS) if "callback=accumulate" in block)
# Both coordinates of the 128-chain mean, two-sided: a false alarm probability of 1e-4.
STREAMING_Z = stats.t.isf(1e-4 / 4, df=127)  # ≈ 4.2


def run(index: int) -> dict:
    namespace: dict = {}
    exec(compile(BLOCKS[index], f"README.md example {index}", "exec"), namespace)
    return namespace


def streaming_z(namespace: dict) -> torch.Tensor:
    """The streaming example's running mean minus Banana's exact mean, in MCSE ``[2]``. After
    warm-up the chains run independently (the adapted, frozen sampler is shared), so their
    means are about i.i.d. and ``z`` is ``t`` with 127 degrees of freedom; a start (5, 5)
    that warm-up did not forget would be a bias of many MCSE."""
    return (namespace["mean"] - namespace["target"].mean) / namespace["mcse"]


def test_readme_has_examples():
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_example_runs(index):
    namespace = run(index)
    if "mcse" in namespace:  # the streaming example: its running mean is the exact 0
        z = streaming_z(namespace)
        assert z.abs().max() < STREAMING_Z, z
    if "result" in namespace:  # PSSMLT in the furnace: radiance 1 (up to 1 − 0.5^17)
        assert abs(namespace["result"].image.mean().item() - 1) < 0.03


def test_streaming_example_negative_control(monkeypatch):
    """An HMC that computes every transition and keeps the old state: the chains never leave
    (5, 5), so the mean is off by 5 with no spread between chains and the same check fails."""
    hmc = SAMPLERS["hmc"]
    step = hmc.step

    def frozen(self, state, target, generator):
        return state, step(self, state, target, generator)[1]  # the info, not the new state

    monkeypatch.setattr(hmc, "step", frozen)
    namespace = run(STREAMING)
    assert torch.equal(namespace["mean"], torch.full((2,), 5.0))
    z = streaming_z(namespace)
    assert z.abs().min() > STREAMING_Z, z
