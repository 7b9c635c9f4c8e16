# NCSNv2's recipe (Song & Ermon 2020) on an NCSN's own levels: T = 5 steps per level (their
# CIFAR-10 setting) and the step technique 4 gives for T = 5 and the 24 digits levels
# (gamma = 1.35): eps = 2.4e-5 = 2 * step_size. Other levels: recompute step_size.
#   python train.py experiment=ncsn_digits sampler.steps_per_level=20 sampler.step_size=5e-6
defaults:
  - annealed_langevin_ncsn
  - _self_

steps_per_level: 5
step_size: 1.2e-5
