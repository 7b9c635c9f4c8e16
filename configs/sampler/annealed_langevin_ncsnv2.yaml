# NCSNv2's technique 4 (Song & Ermon 2020, https://arxiv.org/abs/2006.09011) on an NCSN's own
# levels: T = 20 steps per level and the step that brings the variance ratio after T steps
# closest to 1 for the 24 digits levels (gamma = 1.35): 1.064 at eps = 1e-5 = 2 * step_size.
# NCSNv2's own T = 5 goes with its 232 CIFAR-10 levels (gamma 1.04, ratio 1.055); with 24
# levels the best T = 5 step leaves the ratio at 1.18 and the digits FD at ~105 (T = 20: 15;
# docs/score.md).
#   python train.py experiment=ncsn_digits sampler.steps_per_level=5 sampler.step_size=1.2e-5
defaults:
  - annealed_langevin_ncsn
  - _self_

steps_per_level: 20
step_size: 5.0e-6
