"""Path tracers as a deterministic map Ψ(u) of primary samples, and an image renderer.

Ψ maps ``u ∈ [0,1)^n`` (rows of ``u [N, n]``) to an image position ``[N, 2]`` and an RGB
contribution ``[N, 3]``; all randomness is in ``u``, so the same ``u`` gives the same path —
what primary-sample-space MLT perturbs (Kelemen et al. 2002, "A simple and robust mutation
strategy for the Metropolis light transport algorithm", https://doi.org/10.1111/1467-8659.00703).

Layout of ``u`` (``s = 3`` for ``"pt"``, ``s = 5`` for ``"pt_mis"``; bounce ``k = 1 … D``,
``D = max_depth``, uses columns ``2 + s(k−1) + j``):

====  ======  =====================================================================
col   name    use at bounce k
====  ======  =====================================================================
0, 1  p       image position (pixel and, through the tent filter, the film point)
j=0   ω₁      diffuse: azimuth ``2πω₁``; glass: reflect if ``ω₁ < P = .25 + .5 Re``
j=1   ω₂      diffuse: ``cos θ = √(1 − ω₂)`` (smallpt's ``r2``)
j=2   ρ       Russian roulette for ``k > 5``: survive if ``ρ < max(color)``
j=3   ℓ₁      pt_mis: light ``⌊ℓ₁ L⌋`` of ``L``; ``ℓ₁ L − ⌊ℓ₁ L⌋`` is the cone's ``cos θ`` sample
j=4   ℓ₂      pt_mis: the light sample's azimuth ``2πℓ₂``
====  ======  =====================================================================

Unused numbers (a mirror's, a miss's) are simply ignored, so ``n`` is fixed. Vertex ``k`` is
the ``k``-th surface hit (``x₁`` from the camera ray); emission is collected at
``x₁ … x_{D+1}``, directions are sampled at ``x₁ … x_D``. Both estimators therefore cover the
same paths (up to ``D + 1`` vertices) and have the same expectation.

Estimators (smallpt: https://www.kevinbeason.com/smallpt/):

- ``"pt"``: smallpt's — BSDF sampling only: ``L += β Le``, ``β *= f`` (diffuse: ``color``;
  mirror: ``color``; glass: ``color·Re/P`` or ``color·(1−Re)/(1−P)``; total internal
  reflection: ``color``), Russian roulette ``β /= p`` with ``p = max(color)`` after depth 5.
  smallpt splits glass paths in two at depths ≤ 2; here the choice is always made with ``P``
  (same expectation, one path per ``u``).
- ``"pt_mis"``: next-event estimation with multiple importance sampling, balance heuristic
  (Veach 1997, PhD thesis, ch. 9, https://graphics.stanford.edu/papers/veach_thesis/), at
  diffuse vertices: a light direction ``ω_l`` with density ``p_l = pdf_sphere(ω_l)/L`` adds
  ``β (c/π) cos θ Le w_l / p_l``, ``w_l = p_l / (p_l + p_b)``, ``p_b = cos θ/π``; the BSDF
  direction's hit of an emitter adds ``β' Le w_b``, ``w_b = p_b / (p_b + p_l)``. After a
  specular bounce (and for the camera ray) emission counts fully.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable

import torch
from torch import Tensor

from genmcmc.compiling import compiled
from genmcmc.validation import (
    check_bool,
    check_choice,
    check_count,
    check_float_dtype,
    check_int,
    check_number,
)

from .geometry import dot, intersect_spheres, normalize, sample_sphere_light, sphere_light_pdf
from .image import pixel_index
from .materials import Material, dielectric, diffuse_direction
from .scene import Scene

__all__ = [
    "METHODS",
    "RR_DEPTH",
    "num_dims",
    "balance_heuristic",
    "PathTracer",
    "bounce",
    "compiled_bounce",
    "next_event",
    "psi",
    "render",
    "render_smallpt",
]

METHODS = {"pt": 3, "pt_mis": 5}
"""Estimators and their primary samples per bounce."""

RR_DEPTH = 5
"""smallpt's Russian roulette starts at vertices deeper than this."""


def num_dims(max_depth: int, method: str = "pt") -> int:
    """Length of the primary-sample vector: ``2 + 3·max_depth`` (``"pt"``) or
    ``2 + 5·max_depth`` (``"pt_mis"``)."""
    method = check_choice("method", method, list(METHODS))
    return 2 + METHODS[method] * check_count("max_depth", max_depth)


def balance_heuristic(pdf_a: Tensor, pdf_b: Tensor) -> Tensor:
    """Veach's balance heuristic weight of strategy a: ``p_a / (p_a + p_b)`` (0 if both are
    0); ``[N] × [N] -> [N]``."""
    total = pdf_a + pdf_b
    return torch.where(total > 0, pdf_a / total, torch.zeros_like(total))


class PathTracer:
    """Ψ for one scene, resolution, estimator and depth: ``tracer(u) -> (pos, rgb)``.

    Args:
        scene: the :class:`~genmcmc.render.scene.Scene`.
        width, height: image size (the camera's aspect and the tent filter's pixel grid).
        method: ``"pt"`` (smallpt's estimator) or ``"pt_mis"`` (NEE + MIS).
        max_depth: ``D``, bounces with sampled directions (emission up to vertex ``D + 1``).
        compile: run the vertex kernel :func:`bounce` through ``torch.compile``
            (:func:`compiled_bounce`): the same paths, 2–4× the paths/s on the CPU after a
            one-off compilation (~10–60 s per process; cached on disk by torch). Results
            agree with the eager kernel to rounding (fused arithmetic), not bit for bit.

    Call with ``u [N, dim]`` in ``[0, 1]`` (floating, any device; float64 is needed for
    smallpt's radius-1e5 walls): returns the image position ``u[:, :2]`` ``[N, 2]`` and the
    RGB contribution ``[N, 3]``, in ``u``'s device and dtype. Rows are independent, so
    batched and row-by-row results agree.
    """

    def __init__(
        self,
        scene: Scene,
        width: int,
        height: int,
        method: str = "pt",
        max_depth: int = 16,
        compile: bool = False,
    ):
        if not isinstance(scene, Scene):
            raise TypeError(f"scene must be a genmcmc.render.Scene, got {type(scene).__name__}")
        self.scene = scene
        self.width = check_count("width", width)
        self.height = check_count("height", height)
        self.method = check_choice("method", method, list(METHODS))
        self.max_depth = check_count("max_depth", max_depth)
        self.stride = METHODS[method]
        self.dim = num_dims(max_depth, method)
        self.compile = check_bool("compile", compile)

    def __repr__(self) -> str:
        return (
            f"PathTracer({self.scene.name!r}, {self.width}x{self.height}, "
            f"method={self.method!r}, max_depth={self.max_depth}, dim={self.dim}"
            f"{', compile=True' if self.compile else ''})"
        )

    def check(self, u: Tensor) -> None:
        """``ValueError``/``TypeError`` unless ``u`` is a floating ``[N, dim]`` tensor in
        ``[0, 1]``."""
        if not isinstance(u, Tensor) or not u.is_floating_point():
            got = u.dtype if isinstance(u, Tensor) else type(u).__name__
            raise TypeError(f"u must be a floating-point tensor, got {got}")
        if u.ndim != 2 or u.shape[1] != self.dim:
            raise ValueError(
                f"u must have shape [N, {self.dim}] (num_dims({self.max_depth}, "
                f"{self.method!r})), got {tuple(u.shape)}"
            )
        low, high = torch.aminmax(u) if u.numel() else (u.new_zeros(()), u.new_zeros(()))
        if not bool((low >= 0) & (high <= 1)):  # one pass; NaN fails too
            i, j = (int(v) for v in (~((u >= 0) & (u <= 1))).nonzero()[0])
            raise ValueError(f"u must lie in [0, 1]; u[{i}, {j}] = {u[i, j].item()!r}")

    def __call__(self, u: Tensor) -> tuple[Tensor, Tensor]:
        self.check(u)
        with torch.no_grad():
            return self.trace(u)

    def trace(self, u: Tensor) -> tuple[Tensor, Tensor]:
        """Ψ(u) without the input check, differentiable in ``u`` where the path is (autograd
        follows the path's own branch: the hit sphere, the material's choice, roulette)."""
        pos = u[:, :2].clone()
        return pos, self._radiance(pos, lambda idx, lo, hi: u[idx, lo:hi])

    def trace_uniform(self, pos: Tensor, generator: torch.Generator) -> Tensor:
        """The contributions ``[N, 3]`` of paths from image positions ``pos [N, 2]`` whose
        other primary samples are uniform, drawn from ``generator`` one vertex at a time for
        the paths that reach it: the law of ``Ψ(u)[1]`` with ``u[:, 2:]`` uniform, without
        drawing the numbers of vertices a path never reaches (most of ``u`` for deep
        ``max_depth``). What :func:`render` and :func:`render_smallpt` trace."""

        def draw(idx: Tensor, lo: int, hi: int) -> Tensor:
            shape = (idx.shape[0], hi - lo)
            return torch.rand(shape, generator=generator, device=pos.device, dtype=pos.dtype)

        with torch.no_grad():
            return self._radiance(pos, draw)

    def _radiance(self, pos: Tensor, numbers: Callable[[Tensor, int, int], Tensor]) -> Tensor:
        """The paths' contributions ``[N, 3]``; ``numbers(idx, lo, hi)`` gives columns
        ``lo:hi`` of the primary samples of rows ``idx`` (each asked for once)."""
        sc = self.scene.tensors(pos.device, pos.dtype)
        N = pos.shape[0]
        radiance = torch.zeros(N, 3, dtype=pos.dtype, device=pos.device)
        # The live paths [M, 10] = (origin, direction, throughput, prev_pdf), compacted every
        # bounce; idx maps them to rows of u.
        idx = torch.arange(N, device=pos.device)
        o, d = self.scene.camera.generate_rays(pos, self.width, self.height)
        path = torch.cat((o, d, torch.ones_like(o), torch.zeros_like(o[:, :1])), dim=1)
        kernel = compiled_bounce() if self.compile else bounce
        tables = (sc.center, sc.radius, sc.emission, sc.color, sc.material, sc.ior)
        lights = (
            (sc.lights, sc.light_index) if self.method == "pt_mis" and sc.lights.numel() else None
        )
        for k in range(1, self.max_depth + 2):
            last = k > self.max_depth
            cols = 2 + self.stride * (k - 1)
            uk = None if last else numbers(idx, cols, cols + self.stride)
            light, path, alive = kernel(path, uk, tables, lights, k > RR_DEPTH, last)
            radiance.index_add_(0, idx, light)
            if last:
                break
            alive = alive.nonzero().squeeze(1)
            if alive.numel() == 0:
                break
            if alive.numel() < idx.numel():
                idx, path = idx[alive], path[alive]
        return radiance


@functools.cache
def compiled_bounce() -> Callable:
    """:func:`bounce` through :func:`~genmcmc.compiling.compiled` (dynamic batch size; one
    graph per flag combination, grad mode, dtype and device, built on first use; the eager
    kernel, with a warning, where compilation fails)."""
    return compiled(bounce, "the path tracer", dynamic=True)


def bounce(
    path: Tensor,
    uk: Tensor | None,
    tables: tuple[Tensor, ...],
    lights: tuple[Tensor, Tensor] | None,
    roulette: bool,
    last: bool,
) -> tuple[Tensor, Tensor, Tensor]:
    """One vertex of ``M`` paths: trace their rays, collect emission, and (unless ``last``)
    sample the next direction from the vertex's numbers ``uk [M, s]``.

    Elementwise over rows (no data-dependent shapes, so it compiles into a few fused loops).
    ``path [M, 10]`` holds each path's ray origin and direction, throughput ``β`` and the BSDF
    density of the direction if it was sampled at a diffuse vertex (else 0; the MIS weight
    of an emitter hit needs it); ``tables`` the spheres' ``(center, radius, emission, color,
    material, ior)``; ``lights`` ``(lights, light_index)`` for next-event estimation
    (``None``: BSDF sampling only). Returns the radiance added ``[M, 3]``, the next
    ``path [M, 10]`` and whether each path goes on ``[M]`` (not after a miss, a failed
    roulette or an absorption).
    """
    o, d, beta, prev_pdf = path[:, :3], path[:, 3:6], path[:, 6:9], path[:, 9]
    center, radius, emission, color, material, ior = tables
    hit = intersect_spheres(o, d, center, radius)
    sid, t = hit.id, hit.t
    hit3 = hit.hit.unsqueeze(-1)
    x = o + d * torch.where(hit.hit, t, torch.zeros_like(t)).unsqueeze(-1)
    Le = emission[sid]
    if lights is not None:  # a BSDF-sampled hit of a light from a diffuse vertex o
        light_id, light_index = lights
        n_lights = light_id.shape[0]
        p_l = sphere_light_pdf(o, center[sid], radius[sid], d, t)
        w = balance_heuristic(prev_pdf, p_l / n_lights)
        from_diffuse = (prev_pdf > 0) & (light_index[sid] >= 0)
        Le = Le * torch.where(from_diffuse, w, torch.ones_like(w)).unsqueeze(-1)
    light = torch.where(hit3, beta * Le, torch.zeros_like(beta))
    if last:
        return light, path, hit.hit
    n = normalize(x - center[sid])
    nl = torch.where((dot(n, d) < 0).unsqueeze(-1), n, -n)
    f = color[sid]
    live = hit.hit
    if roulette:  # smallpt: if (++depth>5) if (erand48(Xi)<p) f=f*(1/p); else return
        p = f.max(dim=-1).values
        live = live & (uk[:, 2] < p)
        f = f * (1 / p).unsqueeze(-1)
    mat = material[sid]
    diffuse = mat == int(Material.DIFFUSE)  # int: an IntEnum breaks torch.compile's graph
    glass = (mat == int(Material.GLASS)).unsqueeze(-1)
    d_diffuse = diffuse_direction(nl, uk[:, 0], uk[:, 1])
    g = dielectric(d, n, nl, ior[sid])
    P = 0.25 + 0.5 * g.Re
    choose_reflect = g.tir | (uk[:, 0] < P)
    w_glass = torch.where(
        g.tir, torch.ones_like(P), torch.where(uk[:, 0] < P, g.Re / P, (1 - g.Re) / (1 - P))
    )
    d_glass = torch.where(choose_reflect.unsqueeze(-1), g.reflected, g.refracted)
    d_new = torch.where(diffuse.unsqueeze(-1), d_diffuse, torch.where(glass, d_glass, g.reflected))
    f = torch.where(glass, f * w_glass.unsqueeze(-1), f)
    beta_f = torch.where(live.unsqueeze(-1), beta * f, torch.zeros_like(beta))
    if lights is not None:
        light = light + next_event(x, nl, beta_f, uk, diffuse & live, tables, lights)
        prev_pdf = torch.where(
            diffuse & live, dot(nl, d_new).clamp(min=0) / math.pi, torch.zeros_like(P)
        )
    else:
        prev_pdf = torch.zeros_like(P)
    path = torch.cat((x, d_new, beta_f, prev_pdf.unsqueeze(-1)), dim=1)
    return light, path, (beta_f > 0).any(dim=-1)


def next_event(
    x: Tensor,
    nl: Tensor,
    beta_f: Tensor,
    uk: Tensor,
    diffuse: Tensor,
    tables: tuple[Tensor, ...],
    lights: tuple[Tensor, Tensor],
) -> Tensor:
    """The light-sampling strategy at the vertices ``x [N, 3]`` (``diffuse [N]`` marks those
    where it applies; ``beta_f`` is the throughput times the vertex's albedo after Russian
    roulette): the radiance it adds, ``[N, 3]``."""
    center, radius, emission = tables[:3]
    light_id = lights[0]
    n_lights = light_id.shape[0]
    scaled = uk[:, 3] * n_lights
    j = scaled.floor().clamp(max=n_lights - 1)
    s = light_id[j.long()]
    omega, pdf = sample_sphere_light(x, center[s], radius[s], scaled - j, uk[:, 4])
    cos = dot(nl, omega)
    shadow = intersect_spheres(x, omega, center, radius)
    ok = diffuse & (pdf > 0) & (cos > 0) & shadow.hit & (shadow.id == s)
    p_l = pdf / n_lights
    w = balance_heuristic(p_l, cos.clamp(min=0) / math.pi)
    scale = torch.where(
        ok, cos * w / (math.pi * torch.where(ok, p_l, torch.ones_like(p_l))), torch.zeros_like(cos)
    )
    return torch.where(
        ok.unsqueeze(-1), beta_f * emission[s] * scale.unsqueeze(-1), torch.zeros_like(beta_f)
    )


def psi(
    scene: Scene,
    u: Tensor,
    width: int,
    height: int,
    method: str = "pt",
    max_depth: int = 16,
) -> tuple[Tensor, Tensor]:
    """Ψ(u): ``u [N, num_dims(max_depth, method)]`` -> ``(pos [N, 2], rgb [N, 3])``; see
    :class:`PathTracer`."""
    return PathTracer(scene, width, height, method, max_depth)(u)


def _generator(seed, generator, device) -> torch.Generator:
    if generator is not None:
        if seed is not None:
            raise ValueError("give seed or generator, not both")
        if not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator, got {type(generator).__name__}")
        return generator
    g = torch.Generator(device=device)
    if seed is None:
        g.seed()
    else:
        g.manual_seed(check_int("seed", seed))
    return g


def render(
    scene: Scene,
    width: int,
    height: int,
    spp: int,
    method: str = "pt",
    max_depth: int = 16,
    *,
    seed: int | None = None,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float64,
    batch_paths: int = 1 << 16,
    stratify: bool = True,
    return_stderr: bool = False,
    progress: bool = False,
    callback: Callable[[int, int], None] | None = None,
    time_limit_s: float | None = None,
    compile: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """Render a linear HDR image ``[H, W, 3]`` by splatting Ψ(u) and dividing by ``spp``.

    ``W·H·spp`` paths are traced in batches of ``batch_paths``. With ``stratify=True`` every
    pixel gets exactly ``spp`` paths (``u[:, :2]`` is uniform inside the pixel, the other
    columns uniform); with ``stratify=False`` all of ``u`` is uniform on ``[0,1)^n`` (as
    PSSMLT's large steps), each pixel gets ``spp`` paths on average, and the image is still
    ``splat / spp``. Both are unbiased. The numbers after ``u[:, :2]`` are drawn one vertex
    at a time for the paths that reach it (:meth:`PathTracer.trace_uniform`: the same law,
    a fraction of the random numbers).

    Args:
        seed / generator: an int seed or a ``torch.Generator`` on ``device`` (same seed and
            ``batch_paths``, same image on the same device); neither: a random seed.
        device, dtype: where and in which precision paths are traced (float64 default;
            smallpt's radius-1e5 walls need it).
        return_stderr: also return the Monte Carlo standard error of every pixel
            ``[H, W, 3]`` (from the per-path sample variance).
        progress: a tqdm bar; ``callback(done_paths, total_paths)`` after each batch.
        time_limit_s: stop after the first batch that ends past this wall-clock budget; each
            pixel is then divided by the paths it actually got (stratified: a whole number of
            passes over the image, plus one for the pixels the last pass reached).
        compile: trace with :func:`compiled_bounce` (``torch.compile``; several times faster
            once compiled, which takes ~10–60 s per process on the CPU; docs/render.md).
    """
    check_float_dtype("dtype", dtype)
    tracer = PathTracer(scene, width, height, method, max_depth, compile)
    spp = check_count("spp", spp)
    batch_paths = check_count("batch_paths", batch_paths)
    if return_stderr and stratify and spp < 2:
        raise ValueError(f"return_stderr with stratify=True needs spp >= 2, got {spp}")
    if time_limit_s is not None:
        check_number("time_limit_s", time_limit_s, 0.0, strict=True)
    device = torch.device(device) if device is not None else torch.device("cpu")
    g = _generator(seed, generator, device)
    pixels = width * height
    total = pixels * spp
    acc = torch.zeros(pixels, 3, dtype=dtype, device=device)
    acc2 = torch.zeros_like(acc) if return_stderr else None
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, unit="path", unit_scale=True, desc=f"{scene.name} {method}")
    start_time = time.perf_counter()
    for start in range(0, total, batch_paths):
        m = min(batch_paths, total - start)
        pos = torch.rand(m, 2, generator=g, device=device, dtype=dtype)
        if stratify:
            pix = torch.arange(start, start + m, device=device) % pixels
            pos[:, 0] = ((pix % width).to(dtype) + pos[:, 0]) / width
            pos[:, 1] = ((pix // width).to(dtype) + pos[:, 1]) / height
        rgb = tracer.trace_uniform(pos, g)
        k = pixel_index(pos, width, height)
        acc.index_add_(0, k, rgb)
        if acc2 is not None:
            acc2.index_add_(0, k, rgb * rgb)
        if bar is not None:
            bar.update(m)
        if callback is not None:
            callback(start + m, total)
        done = start + m
        if time_limit_s is not None and time.perf_counter() - start_time >= time_limit_s:
            break
    if bar is not None:
        bar.set_postfix(paths_per_s=f"{done / (time.perf_counter() - start_time):.3g}")
        bar.close()
    if stratify:  # n_j iid paths in pixel j
        if done < pixels or (return_stderr and done < 2 * pixels):
            raise ValueError(
                f"time_limit_s={time_limit_s} allowed {done} paths, fewer than "
                f"{2 if return_stderr else 1} per pixel ({pixels} pixels); raise the limit"
            )
        n = torch.full((pixels, 1), done // pixels, dtype=dtype, device=device)
        n[: done % pixels] += 1
        image = acc / n
        if return_stderr:
            var = (acc2 - acc * image).clamp(min=0) / (n - 1)
            stderr = (var / n).sqrt()
    else:  # N iid paths, each g_i = f_i·1{pixel}; estimate = Σ g_i / (N / pixels)
        image = acc * (pixels / done)
        if return_stderr:
            var_g = (acc2 - acc * acc / done).clamp(min=0) / max(done - 1, 1)
            stderr = (done * var_g).sqrt() * (pixels / done)
    image = image.view(height, width, 3)
    return (image, stderr.view(height, width, 3)) if return_stderr else image


def _subpixel_positions(cell: Tensor, u0: Tensor, u1: Tensor, width: int, height: int) -> Tensor:
    """Image positions ``[N, 2]`` uniform in smallpt sub-pixel ``cell = 4·pixel + 2·sy + sx``
    (``pixel = row·W + col``, ``sy`` counted upwards as smallpt's)."""
    sx, sy = (cell % 2).to(u0.dtype), ((cell // 2) % 2).to(u0.dtype)
    pix = cell // 4
    col, row = (pix % width).to(u0.dtype), (pix // width).to(u0.dtype)
    fx = (sx + u0) / 2  # the camera reads sub-pixel sx = (fx >= .5) ...
    fy_up = (sy + 1 - u1) / 2  # ... and sy = (fy_up >= .5), fy_up in (sy/2, (sy+1)/2]
    return torch.stack(((col + fx) / width, (row + (1 - fy_up)) / height), dim=-1)


def render_smallpt(
    scene: Scene,
    width: int,
    height: int,
    spp: int,
    max_depth: int = 64,
    *,
    seed: int | None = None,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float64,
    batch_paths: int = 1 << 16,
    compile: bool = False,
) -> Tensor:
    """smallpt's own image formula: ``spp/4`` paths per 2×2 sub-pixel, each sub-pixel's mean
    clamped to ``[0, 1]`` *before* the four are averaged (smallpt's
    ``c[i] += Vec(clamp(r.x), clamp(r.y), clamp(r.z))*.25``), ``"pt"`` estimator and tent
    filter. ``tonemap`` of the result is comparable pixel by pixel with smallpt's
    ``image.ppm`` for ``smallpt <spp>`` at the same ``w, h``. Returns ``[H, W, 3]``.

    The clamp makes this biased (dark where a sub-pixel's radiance exceeds 1, e.g. the
    light); :func:`render` is the unbiased linear image. ``compile`` as :func:`render`'s.
    """
    tracer = PathTracer(scene, width, height, "pt", max_depth, compile)
    if scene.camera.filter != "tent":
        raise ValueError(f"render_smallpt needs the tent filter, got {scene.camera.filter!r}")
    spp = check_count("spp", spp, minimum=4)
    if spp % 4:
        raise ValueError(f"spp must be a multiple of 4 (2x2 sub-pixels), got {spp}")
    batch_paths = check_count("batch_paths", batch_paths)
    device = torch.device(device) if device is not None else torch.device("cpu")
    g = _generator(seed, generator, device)
    cells = width * height * 4  # (row, col, sy, sx)
    samps = spp // 4
    total = cells * samps
    acc = torch.zeros(cells, 3, dtype=dtype, device=device)
    for start in range(0, total, batch_paths):
        m = min(batch_paths, total - start)
        pos = torch.rand(m, 2, generator=g, device=device, dtype=dtype)
        cell = torch.arange(start, start + m, device=device) % cells
        rgb = tracer.trace_uniform(
            _subpixel_positions(cell, pos[:, 0], pos[:, 1], width, height), g
        )
        acc.index_add_(0, cell, rgb)
    sub = (acc / samps).clamp(0, 1).view(height, width, 4, 3)
    return sub.sum(dim=2) * 0.25
