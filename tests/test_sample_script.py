"""``sample.py`` end to end on tiny runs: files written, summary sane, CLI works."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import sample as sample_script  # noqa: E402
from genmcmc.render import tonemap  # noqa: E402

TINY = ["num_chains=8", "num_samples=30", "num_warmup=30", "progress=false"]
OUTPUTS = {"samples.pt", "summary.csv", "samples.png", "traces.png"}


def compose_sample(overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose(config_name="sample", overrides=overrides)


@pytest.mark.parametrize(
    "overrides",
    [
        ["sampler=hmc", "target=banana"],
        ["sampler=mh", "target=mixture"],
        ["sampler=mala", "target=gaussian", "dtype=float64"],
        ["sampler=ula", "target=funnel", "sampler.step_size=0.001"],
        ["sampler=annealed_langevin", "target=gaussian", "sampler.steps_per_level=3"],
    ],
)
def test_run_writes_draws_summary_and_plots(tmp_path, overrides):
    cfg = compose_sample(overrides + TINY)
    sample_script.run(cfg, tmp_path)
    assert OUTPUTS <= {p.name for p in tmp_path.iterdir()}
    saved = torch.load(tmp_path / "samples.pt")
    assert saved["samples"].shape == (30, 8, *instantiate(cfg.target).event_shape)
    header = (tmp_path / "summary.csv").read_text().splitlines()[0]
    assert header.split(",")[:3] == ["name", "mean", "sd"]


def test_bad_dtype_is_named(tmp_path):
    with pytest.raises(ValueError, match="float16"):
        sample_script.run(compose_sample(TINY + ["dtype=float16"]), tmp_path)


def run_cli(*overrides: str, out: Path) -> subprocess.CompletedProcess:
    """``python sample.py <overrides>`` writing into ``out``; asserts exit status 0."""
    result = subprocess.run(
        [sys.executable, "sample.py", *overrides, f"hydra.run.dir={out}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    return result


@pytest.mark.slow
def test_cli(tmp_path):
    result = run_cli("target=banana", "sampler=hmc", "sampler.step_size=0.2", *TINY, out=tmp_path)
    assert OUTPUTS <= {p.name for p in tmp_path.iterdir()}
    assert "ess_bulk" in result.stdout + result.stderr


def test_target_without_a_sampler_uses_hmc(tmp_path):
    result = sample_script.run(compose_sample(TINY), tmp_path)
    assert result["chains"].sampler.name == "hmc"


# ----------------------------------------------------------------------------- target=render

RENDER_TINY = [
    "target=render",
    "render.width=8",
    "render.height=6",
    "render.spp=4",
    "render.max_depth=3",
    "render.num_chains=64",
    "render.num_bootstrap=1024",
    "progress=false",
]
RENDER_OUTPUTS = {"image.npy", "image.pfm", "image.png", "render.json"}


def read_pfm(path: Path) -> np.ndarray:
    data = path.read_bytes()
    header, width_height, scale, rest = data.split(b"\n", 3)
    width, height = map(int, width_height.split())
    assert header == b"PF" and float(scale) < 0  # colour, little-endian
    return np.frombuffer(rest, "<f4").reshape(height, width, 3)[::-1]


@pytest.mark.parametrize("method", ["pt", "pt_mis", "pssmlt"])
def test_render_writes_hdr_and_tonemapped_images(tmp_path, method):
    cfg = compose_sample(RENDER_TINY + [f"render.method={method}", "scene=caustic"])
    result = sample_script.run(cfg, tmp_path)
    assert RENDER_OUTPUTS <= {p.name for p in tmp_path.iterdir()}
    image = np.load(tmp_path / "image.npy")
    assert image.shape == (6, 8, 3) and image.dtype == np.float64
    np.testing.assert_allclose(read_pfm(tmp_path / "image.pfm"), image, rtol=1e-6)
    np.testing.assert_array_equal(
        np.asarray(Image.open(tmp_path / "image.png")), tonemap(torch.from_numpy(image)).numpy()
    )
    stats = json.loads((tmp_path / "render.json").read_text())
    assert stats["scene"] == "caustic" and stats["method"] == method
    if method == "pssmlt":
        assert stats["mutations_per_pixel"] == 4 and 0 < stats["acceptance"] < 1
        assert result["stats"]["num_mutations"] == 64 * 3  # ceil(8·6·4 / 64) steps
    else:
        assert stats["paths_per_pixel"] == 4


def test_render_pssmlt_proposal_from_the_config(tmp_path, monkeypatch):
    """An mh config without a proposal gets Kelemen's mixture built from render.*."""
    from genmcmc.render import pssmlt

    seen = {}
    real = pssmlt.pssmlt_sampler

    def spy(*args, **kwargs):
        seen["sampler"] = real(*args, **kwargs)
        return seen["sampler"]

    monkeypatch.setattr(pssmlt, "pssmlt_sampler", spy)
    overrides = ["render.method=pssmlt", "render.small_step=gaussian", "render.sigma=0.02"]
    sample_script.run(compose_sample(RENDER_TINY + overrides + ["sampler=mh"]), tmp_path)
    proposal = seen["sampler"].proposal
    assert proposal.probs == [0.3, 0.7] and proposal.proposals[1].scale == 0.02
    assert proposal.proposals[0].distribution.event_shape == (2 + 5 * 3,)  # pt_mis, depth 3


@pytest.mark.parametrize(
    "overrides, error, match",
    [
        (["render.method=bdpt"], ValueError, "render.method must be one of"),
        (["render.dtype=float16"], ValueError, "render.dtype must be one of"),
        (["render.method=pt", "sampler=mh"], ValueError, "no Markov chain"),
        (["render.method=pssmlt", "sampler=hmc"], ValueError, "needs wrap=True"),
        (["render.method=pssmlt", "sampler=nuts"], TypeError, "mh, mala or hmc"),
        (["render.method=pssmlt", "render.mutation=langevin"], ValueError, "mutation"),
        (["render.small_step=lazy"], ValueError, "small_step must be one of"),
    ],
)
def test_render_bad_options_are_named(tmp_path, overrides, error, match):
    with pytest.raises(error, match=match):
        sample_script.run(compose_sample(RENDER_TINY + overrides), tmp_path)


def test_render_time_limit(tmp_path):
    cfg = compose_sample(
        RENDER_TINY + ["render.method=pt", "render.spp=100000", "render.time_limit_s=0.5"]
    )
    stats = sample_script.run(cfg, tmp_path)["stats"]
    assert 1 <= stats["paths_per_pixel"] < 100000


@pytest.mark.slow
def test_render_cli(tmp_path):
    overrides = ["scene=furnace", "sampler=mh", "render.method=pssmlt", "render.spp=64"]
    run_cli(*RENDER_TINY, *overrides, out=tmp_path)
    assert RENDER_OUTPUTS <= {p.name for p in tmp_path.iterdir()}
    image = np.load(tmp_path / "image.npy")
    assert abs(image.mean() / (1 - 0.5**4) - 1) < 0.02  # the furnace's radiance at depth 3


# ----------------------------------------------------------------------------- modes
@pytest.mark.parametrize(
    "overrides, match",
    [
        (["mode=inpaint"], "mode=inpaint samples a trained model: give ckpt_path"),
        (["mode=render"], "mode=render needs the renderer's config: target=render"),
        (["diffusion_sampler=ddim"], "mode=target runs a registry MCMC sampler"),
        (["mode=draw"], "mode must be one of"),
    ],
)
def test_a_mode_without_what_it_needs_is_named(tmp_path, overrides, match):
    with pytest.raises(ValueError, match=match):
        sample_script.run(compose_sample(TINY + overrides), tmp_path)


def test_modes_are_inferred_and_take_their_defaults():
    cfg = compose_sample(["num_samples=5"])
    assert sample_script.settings(cfg, "target") == {
        "num_chains": 256,
        "num_samples": 5,
        "num_warmup": 1000,
    }
    assert sample_script.settings(cfg, "inpaint").num_chains == 7
    assert sample_script.settings(compose_sample([]), "generate").num_samples == 64


def test_inpaint_mode_completes_every_input_in_one_grid(tmp_path):
    """A VAE checkpoint, then mode=inpaint with its defaults (7 completions per input)."""
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(
            config_name="train",
            overrides=[
                "experiment=vae_digits",
                "trainer.max_steps=2",
                "+trainer.limit_val_batches=1",
                "trainer.enable_progress_bar=false",
                "logger=none",
                "validate_at_end=false",
                "num_grid_samples=4",
                f"output_dir={tmp_path / 'train'}",
            ],
        )
    import train as train_script

    train_script.train(cfg)
    cfg = compose_sample(
        [
            f"ckpt_path={tmp_path / 'train' / 'checkpoints' / 'last.ckpt'}",
            "mode=inpaint",
            "sampler=mala",
            "num_warmup=5",
            "num_samples=3",
            "inpaint.num_inputs=2",
            "progress=false",
        ]
    )
    out = sample_script.run(cfg, tmp_path)
    assert out["grid"].shape == (2 * 8, 1, 8, 8)
    assert (tmp_path / "inpaint.png").is_file()
    # a row per input: the input, then its 7 completions, 8x8 tiles enlarged to 32 (+2 padding)
    assert Image.open(tmp_path / "inpaint.png").size == (8 * 34 + 2, 2 * 34 + 2)
