"""The Euclidean metric of the gradient samplers (``hmc``, ``nuts``, ``chees``, ``mala``).

The metric is the inverse mass matrix ``Σ = M⁻¹`` (Stan's "inverse metric"): HMC draws a
momentum ``p ~ N(0, M)``, moves with velocity ``Σ p`` and has kinetic energy ``½ pᵀ Σ p``;
preconditioned MALA proposes ``x + ε Σ ∇log p(x) + √(2ε) Σ^½ ξ``. Warm-up sets ``Σ`` to the
regularised covariance of the draws, so the sampler sees a roughly isotropic target.

- ``metric="diag"``: ``Σ`` is a diagonal, stored as a tensor of the event shape (shared by all
  chains) or ``[C, *event]`` (one per chain); Stan's ``diag_e``.
- ``metric="dense"``: ``Σ`` is a full ``[D, D]`` matrix over the ``D = prod(event)``
  flattened coordinates, shared by all chains and used through its Cholesky factor
  ``Σ = L Lᵀ``; Stan's ``dense_e``.

``None`` is the identity. :class:`Metric` holds ``Σ`` on the chains' device and dtype with
``√Σ`` (diag) or ``L`` (dense) computed once.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from genmcmc.samplers.base import sum_event
from genmcmc.validation import check_bool, check_choice, check_positive, check_probability

__all__ = ["METRICS", "Metric", "check_inverse_mass_matrix", "metric_of", "validate_metric_fields"]

METRICS = ("diag", "dense")


def check_inverse_mass_matrix(value: Tensor | None, metric: str) -> Tensor | None:
    """Validate ``metric`` and ``value`` (the inverse mass matrix) and return it as a tensor.

    ``diag``: finite and > 0 everywhere; ``dense``: a square, symmetric positive-definite
    matrix. Shapes against the chains are checked by :func:`check_metric_shape` at ``init``.
    """
    check_choice("metric", metric, METRICS)
    if value is None:
        return None
    m = torch.as_tensor(value)
    if not m.is_floating_point():
        m = m.double()
    if metric == "diag":
        if not bool(torch.isfinite(m).all() & (m > 0).all()):
            raise ValueError(
                "inverse_mass_matrix must be finite and > 0 everywhere for metric='diag' "
                "(the diagonal of M⁻¹)"
            )
        return m
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(
            f"metric='dense' needs a square [D, D] inverse_mass_matrix; got shape {tuple(m.shape)}"
        )
    if not bool(torch.isfinite(m).all()) or not torch.allclose(m, m.T, rtol=1e-5, atol=1e-8):
        raise ValueError("metric='dense' needs a finite, symmetric inverse_mass_matrix")
    if torch.linalg.cholesky_ex(m.double()).info != 0:
        raise ValueError("metric='dense' needs a positive-definite inverse_mass_matrix")
    return m


def check_metric_shape(value: Tensor | None, metric: str, x0: Tensor) -> None:
    """``ValueError`` unless ``value`` fits chains ``x0 [C, *event]``."""
    if value is None:
        return
    if metric == "diag" and value.shape not in (x0.shape, x0.shape[1:]):
        raise ValueError(
            f"inverse_mass_matrix has shape {tuple(value.shape)}; metric='diag' expects the "
            f"event shape {tuple(x0.shape[1:])} or [C, *event] = {tuple(x0.shape)}"
        )
    size = math.prod(x0.shape[1:])
    if metric == "dense" and tuple(value.shape) != (size, size):
        raise ValueError(
            f"inverse_mass_matrix has shape {tuple(value.shape)}; metric='dense' expects "
            f"[D, D] = [{size}, {size}] for the event shape {tuple(x0.shape[1:])}"
        )


class Metric:
    """``Σ = M⁻¹`` on a device and dtype, with the operations the samplers need on
    ``[C, *event]`` tensors."""

    def __init__(self, inverse_mass_matrix: Tensor | None, metric: str, like: Tensor):
        self.dense = metric == "dense" and inverse_mass_matrix is not None
        self.identity = inverse_mass_matrix is None
        # every metric has the same attributes (a compiled kernel's guards read them)
        self.inverse = self.sqrt = self.cholesky = None
        if self.identity:
            return
        m = inverse_mass_matrix.to(device=like.device, dtype=like.dtype)
        if self.dense:
            self.cholesky = torch.linalg.cholesky(m)  # Σ = L Lᵀ, L lower-triangular
            self.inverse = m
        else:
            self.inverse, self.sqrt = m, m.sqrt()

    def _flat(self, fn, v: Tensor) -> Tensor:
        # contiguous: LAPACK's column-major solutions would sum in another order later
        return fn(v.reshape(v.shape[0], -1)).contiguous().reshape(v.shape)

    def momentum(self, noise: Tensor) -> Tensor:
        """``p ~ N(0, M)`` from standard normal ``noise``: ``L⁻ᵀ ξ`` (dense), ``ξ / √Σ``."""
        if self.identity:
            return noise
        if self.dense:  # Lᵀ p = ξ, i.e. the rows solve P L = Z
            return self._flat(
                lambda z: torch.linalg.solve_triangular(self.cholesky, z, upper=False, left=False),
                noise,
            )
        return noise / self.sqrt

    def velocity(self, momentum: Tensor) -> Tensor:
        """``Σ p``."""
        if self.identity:
            return momentum
        if self.dense:
            return self._flat(lambda p: p @ self.inverse, momentum)  # Σ symmetric
        return self.inverse * momentum

    def kinetic_energy(self, momentum: Tensor) -> Tensor:
        """``½ pᵀ Σ p`` per chain: ``[C]``."""
        return 0.5 * sum_event(momentum * self.velocity(momentum))

    def scale_noise(self, noise: Tensor) -> Tensor:
        """``Σ^½ ξ`` (``L ξ`` for dense): noise of covariance ``Σ``."""
        if self.identity:
            return noise
        if self.dense:
            return self._flat(lambda z: z @ self.cholesky.T, noise)
        return self.sqrt * noise

    def scale_noise_transpose(self, v: Tensor) -> Tensor:
        """``Lᵀ v`` (``√Σ v`` for diag), the transpose of :meth:`scale_noise`."""
        if self.identity:
            return v
        if self.dense:
            return self._flat(lambda z: z @ self.cholesky, v)
        return self.sqrt * v

    def inverse_quadratic(self, v: Tensor) -> Tensor:
        """``vᵀ Σ⁻¹ v`` per chain: ``[C]`` (``|L⁻¹ v|²`` for dense)."""
        if self.identity:
            return sum_event(v.square())
        if self.dense:  # L w = v, i.e. the rows solve W Lᵀ = V
            flat = v.reshape(v.shape[0], -1)
            w = torch.linalg.solve_triangular(self.cholesky.T, flat, upper=True, left=False)
            return w.contiguous().square().sum(1)  # as _flat: in row order
        return sum_event(v.square() / self.inverse)


def metric_of(sampler, like: Tensor) -> Metric:
    """The sampler's :class:`Metric` on ``like``'s device and dtype, built once per sampler
    (its Cholesky factor is not recomputed every step)."""
    key = ("metric", like.device, like.dtype)
    return sampler.cached(key, lambda: Metric(sampler.inverse_mass_matrix, sampler.metric, like))


def explicit_metric_of(sampler, like: Tensor) -> Metric:
    """:func:`metric_of` with the identity written out (ones, or ``I`` when dense): the same
    values, and one compiled graph for a warm-up's initial identity and the metrics it
    adapts."""
    if sampler.inverse_mass_matrix is not None:
        return metric_of(sampler, like)
    size, kind = like[0].numel(), {"device": like.device, "dtype": like.dtype}
    dense = sampler.metric == "dense"
    key = ("explicit metric", like.device, like.dtype)
    return sampler.cached(
        key,
        lambda: Metric(
            torch.eye(size, **kind) if dense else torch.ones(like.shape[1:], **kind),
            sampler.metric,
            like,
        ),
    )


def validate_metric_fields(sampler) -> None:
    """Checks of the fields that ``hmc``, ``nuts``, ``chees`` and ``mala`` share: step size,
    acceptance goal, metric and inverse mass matrix (stored as a validated tensor)."""
    check_positive("step_size", sampler.step_size)
    check_probability("target_accept", sampler.target_accept)
    for flag in ("adapt_step_size", "adapt_mass_matrix", "per_chain_step_size"):
        check_bool(flag, getattr(sampler, flag))
    m = check_inverse_mass_matrix(sampler.inverse_mass_matrix, sampler.metric)
    object.__setattr__(sampler, "inverse_mass_matrix", m)
