"""Sample-quality and likelihood metrics: MMD, bits/dim, and a Fréchet distance for digits.

- :func:`mmd`: squared maximum mean discrepancy with a sum of RBF kernels, unbiased
  (Gretton et al. 2012, https://jmlr.org/papers/v13/gretton12a.html), for any event shape.
- :func:`bits_per_dim`: a continuous density on dequantised data as bits per dimension of the
  discrete data (Theis, van den Oord & Bethge 2016, https://arxiv.org/abs/1511.01844).
- :func:`exact_2d`: the normalised NLL and KL(data ‖ model) of an unnormalised 2-D density,
  whose partition function a grid quadrature computes (for EBMs on the 2-D toys).
- :func:`frechet_distance` and :func:`digits_frechet_distance`: the FID formula (Heusel et al.
  2017, https://arxiv.org/abs/1706.08500) on the features of a small CNN trained on the 8×8
  digits, instead of Inception features (which mean nothing for 8×8 images).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

import torch
from torch import Tensor, nn

from genmcmc.data.digits import DIGITS_LEVELS, DIGITS_SPLITS, load_digits
from genmcmc.io import atomic_save
from genmcmc.validation import check_choice, check_count, check_data_range

__all__ = [
    "BANDWIDTH_SCALES",
    "mmd",
    "median_distance",
    "bits_per_dim",
    "exact_2d",
    "grid_2d",
    "frechet_distance",
    "DigitsClassifier",
    "digits_classifier",
    "digits_features",
    "digits_frechet_distance",
    "classifier_cache_path",
]

# --- MMD -----------------------------------------------------------------------------------

BANDWIDTH_SCALES = (0.25, 0.5, 1.0, 2.0, 4.0)  # × the median distance: a multi-scale RBF sum
MEDIAN_POINTS = 2000  # the median heuristic looks at (evenly spaced) pooled points, at most
CHUNK_ELEMENTS = 2**22  # entries of one block of the kernel matrix (16 MiB in float32)


def _flatten_pair(x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
    for name, v in (("x", x), ("y", y)):
        if not isinstance(v, Tensor):
            raise TypeError(f"mmd: {name} must be a torch.Tensor; got {type(v).__name__}")
        if v.dim() < 2 or len(v) < 2:
            raise ValueError(
                f"mmd: {name} must be [N, *event] with N >= 2 samples; got shape {tuple(v.shape)}"
            )
        if not bool(torch.isfinite(v).all()):
            raise ValueError(f"mmd: {name} contains NaN or inf")
    if x.device != y.device:
        raise ValueError(f"mmd: x and y must be on one device; got {x.device} and {y.device}")
    if x.shape[1:] != y.shape[1:]:
        raise ValueError(
            f"mmd: x and y must have the same event shape; got {tuple(x.shape[1:])} and "
            f"{tuple(y.shape[1:])}"
        )
    dtype = torch.promote_types(x.dtype, y.dtype)
    if not dtype.is_floating_point:
        dtype = torch.get_default_dtype()
    return x.reshape(len(x), -1).to(dtype), y.reshape(len(y), -1).to(dtype)


def _squared_distances(a: Tensor, b: Tensor, b_sq: Tensor | None = None) -> Tensor:
    """``|a_i - b_j|²`` ``[A, B]`` by ``|a|² + |b|² - 2 a·b`` (clamped at 0); ``b_sq`` is
    ``|b|²`` when already known."""
    b_sq = b.pow(2).sum(1) if b_sq is None else b_sq
    d2 = torch.addmm(b_sq, a, b.T, alpha=-2).add_(a.pow(2).sum(1, keepdim=True))
    return d2.clamp_min_(0)


def median_distance(x: Tensor) -> Tensor:
    """The median Euclidean distance between distinct points of ``x [N, *event]`` (the
    median heuristic); with more than ``MEDIAN_POINTS`` points, among ``MEDIAN_POINTS``
    evenly spaced ones (deterministic)."""
    x = x.reshape(len(x), -1)
    if len(x) > MEDIAN_POINTS:
        x = x[torch.linspace(0, len(x) - 1, MEDIAN_POINTS, device=x.device).long()]
    i, j = torch.triu_indices(len(x), len(x), offset=1, device=x.device)
    return _squared_distances(x, x)[i, j].median().sqrt()


def _kernel_sum(a: Tensor, b: Tensor, inv_two_h2: list[float], same: bool) -> Tensor:
    """``Σ_ij Σ_h exp(-|a_i - b_j|² / (2h²))`` in float64, by blocks of rows; ``same=True``
    (``a is b``) leaves out ``i == j``."""
    total = torch.zeros((), dtype=torch.float64, device=a.device)
    rows = max(1, CHUNK_ELEMENTS // len(b))
    b_sq = b.pow(2).sum(1)
    for start in range(0, len(a), rows):
        d2 = _squared_distances(a[start : start + rows], b, b_sq)
        if same:
            k = torch.arange(len(d2), device=a.device)
            d2[k, start + k] = math.inf
        for c in inv_two_h2:
            total += torch.exp(d2 * -c).sum(dtype=torch.float64)
    return total


def mmd(x: Tensor, y: Tensor, bandwidths: Sequence[float] | None = None) -> Tensor:
    """Unbiased squared MMD between samples ``x [N, *event]`` and ``y [M, *event]``.

    With the kernel ``k(a, b) = Σ_h exp(-|a - b|² / (2h²))`` (event dims flattened), the
    U-statistic of Gretton et al. (2012), Eq. 3, https://jmlr.org/papers/v13/gretton12a.html:

        MMD² = Σ_{i≠j} k(x_i, x_j) / (N(N-1)) + Σ_{i≠j} k(y_i, y_j) / (M(M-1))
               - 2 Σ_{i,j} k(x_i, y_j) / (NM).

    ``bandwidths`` defaults to the median pairwise distance of the pooled sample
    (:func:`median_distance`) times ``BANDWIDTH_SCALES = (0.25, 0.5, 1, 2, 4)``. That choice
    depends on ``y``: to rank several models against the same data, pass the same fixed
    ``bandwidths`` (e.g. ``median_distance(data) * torch.tensor(BANDWIDTH_SCALES)``).

    The result is a 0-dim tensor (dtype of the inputs, summed in float64). The kernel matrix
    is built in blocks of ``CHUNK_ELEMENTS`` entries (16 MiB in float32), so N = M = 5000
    needs about 200 MiB beyond the inputs.

    Standard error: the estimator is unbiased, so it is negative about half the time when
    ``x`` and ``y`` come from the same distribution. Its standard deviation is O(1/n) then
    (a degenerate U-statistic) and O(1/√n) otherwise (Gretton et al. 2012, Sec. 5), so a value
    is only meaningful next to its spread: repeat it over independent samples (or
    permutations of the pooled sample) and quote the mean ± sd/√repeats.
    """
    x, y = _flatten_pair(x, y)
    if bandwidths is None:
        median = median_distance(torch.cat([x, y]))
        if not median > 0:
            raise ValueError(
                "mmd: the median pairwise distance of the pooled sample is 0 (most points "
                "coincide); pass bandwidths explicitly"
            )
        h = median.double() * torch.tensor(BANDWIDTH_SCALES, dtype=torch.float64, device=x.device)
    else:
        h = torch.as_tensor(bandwidths, dtype=torch.float64).reshape(-1)
        if len(h) == 0 or not bool(torch.all(h > 0) & torch.all(torch.isfinite(h))):
            raise ValueError(f"mmd: bandwidths must be positive finite numbers; got {bandwidths!r}")
    inv_two_h2 = (1 / (2 * h.cpu() ** 2)).tolist()
    n, m = len(x), len(y)
    value = (
        _kernel_sum(x, x, inv_two_h2, same=True) / (n * (n - 1))
        + _kernel_sum(y, y, inv_two_h2, same=True) / (m * (m - 1))
        - 2 * _kernel_sum(x, y, inv_two_h2, same=False) / (n * m)
    )
    return value.to(x.dtype)


# --- bits per dimension --------------------------------------------------------------------


def bits_per_dim(
    log_prob: Tensor,
    *,
    data_shape: Sequence[int],
    num_levels: int,
    data_range: tuple[float, float],
) -> Tensor:
    """Bits/dim ``[B]`` of discrete data from ``log_prob [B] = log p_x(x)``, a continuous
    density on dequantised data ``x = low + (high - low) (k + u) / K``:

        bpd = (-log p_x(x) - D log(high - low) + D log K) / (D ln 2),   D = numel(data_shape).

    ``-D log(high - low)`` maps p_x to the density on y = (k + u)/K in [0,1)^D, and
    ``+ D log K`` to the density of the K^D bins (Theis et al. 2016, Sec. 3.1,
    https://arxiv.org/abs/1511.01844), so a uniform p_x on the data range gives ``log2 K``.
    With ``log_prob`` of uniformly dequantised data it is an upper bound on the discrete
    model's bits/dim (in expectation over u).
    """
    if not isinstance(log_prob, Tensor):
        raise TypeError(f"log_prob must be a torch.Tensor; got {type(log_prob).__name__}")
    shape = tuple(data_shape)
    if not shape or not all(isinstance(d, int) and d >= 1 for d in shape):
        raise ValueError(
            f"data_shape must be a non-empty tuple of positive ints; got {data_shape!r}"
        )
    check_count("num_levels", num_levels, minimum=2)
    low, high = check_data_range("data_range", data_range)
    dims = math.prod(shape)
    offset = dims * (math.log(num_levels) - math.log(high - low))
    return (offset - log_prob) / (dims * math.log(2))


# --- exact 2-D evaluation ------------------------------------------------------------------

HISTOGRAM_BINS = 25  # bins per axis of the histogram KL (about 3 data points per bin at 2000)


def _box_2d(box) -> tuple[tuple[float, float], tuple[float, float]]:
    """``(low, high)`` (a square) or ``((x_low, x_high), (y_low, y_high))``."""
    if isinstance(box, Sequence) and len(box) == 2 and all(isinstance(b, Sequence) for b in box):
        return check_data_range("box[0]", box[0]), check_data_range("box[1]", box[1])
    square = check_data_range("box", box)
    return square, square


def grid_2d(box, grid_size: int, device=None, dtype=torch.float32) -> tuple[Tensor, float]:
    """The centres ``[grid_size², 2]`` (x-major) of a ``grid_size × grid_size`` grid of equal
    cells over ``box`` and the area of one cell."""
    check_count("grid_size", grid_size, minimum=2)
    (x0, x1), (y0, y1) = _box_2d(box)
    axes = [
        lo
        + (hi - lo)
        * (torch.arange(grid_size, device=device, dtype=torch.float64) + 0.5)
        / grid_size
        for lo, hi in ((x0, x1), (y0, y1))
    ]
    centres = torch.cartesian_prod(*axes).to(dtype)
    return centres, (x1 - x0) * (y1 - y0) / grid_size**2


@torch.no_grad()
def _evaluate(log_density: Callable[[Tensor], Tensor], points: Tensor, chunk: int) -> Tensor:
    out = torch.cat([log_density(part).reshape(-1) for part in points.split(chunk)])
    if out.shape != points.shape[:1]:
        raise ValueError(
            f"log_density must map [N, 2] points to [N] values; got {tuple(out.shape)} for "
            f"{len(points)} points"
        )
    return out.double()


def exact_2d(
    log_density: Callable[[Tensor], Tensor],
    box,
    grid_size: int = 200,
    *,
    test_points: Tensor | None = None,
    data_log_prob: Callable[[Tensor], Tensor] | None = None,
    chunk: int = 2**14,
) -> dict[str, Tensor]:
    """Normalise an unnormalised 2-D log density on a grid and evaluate it exactly.

    ``log Z = log Σ_cells exp(log_density(c)) · ΔA`` (the midpoint rule on ``grid_size²``
    equal cells of ``box``; the density is taken as zero outside the box, so the box must hold
    its mass). Returns 0-d float64 tensors (on the grid's device):

    - ``log_normalizer``: log Z;
    - ``nll`` (with ``test_points [N, 2]``): ``−mean(log_density(x) − log Z)``, the test
      negative log-likelihood in nats (points outside the box are scored by the same formula);
    - ``kl``: KL(data ‖ model). With ``data_log_prob`` (the data's exact log density, e.g.
      ``genmcmc.data.toy2d.eight_gaussians_log_prob``) it is the quadrature
      ``Σ_c ΔA p(c) (log p(c) − log q(c))`` of both densities normalised on the same grid
      (exact up to the grid; ``p = 0`` cells add nothing). Without it, from ``test_points``,
      it is the plug-in estimate ``Σ_b p̂_b log(p̂_b / q_b)`` on ``HISTOGRAM_BINS²`` bins
      (p̂: the fraction of the points in bin b, q_b: the model's mass there), biased upwards
      by about (occupied bins − 1)/(2N) (Miller 1955) and by the binning; points outside the
      box are dropped.

    ``log_density`` (and ``data_log_prob``) map ``[n, 2] -> [n]`` and are called on at most
    ``chunk`` points at a time, under ``torch.no_grad()``, on the device and dtype of
    ``test_points`` (CPU float32 without them).
    """
    if not callable(log_density):
        raise TypeError(f"log_density must be a callable [N, 2] -> [N]; got {log_density!r:.60}")
    if data_log_prob is not None and not callable(data_log_prob):
        raise TypeError(
            f"data_log_prob must be a callable [N, 2] -> [N]; got {data_log_prob!r:.60}"
        )
    check_count("chunk", chunk)
    if test_points is not None:
        if (
            not isinstance(test_points, Tensor)
            or test_points.ndim != 2
            or test_points.shape[1] != 2
        ):
            shape = tuple(test_points.shape) if isinstance(test_points, Tensor) else test_points
            raise ValueError(f"test_points must be a [N, 2] tensor; got {shape!r:.60}")
        if len(test_points) < 1 or not bool(torch.isfinite(test_points).all()):
            raise ValueError("test_points must hold at least one point, all finite")
    like = {} if test_points is None else {"device": test_points.device, "dtype": test_points.dtype}
    centres, cell_area = grid_2d(box, grid_size, **like)
    log_q = _evaluate(log_density, centres, chunk)
    if not bool(torch.isfinite(log_q).any()) or bool(torch.isnan(log_q).any()):
        raise ValueError("log_density is NaN or -inf everywhere on the grid: nothing to normalise")
    log_z = torch.logsumexp(log_q, 0) + math.log(cell_area)
    out = {"log_normalizer": log_z}
    log_q_cell = log_q - log_z + math.log(cell_area)  # log of the model's mass in each cell
    if test_points is not None:
        out["nll"] = log_z - _evaluate(log_density, test_points, chunk).mean()
    if data_log_prob is not None:
        log_p = _evaluate(data_log_prob, centres, chunk)
        log_p_cell = torch.log_softmax(log_p, 0)
        mass = log_p_cell.exp()
        out["kl"] = torch.where(mass > 0, mass * (log_p_cell - log_q_cell), 0.0).sum()
    elif test_points is not None:
        out["kl"] = _histogram_kl(test_points, log_q_cell, box, grid_size)
    return out


def _histogram_kl(points: Tensor, log_q_cell: Tensor, box, grid_size: int) -> Tensor:
    """Plug-in KL(p̂ ‖ q) on ``HISTOGRAM_BINS²`` bins of ``box`` (see :func:`exact_2d`)."""
    bins = HISTOGRAM_BINS
    (x0, x1), (y0, y1) = _box_2d(box)
    lows = torch.tensor([x0, y0], dtype=torch.float64, device=points.device)
    widths = torch.tensor([x1 - x0, y1 - y0], dtype=torch.float64, device=points.device)

    def bin_of(p: Tensor) -> tuple[Tensor, Tensor]:
        u = (p.double() - lows) / widths
        inside = ((u >= 0) & (u < 1)).all(1)
        index = (u * bins).long().clamp(0, bins - 1)
        return index[:, 0] * bins + index[:, 1], inside

    centres, _ = grid_2d(box, grid_size, device=points.device, dtype=torch.float64)
    cell_bin, _ = bin_of(centres)
    q = torch.zeros(bins * bins, dtype=torch.float64, device=points.device)
    q.index_add_(0, cell_bin, log_q_cell.exp())
    point_bin, inside = bin_of(points)
    if not bool(inside.any()):
        raise ValueError("no test point lies inside the box: the histogram KL is undefined")
    counts = torch.bincount(point_bin[inside], minlength=bins * bins).double()
    p = counts / counts.sum()
    return torch.where(p > 0, p * (p.log() - q.log()), 0.0).sum()


# --- Fréchet distance ----------------------------------------------------------------------


def _sqrtm_psd(c: Tensor) -> Tensor:
    w, v = torch.linalg.eigh(c)
    return (v * w.clamp_min(0).sqrt()) @ v.T


def frechet_distance(mu1: Tensor, cov1: Tensor, mu2: Tensor, cov2: Tensor) -> float:
    """Fréchet (2-Wasserstein) distance² between N(mu1, cov1) and N(mu2, cov2), the FID formula
    (Heusel et al. 2017, https://arxiv.org/abs/1706.08500):

        |mu1 - mu2|² + Tr(C1 + C2 - 2 (C1 C2)^{1/2}).

    In float64, without scipy: ``Tr (C1 C2)^{1/2} = Σ √λ`` over the eigenvalues λ (clamped at
    0) of the symmetric ``C1^{1/2} C2 C1^{1/2}``, which has the eigenvalues of ``C1 C2``; this
    needs no matrix inverse, so singular covariances (fewer samples than features) are fine.
    The result is clamped at 0.
    ``mu [F]``, ``cov [F, F]`` (tensors or arrays).
    """
    mu1, cov1, mu2, cov2 = (
        torch.as_tensor(v, dtype=torch.float64, device="cpu") for v in (mu1, cov1, mu2, cov2)
    )
    f = mu1.shape[0] if mu1.dim() == 1 else -1
    for name, v, shape in (
        ("mu1", mu1, (f,)),
        ("cov1", cov1, (f, f)),
        ("mu2", mu2, (f,)),
        ("cov2", cov2, (f, f)),
    ):
        if f < 1 or tuple(v.shape) != shape:
            raise ValueError(
                "frechet_distance needs mu [F] and cov [F, F] of one F for both Gaussians; got "
                f"{name} of shape {tuple(v.shape)} (mu1: {tuple(mu1.shape)})"
            )
    sqrt_c1 = _sqrtm_psd(cov1)
    m = sqrt_c1 @ cov2 @ sqrt_c1
    tr_sqrt = torch.linalg.eigvalsh((m + m.T) / 2).clamp_min(0).sqrt().sum()
    value = (mu1 - mu2).pow(2).sum() + torch.trace(cov1) + torch.trace(cov2) - 2 * tr_sqrt
    return max(float(value), 0.0)  # rounding can leave -1e-6 for identical Gaussians


# --- the digits feature classifier ---------------------------------------------------------

CLASSIFIER_VERSION = 1  # bump when the net or its training changes: invalidates the disk cache
CLASSIFIER_SEED = 0
CLASSIFIER_EPOCHS = 30
CLASSIFIER_BATCH = 64
CLASSIFIER_LR = 2e-3
FEATURE_DIM = 64


class DigitsClassifier(nn.Module):
    """A small CNN on 8×8 digits in [0,1]: two 3×3 convolutions (the second with stride 2),
    a ``FEATURE_DIM``-unit hidden layer (the features) and 10 logits."""

    def __init__(self):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(1, 16, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1),
            nn.ReLU(),
            nn.Flatten(),
            nn.Linear(32 * 4 * 4, FEATURE_DIM),
            nn.ReLU(),
        )
        self.head = nn.Linear(FEATURE_DIM, 10)

    def features(self, x: Tensor) -> Tensor:
        """``x [N, 1, 8, 8]`` -> penultimate activations ``[N, FEATURE_DIM]``."""
        return self.body(x)

    def forward(self, x: Tensor) -> Tensor:
        """``x [N, 1, 8, 8]`` -> logits ``[N, 10]``."""
        return self.head(self.body(x))


def classifier_cache_path() -> Path:
    """Where the trained classifier is kept: ``$GENMCMC_CACHE`` (default
    ``~/.cache/genmcmc``) / ``digits_classifier_v{CLASSIFIER_VERSION}.pt``."""
    root = Path(os.environ.get("GENMCMC_CACHE") or "~/.cache/genmcmc").expanduser()
    return root / f"digits_classifier_v{CLASSIFIER_VERSION}.pt"


def _digits_unit(split: str) -> tuple[Tensor, Tensor]:
    """One digits split as floats ``k/16`` in [0,1], and its labels."""
    levels, labels = load_digits(split)
    return levels.float() / (DIGITS_LEVELS - 1), labels


@contextmanager
def _single_thread() -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _train_classifier() -> DigitsClassifier:
    """Adam on the digits train split, from a fixed seed, on one CPU thread (a few seconds);
    the global RNG and the caller's thread count are left as they were."""
    x, y = _digits_unit("train")
    with _single_thread(), torch.random.fork_rng(devices=[]), torch.enable_grad():
        torch.manual_seed(CLASSIFIER_SEED)
        net = DigitsClassifier()
        generator = torch.Generator().manual_seed(CLASSIFIER_SEED)
        optimizer = torch.optim.Adam(net.parameters(), lr=CLASSIFIER_LR)
        scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, CLASSIFIER_EPOCHS)
        for _ in range(CLASSIFIER_EPOCHS):
            for batch in torch.randperm(len(x), generator=generator).split(CLASSIFIER_BATCH):
                loss = nn.functional.cross_entropy(net(x[batch]), y[batch])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
            scheduler.step()
    return net


@lru_cache(maxsize=4)
def _load_or_train(path: Path) -> DigitsClassifier:
    """The classifier saved at ``path`` if it has this ``CLASSIFIER_VERSION``, else a newly
    trained one, saved there."""
    net = None
    if path.is_file():
        try:
            saved = torch.load(path, map_location="cpu", weights_only=True)
            if saved.get("version") == CLASSIFIER_VERSION:
                with torch.device("meta"):  # no initialisation: the global RNG is untouched
                    net = DigitsClassifier()
                net.load_state_dict(saved["state_dict"], assign=True)
        except Exception as error:  # any unreadable cache file is retrained
            warnings.warn(
                f"retraining the digits classifier: {path} is unreadable ({error})", stacklevel=3
            )
            net = None
    if net is None:
        net = _train_classifier()
        atomic_save({"version": CLASSIFIER_VERSION, "state_dict": net.state_dict()}, path)
    return net.eval().requires_grad_(False)


def digits_classifier() -> DigitsClassifier:
    """The feature net of :func:`digits_frechet_distance`, in eval mode on the CPU, frozen:
    loaded from :func:`classifier_cache_path`, or trained (a few seconds) and saved there
    atomically; kept in memory afterwards. Do not modify it (it is shared)."""
    return _load_or_train(classifier_cache_path())


def _check_digits(images: Tensor) -> Tensor:
    if not isinstance(images, Tensor):
        raise TypeError(f"digits images must be a torch.Tensor; got {type(images).__name__}")
    if images.dim() != 4 or tuple(images.shape[1:]) != (1, 8, 8) or len(images) < 1:
        raise ValueError(f"digits images must have shape [N, 1, 8, 8]; got {tuple(images.shape)}")
    if not images.is_floating_point():
        raise TypeError(
            f"digits images must be floats in [0, 1] (grey level k as k/16); got {images.dtype}"
        )
    if not bool(torch.isfinite(images).all()):
        raise ValueError("digits images contain NaN or inf")
    return images.detach().to("cpu", torch.float32).clamp(0, 1)


def digits_features(images: Tensor) -> Tensor:
    """Classifier features ``[N, FEATURE_DIM]`` (float32, CPU) of ``images [N, 1, 8, 8]``
    with values in [0,1] (grey level k is k/16; values outside are clamped)."""
    return _features(digits_classifier(), _check_digits(images))


@torch.no_grad()
def _features(net: DigitsClassifier, images: Tensor) -> Tensor:
    return net.features(images)


def _gaussian_stats(features: Tensor) -> tuple[Tensor, Tensor]:
    f = features.double()
    return f.mean(0), torch.cov(f.T)


@lru_cache(maxsize=8)
def _reference_stats(path: Path, split: str) -> tuple[Tensor, Tensor]:
    """Feature mean and covariance of a digits split, for the classifier cached at ``path``."""
    return _gaussian_stats(_features(_load_or_train(path), _digits_unit(split)[0]))


def digits_frechet_distance(samples: Tensor, split: str = "test") -> float:
    """Fréchet distance between the classifier features of ``samples [N, 1, 8, 8]`` (values in
    [0,1]; outside values are clamped) and those of a digits ``split`` (default the 180 test
    images). Like FID it is biased upwards at small N: compare models at the same N. The
    "data floor" is ``digits_frechet_distance(train images)`` against the test reference."""
    check_choice("split", split, sorted(DIGITS_SPLITS))
    images = _check_digits(samples)
    if len(images) < 2:
        raise ValueError(f"digits_frechet_distance needs N >= 2 samples; got {len(images)}")
    path = classifier_cache_path()
    mu, cov = _gaussian_stats(_features(_load_or_train(path), images))
    mu_ref, cov_ref = _reference_stats(path, split)
    return frechet_distance(mu, cov, mu_ref, cov_ref)
