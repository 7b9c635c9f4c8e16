"""The renderer core (genmcmc.render): geometry and materials against closed forms, Ψ(u) as a
deterministic batched map, the two estimators' expectations (furnace, MIS vs. plain), scenes,
images and errors."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from genmcmc.render import (
    Camera,
    Material,
    PathTracer,
    PrimarySampleTarget,
    Scene,
    Sphere,
    caustic,
    furnace,
    get_scene,
    integrators,
    intersect_sphere,
    intersect_spheres,
    luminance,
    num_dims,
    pixel_index,
    psi,
    render,
    render_smallpt,
    save_image,
    smallpt,
    splat,
    tonemap,
)
from genmcmc.render.geometry import dot, sample_sphere_light, sphere_light_pdf
from genmcmc.render.materials import dielectric, diffuse_direction, fresnel_r0, reflect, schlick

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "scene"
F64 = torch.float64


def vec(*rows) -> torch.Tensor:
    return torch.tensor(rows, dtype=F64)


# ----------------------------------------------------------------------------- geometry


def test_ray_sphere_closed_forms():
    c, R = vec([1.0, 2.0, 3.0]), 2.0
    z = vec([0.0, 0.0, 1.0])
    cases = [  # (origin offset from c, direction, expected t)
        ([0, 0, -10], z, 8.0),  # outside, head on: 10 − R
        ([0, 1, -10], z, 10 - math.sqrt(3)),  # off-axis by h = 1: 10 − √(R² − h²)
        ([0, 0, 0], z, 2.0),  # from the centre: R
        ([0, 0, 1], z, 1.0),  # inside, forwards
        ([0, 0, 1], -z, 3.0),  # inside, backwards
        ([0, 0, 2], -z, 4.0),  # on the surface, inwards: the far side
        ([0, 0, 2], z, 0.0),  # on the surface, outwards: the eps skips t = 0 → miss
        ([0, 2.5, -10], z, 0.0),  # passes beside: miss
        ([0, 0, 10], z, 0.0),  # sphere behind the ray: miss
    ]
    for offset, d, expected in cases:
        t = intersect_sphere(c + vec(offset), d, c, torch.tensor(R, dtype=F64))
        assert t.item() == pytest.approx(expected, abs=1e-12), (offset, d)


def test_ray_sphere_hits_lie_on_the_sphere():
    g = torch.Generator().manual_seed(0)
    c, R = vec([0.5, -1.0, 2.0]), torch.tensor(3.0, dtype=F64)
    away = torch.nn.functional.normalize(torch.randn(1000, 3, generator=g, dtype=F64), dim=-1)
    o = c + away * (4 + 10 * torch.rand(1000, 1, generator=g, dtype=F64))  # outside
    target = c + 2.5 * torch.randn(1000, 3, generator=g, dtype=F64).clamp(-1, 1)
    d = torch.nn.functional.normalize(target - o, dim=-1)
    t = intersect_sphere(o, d, c, R)
    hit = t > 0
    assert hit.float().mean() > 0.5
    x = o[hit] + d[hit] * t[hit, None]
    torch.testing.assert_close((x - c).norm(dim=-1), R.expand(int(hit.sum())), atol=1e-9, rtol=0)
    # closed form of the nearer root for outside origins: t = b − √(b² − |op|² + R²)
    op = c - o[hit]
    b = dot(op, d[hit])
    torch.testing.assert_close(t[hit], b - (b * b - dot(op, op) + R * R).sqrt())


def test_nearest_sphere_and_ties():
    centers = vec([0, 0, 5], [0, 0, 10], [0, 0, 5])
    radii = vec(1.0, 1.0, 1.0)
    o, d = vec([0, 0, 0], [0, 0, 20]), vec([0, 0, 1], [0, 0, -1])
    hit = intersect_spheres(o, d, centers, radii)
    assert hit.hit.tolist() == [True, True]
    assert hit.t.tolist() == [4.0, 9.0]
    assert hit.id.tolist() == [2, 1]  # smallpt loops i = n−1 … 0: the tie goes to index 2
    miss = intersect_spheres(vec([0, 5, 0]), vec([0, 0, 1]), centers, radii)
    assert not miss.hit.item()


@pytest.mark.parametrize("inside", [False, True])
def test_light_sampling_pdf_is_consistent(inside):
    """sample_sphere_light's density equals sphere_light_pdf at the hit (what the MIS weight
    of a BSDF-sampled hit uses), and E[1/pdf] is the solid angle the sphere covers."""
    g = torch.Generator().manual_seed(1)
    n = 20000
    c = vec([1.0, 2.0, -1.0]).expand(n, 3)
    R = torch.full((n,), 2.0, dtype=F64)
    direction = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=F64), dim=-1)
    dist = 1.2 if inside else 5.0
    x = c + direction * dist
    u1, u2 = torch.rand(2, n, generator=g, dtype=F64)
    omega, pdf = sample_sphere_light(x, c, R, u1, u2)
    assert (pdf > 0).all()
    t = intersect_sphere(x, omega, c, R)
    assert (t > 0).all()
    torch.testing.assert_close(sphere_light_pdf(x, c, R, omega, t), pdf, rtol=1e-9, atol=0)
    inv = 1 / pdf
    expected = 4 * math.pi if inside else 2 * math.pi * (1 - math.sqrt(1 - (2.0 / dist) ** 2))
    assert abs(inv.mean().item() - expected) < 4 * inv.std().item() / math.sqrt(n) + 1e-12


# ----------------------------------------------------------------------------- materials


def test_schlick_values():
    assert fresnel_r0(1.5) == pytest.approx(0.04, abs=1e-15)
    assert schlick(torch.tensor(1.0), 0.04).item() == pytest.approx(0.04)
    assert schlick(torch.tensor(0.0), 0.04).item() == pytest.approx(1.0)
    assert schlick(torch.tensor(0.5), 0.04).item() == pytest.approx(0.04 + 0.96 / 32)


def test_reflection_closed_form():
    d = vec([0.6, -0.8, 0.0])
    n = vec([0.0, 1.0, 0.0])
    torch.testing.assert_close(reflect(d, n), vec([0.6, 0.8, 0.0]))
    torch.testing.assert_close(reflect(d, -n), vec([0.6, 0.8, 0.0]))


@pytest.mark.parametrize("theta_deg", [0.0, 10.0, 30.0, 60.0, 85.0])
def test_refraction_entering_glass(theta_deg):
    th = math.radians(theta_deg)
    d = vec([[math.sin(th), -math.cos(th), 0.0]])
    n = vec([[0.0, 1.0, 0.0]])  # outward normal; the ray comes from above (air)
    g = dielectric(d, n, n, 1.5)
    sin_t = math.sin(th) / 1.5  # Snell: sin θi = 1.5 sin θt
    expected = vec([[sin_t, -math.sqrt(1 - sin_t**2), 0.0]])
    torch.testing.assert_close(g.refracted, expected, atol=1e-12, rtol=0)
    torch.testing.assert_close(g.reflected, vec([[math.sin(th), math.cos(th), 0.0]]))
    assert not g.tir.item()
    assert g.Re.item() == pytest.approx(0.04 + 0.96 * (1 - math.cos(th)) ** 5, abs=1e-12)


@pytest.mark.parametrize("theta_deg", [0.0, 20.0, 40.0, 41.9, 60.0])
def test_refraction_leaving_glass_and_total_internal_reflection(theta_deg):
    th = math.radians(theta_deg)
    d = vec([[math.sin(th), math.cos(th), 0.0]])  # inside, going up through the top
    n = vec([[0.0, 1.0, 0.0]])
    g = dielectric(d, n, -n, 1.5)
    sin_t = 1.5 * math.sin(th)
    critical = math.degrees(math.asin(1 / 1.5))  # 41.81°
    assert g.tir.item() == (theta_deg > critical)
    if sin_t < 1:
        cos_t = math.sqrt(1 - sin_t**2)
        torch.testing.assert_close(g.refracted, vec([[sin_t, cos_t, 0.0]]), atol=1e-12, rtol=0)
        # smallpt: c = 1 − t·n when leaving (the angle in air)
        assert g.Re.item() == pytest.approx(0.04 + 0.96 * (1 - cos_t) ** 5, abs=1e-12)
    else:
        assert g.Re.item() == 1.0


def test_diffuse_direction_closed_form():
    g = torch.Generator().manual_seed(2)
    nl = torch.nn.functional.normalize(torch.randn(500, 3, generator=g, dtype=F64), dim=-1)
    u1, u2 = torch.rand(2, 500, generator=g, dtype=F64)
    d = diffuse_direction(nl, u1, u2)
    torch.testing.assert_close(d.norm(dim=-1), torch.ones(500, dtype=F64))
    torch.testing.assert_close(dot(d, nl), (1 - u2).sqrt())  # cos θ = √(1 − r2)


# ----------------------------------------------------------------------------- camera


def test_smallpt_camera_basis_and_tent():
    w, h = 1024, 768
    direction, cx, cy = Camera().basis(w, h)
    inv = 1 / math.sqrt(0.042612**2 + 1)
    assert direction == (0.0, -0.042612 * inv, -1.0 * inv)
    assert cx == (w * 0.5135 / h, 0.0, 0.0)  # smallpt: Vec cx = Vec(w*.5135/h)
    assert cy[0] == 0 and cy[1] > 0 and math.hypot(*cy) == pytest.approx(0.5135)
    # fraction 0.25 / 0.75 of a pixel: sub-pixel centres (tent offset 0); 0 and 0.5: offset
    # −1 (a quarter pixel to the left of / below the pixel, or its centre)
    cam, W, H = Camera(), 4, 2
    col, row = 1, 0
    pos = vec([(col + 0.25) / W, (row + 0.75) / H], [(col + 0.75) / W, (row + 0.25) / H])
    pos = torch.cat([pos, vec([col / W, (row + 0.5) / H])])
    a, b = cam.film(pos, W, H)
    y = H - 1 - row  # smallpt's rows count from the bottom
    expected_a = [(col + 0.25) / W - 0.5, (col + 0.75) / W - 0.5, (col - 0.25) / W - 0.5]
    expected_b = [(y + 0.25) / H - 0.5, (y + 0.75) / H - 0.5, (y + 0.25) / H - 0.5]
    torch.testing.assert_close(a, vec(*expected_a))
    torch.testing.assert_close(b, vec(*expected_b))


# ----------------------------------------------------------------------------- Ψ(u)


def test_num_dims():
    assert num_dims(1, "pt") == 5 and num_dims(16, "pt") == 50
    assert num_dims(1, "pt_mis") == 7 and num_dims(16, "pt_mis") == 82
    assert PathTracer(smallpt(), 8, 6, "pt_mis", 4).dim == num_dims(4, "pt_mis")


@pytest.mark.parametrize("method", ["pt", "pt_mis"])
@pytest.mark.parametrize("make", [smallpt, caustic, furnace])
def test_batched_psi_equals_per_row_and_is_deterministic(make, method):
    tracer = PathTracer(make(), 8, 6, method, max_depth=8)
    u = torch.rand(48, tracer.dim, generator=torch.Generator().manual_seed(3), dtype=F64)
    pos, rgb = tracer(u)
    assert pos.shape == (48, 2) and rgb.shape == (48, 3) and rgb.dtype == F64
    assert torch.equal(pos, u[:, :2])
    rows = torch.cat([tracer(u[i : i + 1])[1] for i in range(len(u))])
    torch.testing.assert_close(rows, rgb, rtol=1e-6, atol=1e-9)  # bit-for-bit on CPU
    assert torch.equal(tracer(u.clone())[1], rgb)
    assert torch.isfinite(rgb).all() and (rgb >= 0).all()


def test_u_layout_unused_numbers_do_not_matter():
    """Russian roulette (column 2 + 3(k−1) + 2) is only read for vertices k > 5."""
    tracer = PathTracer(smallpt(), 8, 6, "pt", max_depth=8)
    u = torch.rand(256, tracer.dim, generator=torch.Generator().manual_seed(4), dtype=F64)
    v = u.clone()
    for k in range(1, 6):
        v[:, 2 + 3 * (k - 1) + 2] = 0.999
    assert torch.equal(tracer(v)[1], tracer(u)[1])
    v[:, 2 + 3 * 5 + 2] = 0.999  # the roulette of vertex 6 kills every path there
    assert not torch.equal(tracer(v)[1], tracer(u)[1])


def test_render_seeded_and_stratified():
    scene = furnace()
    a = render(scene, 4, 3, 4, seed=5)
    assert a.shape == (3, 4, 3) and a.dtype == F64
    assert torch.equal(a, render(scene, 4, 3, 4, seed=5))
    assert torch.equal(a, render(scene, 4, 3, 4, generator=torch.Generator().manual_seed(5)))
    assert not torch.equal(a, render(scene, 4, 3, 4, seed=6))
    # Another batching draws the vertices' numbers in another order: the same law.
    a, sa = render(scene, 4, 3, 64, seed=5, return_stderr=True)
    b, sb = render(scene, 4, 3, 64, seed=5, batch_paths=7, return_stderr=True)
    assert not torch.equal(a, b)
    assert ((a - b).abs() / (sa.square() + sb.square()).sqrt()).max() < 4.5


# ----------------------------------------------------------------------------- estimators


def image_mean_z(image, stderr, expected):
    """z of the red channel's image mean against ``expected`` (pixels are independent; the
    channels of a grey scene are not, so one channel is tested)."""
    image, stderr = image[..., 0], stderr[..., 0]
    return ((image.mean() - expected) / (stderr.square().sum().sqrt() / stderr.numel())).item()


def furnace_check(scene, method, seed, max_depth=10, expected=1.0, width=4, height=3, spp=512):
    """The largest per-pixel deviation from ``expected`` and the z of the image mean against
    the exact expectation of paths cut after ``max_depth`` bounces."""
    image, stderr = render(
        scene, width, height, spp, method, max_depth, seed=seed, return_stderr=True
    )
    albedo, emission = scene.spheres[0].color[0], scene.spheres[0].emission[0]
    truncated = emission * (1 - albedo ** (max_depth + 1)) / (1 - albedo)
    return (image - expected).abs().max().item(), image_mean_z(image, stderr, truncated)


@pytest.mark.parametrize("method", ["pt", "pt_mis"])
def test_furnace_every_pixel_is_one(method):
    for seed in range(4):
        err, z = furnace_check(furnace(), method, seed)
        assert err < 0.01, (seed, err)
        assert abs(z) < 4, (seed, z)


@pytest.mark.parametrize("method", ["pt", "pt_mis"])
def test_furnace_negative_controls(method):
    """A wrong albedo (L = 0.5/0.45 = 1.11) fails the 1% check; an emission 0.4% off fails
    the MCSE check (the test can see more than the 1% it asserts)."""
    err, _ = furnace_check(furnace(albedo=0.55), method, seed=0)
    assert err > 0.05
    # The scene has L = 1.004 but the test expects 1.0: the z-test must notice.
    image, stderr = render(
        furnace(emission=0.502), 4, 3, 512, method, 10, seed=0, return_stderr=True
    )
    assert abs(image_mean_z(image, stderr, 1 - 0.5**11)) > 4


def test_furnace_float32_and_uniform_u():
    image = render(furnace(), 4, 3, 64, "pt_mis", 10, seed=0, dtype=torch.float32)
    assert image.dtype == torch.float32
    assert (image - 1).abs().max() < 0.02
    image, stderr = render(
        furnace(), 4, 3, 64, "pt", 10, seed=0, stratify=False, return_stderr=True
    )
    assert abs(image_mean_z(image, stderr, 1 - 0.5**11)) < 4


def batch_means(scene, method, batches=16, width=16, height=12, spp=16, max_depth=16):
    """Image mean (per channel, averaged over pixels) of independent renders: ``[batches, 3]``."""
    return torch.stack(
        [
            render(scene, width, height, spp, method, max_depth, seed=100 + b).mean(dim=(0, 1))
            for b in range(batches)
        ]
    )


def agreement_z(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-channel z of the difference of two batch means ``[batches, 3]``."""
    se = (a.var(dim=0) / len(a) + b.var(dim=0) / len(b)).sqrt()
    return (a.mean(dim=0) - b.mean(dim=0)) / se


@pytest.mark.parametrize(
    "make, spp", [(smallpt, 16), pytest.param(caustic, 32, marks=pytest.mark.slow)]
)
def test_mis_agrees_with_plain_path_tracing(make, spp, monkeypatch):
    """Image means (16×12, 16 independent renders each) agree within 4 combined standard
    errors; without the MIS weights (both strategies count direct light fully) they do not."""
    scene = make()
    plain = batch_means(scene, "pt", spp=spp)
    mis = batch_means(scene, "pt_mis", spp=spp)
    z = agreement_z(mis, plain)
    assert z.abs().max() < 4, z
    monkeypatch.setattr(integrators, "balance_heuristic", lambda a, b: torch.ones_like(a))
    wrong = agreement_z(batch_means(scene, "pt_mis", spp=spp), plain)
    assert wrong.min() > 4, wrong


@pytest.mark.slow
def test_mis_agrees_with_plain_on_caustic_tightly():
    scene = caustic()
    plain = batch_means(scene, "pt", batches=64, spp=64)
    mis = batch_means(scene, "pt_mis", batches=64, spp=64)
    assert agreement_z(mis, plain).abs().max() < 4


def test_render_smallpt_clamps_subpixels():
    """smallpt's formula: where radiance stays below 1 it equals the linear image in
    expectation; it never exceeds 1; and its sub-pixel cells are the camera's."""
    from genmcmc.render.integrators import _subpixel_positions

    W, H = 3, 2
    cell = torch.arange(4 * W * H).repeat(50)
    u0, u1 = torch.rand(2, len(cell), generator=torch.Generator().manual_seed(9), dtype=F64)
    pos = _subpixel_positions(cell, u0, u1, W, H)
    assert torch.equal(pixel_index(pos, W, H), cell // 4)
    fx = pos[:, 0] * W - (pos[:, 0] * W).floor()
    fy_up = 1 - (pos[:, 1] * H - (pos[:, 1] * H).floor())
    assert torch.equal((fx >= 0.5).long(), cell % 2)  # Camera.film's sub-pixel choice
    assert torch.equal((fy_up >= 0.5).long(), (cell // 2) % 2)
    dim = render_smallpt(furnace(emission=0.25), 4, 3, 256, 10, seed=0)  # L = 0.5
    assert dim.shape == (3, 4, 3) and (dim - 0.5).abs().max() < 0.01
    bright = render_smallpt(smallpt(), 8, 6, 16, 16, seed=0)
    assert bright.max() <= 1 and bright.min() >= 0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    tracer = PathTracer(smallpt(), 8, 6, "pt_mis", 8)
    u = torch.rand(512, tracer.dim, generator=torch.Generator().manual_seed(7), dtype=F64)
    _, cpu = tracer(u)
    _, gpu = tracer(u.cuda())
    assert gpu.device.type == "cuda"
    # Rare branch flips at last-ulp differences are possible: compare the bulk.
    close = torch.isclose(gpu.cpu(), cpu, rtol=1e-6, atol=1e-9).all(dim=-1)
    assert close.float().mean() > 0.99


def test_compile_falls_back_to_the_eager_kernel(monkeypatch):
    """Where torch.compile fails (no C++ compiler, say) the tracer warns once and traces
    eagerly: the same paths, bit for bit."""

    def broken(fn, **kwargs):
        def run(*args):
            raise RuntimeError("no C++ compiler")

        return run

    integrators.compiled_bounce.cache_clear()
    monkeypatch.setattr(torch, "compile", broken)
    try:
        tracer = PathTracer(caustic(), 8, 6, "pt_mis", 8, compile=True)
        u = torch.rand(64, tracer.dim, generator=torch.Generator().manual_seed(2), dtype=F64)
        with pytest.warns(RuntimeWarning, match="no C.. compiler"):
            _, rgb = tracer(u)
        _, eager = PathTracer(caustic(), 8, 6, "pt_mis", 8)(u)
        assert torch.equal(rgb, eager)
    finally:
        integrators.compiled_bounce.cache_clear()


@pytest.mark.slow
@pytest.mark.parametrize("method", ["pt", "pt_mis"])
def test_compiled_kernel_matches_eager(method):
    """``compile=True`` traces the same paths: rows agree to rounding (a branch may flip at
    a last-ulp difference, so the bulk is compared), and so do the gradients."""
    for make in (smallpt, caustic):
        eager = PathTracer(make(), 16, 12, method, 8)
        compiled = PathTracer(make(), 16, 12, method, 8, compile=True)
        u = torch.rand(4096, eager.dim, generator=torch.Generator().manual_seed(5), dtype=F64)
        close = torch.isclose(compiled(u)[1], eager(u)[1], rtol=1e-9, atol=1e-12).all(-1)
        assert close.double().mean() > 0.99, (make.__name__, close.double().mean())
        _, score = PrimarySampleTarget(compiled).log_prob_and_score(u)
        _, reference = PrimarySampleTarget(eager).log_prob_and_score(u)
        close = torch.isclose(score, reference, rtol=1e-7, atol=1e-9).all(-1)
        assert close.double().mean() > 0.99, (make.__name__, close.double().mean())


# ----------------------------------------------------------------------------- scenes


def test_smallpt_scene_is_smallpt():
    scene = smallpt()
    expected = [  # smallpt.cpp: Sphere(rad, p, e, c, refl)
        (1e5, (1e5 + 1, 40.8, 81.6), (0, 0, 0), (0.75, 0.25, 0.25), Material.DIFFUSE),
        (1e5, (-1e5 + 99, 40.8, 81.6), (0, 0, 0), (0.25, 0.25, 0.75), Material.DIFFUSE),
        (1e5, (50, 40.8, 1e5), (0, 0, 0), (0.75, 0.75, 0.75), Material.DIFFUSE),
        (1e5, (50, 40.8, -1e5 + 170), (0, 0, 0), (0, 0, 0), Material.DIFFUSE),
        (1e5, (50, 1e5, 81.6), (0, 0, 0), (0.75, 0.75, 0.75), Material.DIFFUSE),
        (1e5, (50, -1e5 + 81.6, 81.6), (0, 0, 0), (0.75, 0.75, 0.75), Material.DIFFUSE),
        (16.5, (27, 16.5, 47), (0, 0, 0), (0.999,) * 3, Material.MIRROR),
        (16.5, (73, 16.5, 78), (0, 0, 0), (0.999,) * 3, Material.GLASS),
        (600, (50, 681.6 - 0.27, 81.6), (12, 12, 12), (0, 0, 0), Material.DIFFUSE),
    ]
    got = [(s.radius, s.position, s.emission, s.color, s.material) for s in scene.spheres]
    assert got == expected
    assert scene.camera.origin == (50, 52, 295.6) and scene.camera.near == 140
    assert scene.lights == [8]


@pytest.mark.parametrize("name", ["smallpt", "caustic", "furnace"])
def test_scene_configs_equal_constructors(name):
    scene = instantiate(OmegaConf.load(CONFIGS / f"{name}.yaml"))
    assert isinstance(scene, Scene)
    assert scene == get_scene(name)


def test_caustic_light_power_matches_smallpt():
    light = caustic().spheres[-1]
    assert light.radius == 2.0
    # π Le 4πr² = π 12 (2π 600 0.27): Le = 12·600·0.27 / (2 r²) = 243
    assert light.emission[0] == pytest.approx(243.0)


# ----------------------------------------------------------------------------- images


def test_luminance_tonemap_and_splat():
    assert luminance(vec([1.0, 1.0, 1.0])).item() == pytest.approx(1.0)
    assert luminance(vec([0.0, 1.0, 0.0])).item() == pytest.approx(0.7152)
    image = vec([[[0.0, 1.0, 0.5], [2.0, -1.0, float("nan")]]]).squeeze(0)
    mapped = tonemap(image)
    assert mapped.dtype == torch.uint8
    assert mapped.tolist() == [[[0, 255, int(0.5 ** (1 / 2.2) * 255 + 0.5)], [255, 0, 0]]]
    pos = vec([0.0, 0.0], [0.99, 0.0], [0.5, 0.99], [1.0, 1.0])
    assert pixel_index(pos, 4, 3).tolist() == [0, 3, 10, 11]
    img = splat(pos, torch.ones(4, 3, dtype=F64), 4, 3, weight=vec(1.0, 2.0, 3.0, 4.0))
    assert img.shape == (3, 4, 3)
    assert img[0, 0, 0] == 1 and img[0, 3, 0] == 2 and img[2, 2, 0] == 3 and img[2, 3, 0] == 4


def test_image_writers(tmp_path):
    from PIL import Image

    image = torch.rand(3, 5, 3, generator=torch.Generator().manual_seed(8), dtype=F64) * 2
    np.testing.assert_array_equal(np.load(save_image(tmp_path / "a.npy", image)), image.numpy())
    png = np.asarray(Image.open(save_image(tmp_path / "a.png", image)))
    np.testing.assert_array_equal(png, tonemap(image).numpy())
    raw = save_image(tmp_path / "a.pfm", image).read_bytes()
    header = b"PF\n5 3\n-1.0\n"
    assert raw.startswith(header)
    pfm = np.frombuffer(raw[len(header) :], dtype="<f4").reshape(3, 5, 3)[::-1]
    np.testing.assert_array_equal(pfm, image.numpy().astype(np.float32))
    # Written atomically: no temporary file left behind, the usual file mode (not mkstemp's).
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npy", "a.pfm", "a.png"]
    umask = os.umask(0)
    os.umask(umask)
    assert all((p.stat().st_mode & 0o777) == 0o666 & ~umask for p in tmp_path.iterdir())


# ----------------------------------------------------------------------------- errors


def test_bad_arguments_name_the_value():
    scene = furnace()
    with pytest.raises(ValueError, match="width.*0"):
        render(scene, 0, 4, 1)
    with pytest.raises(ValueError, match="spp.*-2"):
        render(scene, 4, 4, -2)
    with pytest.raises(ValueError, match="'mlt'"):
        render(scene, 4, 4, 1, method="mlt")
    with pytest.raises(ValueError, match="max_depth.*0"):
        PathTracer(scene, 4, 4, max_depth=0)
    with pytest.raises(ValueError, match="seed or generator"):
        render(scene, 4, 4, 1, seed=1, generator=torch.Generator())
    tracer = PathTracer(scene, 4, 4, "pt", 2)
    with pytest.raises(ValueError, match=r"\[N, 8\].*\(3, 5\)"):
        tracer(torch.rand(3, 5, dtype=F64))
    u = torch.rand(3, 8, dtype=F64)
    u[1, 4] = 1.5
    with pytest.raises(ValueError, match=r"u\[1, 4\] = 1.5"):
        tracer(u)
    with pytest.raises(TypeError, match="floating"):
        tracer(torch.zeros(3, 8, dtype=torch.long))
    with pytest.raises(ValueError, match="radius.*-1"):
        Sphere(-1, (0, 0, 0))
    with pytest.raises(ValueError, match="'wood'"):
        Sphere(1, (0, 0, 0), material="wood")
    with pytest.raises(ValueError, match="'cornell'.*furnace"):
        get_scene("cornell")
    with pytest.raises(ValueError, match="'gauss'"):
        Camera(filter="gauss")
    with pytest.raises(ValueError, match="albedo.*1.0"):
        furnace(albedo=1.0)
    with pytest.raises(ValueError, match="gamma"):
        tonemap(torch.zeros(1, 1, 3), gamma=0)
    with pytest.raises(ValueError, match="'.jpg'"):
        save_image("x.jpg", torch.zeros(1, 1, 3))
    with pytest.raises(TypeError, match="Scene"):
        psi("smallpt", u, 4, 4)


def test_docs_scene_example_runs(monkeypatch):
    import re

    root = Path(__file__).resolve().parents[1]
    blocks = re.findall(r"```python\n(.*?)```", (root / "docs" / "render.md").read_text(), re.S)
    (block,) = [b for b in blocks if "configs/scene/smallpt.yaml" in b]
    monkeypatch.chdir(root)
    namespace: dict = {}
    exec(compile(block, "docs/render.md scene example", "exec"), namespace)
    assert namespace["scene"] == smallpt() and len(namespace["custom"].spheres) == 1


def test_time_limit_normalises_each_pixel_by_its_paths():
    """Furnace paths cut at depth 3 all carry exactly 1 − 0.5⁴, so any normalisation error
    after a partial pass over the image shows. The callback spends the budget after the
    fifth 7-path batch: 35 paths, 2 passes over the 12 pixels and 11 of a third."""
    done = []

    def spend_budget_at_35(d, total):
        done.append(d)
        if d == 35:
            time.sleep(0.6)

    kw = dict(seed=0, batch_paths=7, callback=spend_budget_at_35)
    for stratify in (True, False):
        done.clear()
        image = render(furnace(), 4, 3, 1000, "pt", 3, time_limit_s=0.5, stratify=stratify, **kw)
        assert done[-1] == 35
        if stratify:
            torch.testing.assert_close(image, torch.full_like(image, 1 - 0.5**4))
        else:  # unstratified: the mean over pixels is exact
            torch.testing.assert_close(image.mean(), torch.tensor(1 - 0.5**4, dtype=F64))
    with pytest.raises(ValueError, match="fewer than 1 per pixel"):
        render(furnace(), 64, 64, 10, "pt", 3, batch_paths=7, time_limit_s=1e-9)
