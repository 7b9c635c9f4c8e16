# @package _global_
# The renderer: path tracing, or PSSMLT = the registry's mh on primary samples u ∈ [0,1)^n with
# log_prob(u) = log luminance Ψ(u) (genmcmc.render.pssmlt).
#   python sample.py target=render scene=caustic sampler=mh render.method=pssmlt render.spp=64
#   python sample.py target=render scene=smallpt render.method=pt render.time_limit_s=60
# Writes image.npy and image.pfm (linear HDR), image.png (tone-mapped, gamma 2.2), render.json.
defaults:
  - /scene: smallpt

render:
  method: pssmlt          # pt (smallpt's estimator), pt_mis (NEE + MIS) or pssmlt
  integrand: pt_mis       # pssmlt: the path tracer whose Ψ(u) the chains explore (pt, pt_mis)
  width: 256
  height: 192
  spp: 64                 # paths per pixel (pt, pt_mis); mutations per pixel (pssmlt)
  max_depth: 16           # bounces with sampled directions
  time_limit_s: null      # stop at this wall-clock budget (seconds), for equal-time comparisons
  dtype: float64          # smallpt's radius-1e5 walls need float64
  batch_paths: 65536      # pt, pt_mis and the bootstrap: paths traced at once
  compile: false          # torch.compile the path tracer: 2-4x the paths/s after a 10-60 s compilation
  num_chains: 4096        # pssmlt: parallel chains
  num_bootstrap: null     # pssmlt: uniform paths for b = E[luminance] and the starts (null: 128 per chain)
  bootstrap_fraction: 0.25  # pssmlt with time_limit_s: the bootstrap stops at this share of it
  combine: true           # pssmlt: also splat the bootstrap and large steps as uniform samples (MIS)
  mutation: kelemen       # pssmlt without sampler=: kelemen (mh), mala or hmc (gradient-based, + large steps)
  num_warmup: null        # pssmlt: unsplatted steps adapting a gradient kernel (null: 16 for mala/hmc, else 0)
  # pssmlt's mh proposal when the sampler config has none (Kelemen et al. 2002):
  large_step_prob: 0.3    # independent uniform u
  small_step: kelemen     # kelemen: exponential perturbation in [s1, s2]; gaussian: sigma
  s1: 0.0009765625        # 1/1024
  s2: 0.015625            # 1/64
  sigma: 0.01
