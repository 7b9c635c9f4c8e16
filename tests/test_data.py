"""genmcmc.data: toy samplers, DataModules, value conventions, loaders on real-format files."""

from __future__ import annotations

import math
import os
import pickle
import re
from pathlib import Path

import lightning as L
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from genmcmc.data import (
    TOYS,
    CIFAR10DataModule,
    DigitsDataModule,
    EpochSampler,
    FashionMNISTDataModule,
    MNISTDataModule,
    ToyDataModule,
    load_digits,
)
from genmcmc.data.base import levels_to_values

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs" / "data"
Z = 4.0  # tolerance in Monte Carlo standard errors


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def collect(loader) -> torch.Tensor:
    return torch.cat(list(loader))


def splits(dm) -> list[torch.Tensor]:
    """The train, val and test sets as the loaders yield them (train in epoch 0's order)."""
    return [collect(f()) for f in (dm.train_dataloader, dm.val_dataloader, dm.test_dataloader)]


# -- 2-D toys ----------------------------------------------------------------------------------

# Exact means: E over the generative process (two_moons: ½[(0, 2/π) + (1, ½ - 2/π)]·2 + (-1,
# -0.2); swiss_roll: E[t cos t, t sin t]/5 for t ~ U[1.5π, 4.5π]; the others are symmetric).
MEANS = {
    "eight_gaussians": (0.0, 0.0),
    "two_moons": (0.0, 0.3),
    "swiss_roll": (0.4, 2 / (15 * math.pi)),
    "checkerboard": (0.0, 0.0),
    "pinwheel": (0.0, 0.0),
    "rings": (0.0, 0.0),
}


def means_ok(x: torch.Tensor, mean: tuple[float, float]) -> bool:
    se = x.std(0) / math.sqrt(len(x))
    return bool(((x.mean(0) - torch.tensor(mean)).abs() < Z * se).all())


def weights_ok(labels: torch.Tensor, num_classes: int) -> bool:
    """Every class count within Z binomial standard errors of an equal split."""
    n, p = len(labels), 1 / num_classes
    counts = torch.bincount(labels, minlength=num_classes).double()
    return bool(((counts - n * p).abs() < Z * math.sqrt(n * p * (1 - p))).all())


@pytest.mark.parametrize("name", sorted(TOYS))
def test_toy_shape_determinism_and_range(name):
    x = TOYS[name](2000, gen(0))
    assert x.shape == (2000, 2) and x.dtype == torch.float32 and torch.isfinite(x).all()
    assert torch.equal(x, TOYS[name](2000, gen(0)))
    assert not torch.allclose(x, TOYS[name](2000, gen(1)))
    assert (x.abs() <= 4).float().mean() > 0.995
    assert TOYS[name](0, gen(0)).shape == (0, 2)


@pytest.mark.parametrize("name", sorted(TOYS))
def test_toy_means(name):
    x = TOYS[name](20000, gen(1))
    assert means_ok(x, MEANS[name])
    assert not means_ok(x + 0.1, MEANS[name])  # negative control: a shifted set fails


def test_eight_gaussians_modes():
    x = TOYS["eight_gaussians"](16000, gen(2))
    angles = torch.arange(8) * (math.pi / 4)
    centers = 2 * math.sqrt(2) * torch.stack([angles.cos(), angles.sin()], 1)
    mode = torch.cdist(x, centers).argmin(1)
    assert weights_ok(mode, 8)
    residual = x - centers[mode]  # per-coordinate std 0.5/√2, SE ≈ σ/√(2n)
    sigma = 0.5 / math.sqrt(2)
    assert ((residual.std(0) - sigma).abs() < Z * sigma / math.sqrt(2 * len(x))).all()
    # negative control: dropping a third of mode 0 must fail the weight check
    keep = ~((mode == 0) & (torch.arange(len(x)) % 3 == 0))
    assert not weights_ok(mode[keep], 8)


def test_rings_and_checkerboard_structure():
    x = TOYS["rings"](16000, gen(3))
    ring = ((x.norm(dim=1) / 0.75).round() - 1).long()
    assert ring.min() == 0 and ring.max() == 3 and weights_ok(ring, 4)
    assert not weights_ok(ring[ring != 3], 4)  # negative control
    x = TOYS["checkerboard"](16000, gen(4))
    col, row = torch.floor(x[:, 0] / 2).long() + 2, torch.floor(x[:, 1] / 2).long() + 2
    assert ((col + row) % 2 == 0).all()  # only the "black" squares
    square = 4 * row + col  # 8 of the 16 squares, equally likely
    label = torch.unique(square, return_inverse=True)[1]
    assert weights_ok(label, 8) and not weights_ok(label[label != 0], 8)


def test_toy_datamodule():
    dm = ToyDataModule("two_moons", num_train=300, num_val=50, num_test=70, batch_size=64)
    assert (dm.shape, dm.num_levels, dm.data_range, dm.num_train) == ((2,), None, None, 300)
    dm.setup()
    train, val, test = splits(dm)
    assert (len(train), len(val), len(test)) == (300, 50, 70)
    assert train.dtype == torch.float32 and next(iter(dm.train_dataloader())).shape == (64, 2)
    assert torch.equal(collect(dm.val_dataloader()), val)  # eval loaders are not shuffled
    assert not torch.equal(train[:50], val)  # independent generators per split
    sort = lambda t: t[t[:, 0].argsort()]  # noqa: E731
    other = ToyDataModule("two_moons", num_train=300, num_val=50, num_test=70, batch_size=64)
    other.setup()
    assert torch.equal(sort(train), sort(collect(other.train_dataloader())))
    reseeded = ToyDataModule("two_moons", num_train=300, num_val=50, num_test=70, seed=1)
    reseeded.setup()
    assert not torch.allclose(sort(train), sort(collect(reseeded.train_dataloader())))
    assert torch.equal(dm.sample(10, gen(5)), TOYS["two_moons"](10, gen(5)))


# -- digits ------------------------------------------------------------------------------------


@pytest.mark.parametrize("data_range", [(-1.0, 1.0), (0.0, 1.0)])
def test_digits_values(data_range):
    low, high = data_range
    dm = DigitsDataModule(batch_size=500, data_range=list(data_range))
    assert (dm.shape, dm.num_levels, dm.data_range) == ((1, 8, 8), 17, data_range)
    assert dm.num_train == 1437
    dm.setup()
    for x, size in zip(splits(dm), (1437, 180, 180), strict=True):
        assert x.shape == (size, 1, 8, 8) and x.dtype == torch.float32
        k = (x - low) / (high - low) * 16  # y = k / 16
        assert torch.allclose(k, k.round(), atol=1e-4)
        assert x.min() == low and x.max() == high


def uniform_mean_ok(u: torch.Tensor) -> bool:
    return abs(u.mean().item() - 0.5) < Z * math.sqrt(1 / 12 / u.numel())


def test_digits_dequantized():
    dm = DigitsDataModule(batch_size=100, data_range=(0.0, 1.0), dequantize=True, seed=3)
    dm.setup()
    levels = load_digits("train")[0].float()
    order = torch.randperm(1437, generator=gen(3))  # EpochSampler(1437, seed=3), epoch 0
    first, second = collect(dm.train_dataloader()), collect(dm.train_dataloader())
    for x in (first, second):
        u = 17 * x - levels[order]  # y = (k + u) / 17, u ~ U[0, 1)
        assert u.min() >= -1e-5 and u.max() <= 1 + 1e-5
        assert uniform_mean_ok(u) and not uniform_mean_ok(0.98 * u)  # negative control
    assert not torch.equal(first, second)  # fresh noise per batch
    val = collect(dm.val_dataloader())
    assert torch.equal(val, collect(dm.val_dataloader()))  # fixed noise for val
    other = DigitsDataModule(data_range=(0.0, 1.0), dequantize=True, seed=4)
    other.setup()
    assert torch.equal(val, collect(other.val_dataloader()))  # independent of the seed
    u = 17 * val - load_digits("val")[0].float()
    assert u.min() >= -1e-5 and u.max() <= 1 + 1e-5


# -- EpochSampler ------------------------------------------------------------------------------


def test_epoch_sampler():
    sampler = EpochSampler(50, seed=7)
    epoch0 = list(sampler)
    assert len(sampler) == 50 and sorted(epoch0) == list(range(50)) and list(sampler) == epoch0
    sampler.set_epoch(3)
    assert list(sampler) == torch.randperm(50, generator=gen(10)).tolist() != epoch0
    resumed = EpochSampler(50, seed=7)  # a resumed run sets the epoch it restarts at
    resumed.set_epoch(3)
    assert list(resumed) == list(sampler)


def test_lightning_sets_the_epoch():
    """Trainer.fit calls set_epoch, so each epoch's batches follow seed + epoch."""

    class Recorder(L.LightningModule):
        def __init__(self):
            super().__init__()
            self.weight = torch.nn.Parameter(torch.zeros(()))
            self.batches: list[torch.Tensor] = []

        def training_step(self, batch, batch_idx):
            self.batches.append(batch)
            return self.weight * batch.sum()

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.0)

    dm = ToyDataModule("rings", num_train=32, num_val=8, num_test=8, batch_size=32, seed=5)
    model = Recorder()
    trainer = L.Trainer(
        max_epochs=2,
        accelerator="cpu",
        logger=False,
        limit_val_batches=0,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    trainer.fit(model, datamodule=dm)
    data = dm._split("train")
    expected = [data[torch.randperm(32, generator=gen(5 + epoch))] for epoch in (0, 1)]
    assert len(model.batches) == 2
    assert all(torch.equal(b, e) for b, e in zip(model.batches, expected, strict=True))


# -- torchvision sets on tiny files in the real formats ----------------------------------------


def mnist_levels(num: int, offset: int) -> torch.Tensor:
    """Image i has pixel p = (20 i + offset + p) mod 256, so x[0, 0, 0] identifies it."""
    index = torch.arange(num)[:, None] * 20 + offset + torch.arange(784)
    return (index % 256).to(torch.uint8).reshape(num, 28, 28)


def write_idx(path: Path, magic: int, array: torch.Tensor) -> None:
    header = magic.to_bytes(4, "big") + b"".join(d.to_bytes(4, "big") for d in array.shape)
    path.write_bytes(header + array.numpy().tobytes())


def write_mnist(root: Path, folder: str, num_train: int = 12, num_test: int = 6) -> None:
    raw = root / folder / "raw"
    raw.mkdir(parents=True)
    for prefix, num, offset in (("train", num_train, 0), ("t10k", num_test, 7)):
        write_idx(raw / f"{prefix}-images-idx3-ubyte", 2051, mnist_levels(num, offset))
        write_idx(raw / f"{prefix}-labels-idx1-ubyte", 2049, torch.zeros(num, dtype=torch.uint8))


@pytest.mark.parametrize(
    "cls, folder", [(MNISTDataModule, "MNIST"), (FashionMNISTDataModule, "FashionMNIST")]
)
def test_mnist_like_from_idx_files(tmp_path, cls, folder):
    write_mnist(tmp_path, folder)
    dm = cls(root=str(tmp_path), batch_size=5, val_size=4)
    assert (dm.shape, dm.num_levels, dm.data_range) == ((1, 28, 28), 256, (-1.0, 1.0))
    dm.setup()
    assert dm.num_train == 8 and [len(b) for b in dm.train_dataloader()] == [5, 3]
    train, val, test = splits(dm)
    ids = lambda x: ((x[:, 0, 0, 0] + 1) / 2 * 255).round().long()  # noqa: E731
    assert sorted((ids(train) // 20).tolist() + (ids(val) // 20).tolist()) == list(range(12))
    assert torch.equal(ids(test), (torch.arange(6) * 20 + 7) % 256)
    expected = mnist_levels(12, 0)[ids(train) // 20].unsqueeze(1).float() / 255 * 2 - 1
    assert train.dtype == torch.float32 and torch.allclose(train, expected, atol=1e-6)

    deq = cls(root=str(tmp_path), data_range=(0.0, 1.0), dequantize=True, val_size=4)
    deq.setup()
    u = collect(deq.test_dataloader()) * 256 - mnist_levels(6, 7).unsqueeze(1).float()
    assert u.min() >= -1e-4 and u.max() <= 1 + 1e-4


def write_cifar(root: Path, per_batch: int = 2, num_test: int = 4) -> None:
    """The python pickle batches: rows of 1024 R, 1024 G, 1024 B values (row-major 32×32);
    image i has R pixel p = (i + p) mod 256, G = R + 1, B = R + 2."""
    folder = root / "cifar-10-batches-py"
    folder.mkdir()
    names = [f"data_batch_{b}" for b in range(1, 6)] + ["test_batch"]
    for b, name in enumerate(names):
        num = num_test if name == "test_batch" else per_batch
        data = cifar_levels(num, offset=100 * b).reshape(num, 3072).numpy()
        with open(folder / name, "wb") as f:
            pickle.dump({"data": data, "labels": [0] * num}, f)
    with open(folder / "batches.meta", "wb") as f:
        pickle.dump({"label_names": [f"class {c}" for c in range(10)]}, f)


def cifar_levels(num: int, offset: int) -> torch.Tensor:
    red = (torch.arange(num)[:, None] + offset + torch.arange(1024)) % 256
    return (
        torch.stack([red, red + 1, red + 2], 1)
        .remainder(256)
        .to(torch.uint8)
        .reshape(num, 3, 32, 32)
    )


def test_cifar10_from_pickle_batches(tmp_path, monkeypatch):
    import torchvision.datasets.cifar

    write_cifar(tmp_path)
    dm = CIFAR10DataModule(root=str(tmp_path), batch_size=4, val_size=3, data_range=(0, 1))
    with pytest.raises(RuntimeError, match="corrupted"):  # torchvision checks the md5 sums
        dm.setup()
    # Our files cannot match the official md5 sums: only here, check existence alone.
    monkeypatch.setattr(
        torchvision.datasets.cifar, "check_integrity", lambda fpath, md5=None: os.path.isfile(fpath)
    )
    dm.setup()
    assert (dm.shape, dm.num_levels, dm.num_train) == ((3, 32, 32), 256, 7)
    train, val, test = splits(dm)
    assert train.shape == (7, 3, 32, 32) and val.shape == (3, 3, 32, 32)
    assert torch.equal(test, cifar_levels(4, 500).float() / 255)  # CHW layout and values
    everything = torch.cat([cifar_levels(2, 100 * b) for b in range(5)]).float() / 255
    both = torch.cat([train, val])
    assert torch.equal(
        both[both[:, 0, 0, 0].argsort()], everything[everything[:, 0, 0, 0].argsort()]
    )


@pytest.mark.parametrize(
    "cls, folder",
    [
        (MNISTDataModule, "MNIST/raw"),
        (FashionMNISTDataModule, "FashionMNIST/raw"),
        (CIFAR10DataModule, "cifar-10-batches-py"),
    ],
)
def test_missing_files_error(tmp_path, cls, folder):
    dm = cls(root=str(tmp_path))
    dm.prepare_data()  # download=False: nothing is fetched
    with pytest.raises(FileNotFoundError) as error:
        dm.setup()
    message = str(error.value)
    assert str(tmp_path / folder) in message and "download" in message and folder in message


def test_val_size_larger_than_train(tmp_path):
    write_mnist(tmp_path, "MNIST")
    with pytest.raises(ValueError, match="val_size"):
        MNISTDataModule(root=str(tmp_path), val_size=12).setup()


# -- bad arguments and configs -----------------------------------------------------------------


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: ToyDataModule("moons"), "two_moons"),
        (lambda: ToyDataModule("rings", batch_size=0), "batch_size"),
        (lambda: ToyDataModule("rings", num_train=0), "num_train"),
        (lambda: ToyDataModule("rings", seed=-1), "seed"),
        (lambda: DigitsDataModule(batch_size=2.5), "batch_size"),
        (lambda: DigitsDataModule(batch_size=True), "batch_size"),
        (lambda: DigitsDataModule(data_range=(1.0, -1.0)), "data_range"),
        (lambda: DigitsDataModule(data_range=(0.0, math.inf)), "data_range"),
        (lambda: DigitsDataModule(data_range=(0.0, math.nan)), "data_range"),
        (lambda: DigitsDataModule(data_range=(0.0,)), "data_range"),
        (lambda: DigitsDataModule(data_range="01"), "data_range"),
        (lambda: DigitsDataModule(dequantize="yes"), "dequantize"),
        (lambda: DigitsDataModule(num_workers=-1), "num_workers"),
        (lambda: MNISTDataModule(val_size=0), "val_size"),
        (lambda: CIFAR10DataModule(download="no"), "download"),
        (lambda: EpochSampler(0), "num_items"),
        (lambda: TOYS["rings"](-1), "num"),
    ],
)
def test_bad_arguments(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_every_toy_has_a_config():
    assert set(TOYS) <= {p.stem for p in CONFIGS.glob("*.yaml")}


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.stem)
def test_data_config_instantiates(path):
    assert path.read_text().startswith("# ")
    dm = instantiate(OmegaConf.load(path))
    assert isinstance(dm, L.LightningDataModule)
    assert isinstance(dm.shape, tuple) and all(isinstance(d, int) for d in dm.shape)
    if isinstance(dm, ToyDataModule):
        assert dm.num_levels is None and dm.data_range is None and dm.shape == (2,)
        assert dm.sample(3, gen(0)).shape == (3, 2)
    else:
        assert dm.num_levels in (17, 256) and dm.data_range == (-1.0, 1.0)
        assert type(dm.data_range[0]) is float


def test_docs_example_runs():
    (block,) = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "data.md").read_text(), re.S)
    exec(compile(block, "docs/data.md example", "exec"), {})


def test_dequantized_values_stay_below_one():
    """(K−1+u)/K rounds to 1 in float32 when u is within 2⁻²⁰ of 1 (u ~ U[0, 1) can be
    1 − 2⁻²⁴): the values are kept in [0, 1) as documented, the others are unchanged."""
    k = torch.full((4,), 16)
    u = torch.tensor([0.0, 0.5, 1 - 2**-24, 1 - 2**-21])
    assert float(((k + u) / 17).max()) == 1.0  # what the plain formula gives
    y = levels_to_values(k, 17, (0.0, 1.0), u)
    assert float(y.max()) < 1.0
    torch.testing.assert_close(y[:2], (k[:2] + u[:2]) / 17, rtol=0, atol=0)
