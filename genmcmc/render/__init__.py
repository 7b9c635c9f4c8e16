"""A toy physically based renderer: spheres, smallpt's materials, a pinhole camera, and path
tracers written as a deterministic map Ψ(u) from primary samples ``u ∈ [0,1)^n`` to (image
position, RGB contribution) — the target of primary-sample-space MLT. See ``docs/render.md``.
"""

from .camera import Camera
from .geometry import intersect_sphere, intersect_spheres
from .image import luminance, pixel_index, save_image, save_npy, save_pfm, save_png, splat, tonemap
from .integrators import (
    METHODS,
    PathTracer,
    balance_heuristic,
    num_dims,
    psi,
    render,
    render_smallpt,
)
from .materials import Material, dielectric, diffuse_direction, reflect, schlick
from .pssmlt import (
    BOOTSTRAP_PER_CHAIN,
    MUTATIONS,
    Bootstrap,
    ExpectedValueSplatter,
    PrimarySampleTarget,
    PSSMLTResult,
    bootstrap,
    gradient_mutations,
    large_step_component,
    large_steps,
    pssmlt_proposal,
    pssmlt_sampler,
    render_pssmlt,
)
from .scene import Scene, SceneTensors, Sphere
from .scenes import SCENES, caustic, furnace, get_scene, smallpt

__all__ = [
    "BOOTSTRAP_PER_CHAIN",
    "Bootstrap",
    "Camera",
    "ExpectedValueSplatter",
    "Material",
    "METHODS",
    "MUTATIONS",
    "PathTracer",
    "PrimarySampleTarget",
    "PSSMLTResult",
    "SCENES",
    "Scene",
    "SceneTensors",
    "Sphere",
    "balance_heuristic",
    "bootstrap",
    "caustic",
    "dielectric",
    "diffuse_direction",
    "furnace",
    "get_scene",
    "gradient_mutations",
    "intersect_sphere",
    "intersect_spheres",
    "large_step_component",
    "large_steps",
    "luminance",
    "num_dims",
    "pixel_index",
    "psi",
    "pssmlt_proposal",
    "pssmlt_sampler",
    "reflect",
    "render",
    "render_pssmlt",
    "render_smallpt",
    "save_image",
    "save_npy",
    "save_pfm",
    "save_png",
    "schlick",
    "smallpt",
    "splat",
    "tonemap",
]
