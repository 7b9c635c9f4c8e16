# Annealed Langevin in noise-conditional mode on an NCSN's own levels (model=score or
# score_mlp: the values come from model.sigma_max, sigma_min, num_scales), with Song & Ermon
# (2019)'s Algorithm 1 recipe: T = 100 steps per level, eps = 2e-5 = 2 * step_size at sigma_min.
#   python train.py experiment=ncsn_toy sampler=annealed_langevin_ncsn sampler.steps_per_level=20
defaults:
  - annealed_langevin
  - _self_

initial_temperature: null
sigma_max: ${model.sigma_max}
sigma_min: ${model.sigma_min}
num_levels: ${model.num_scales}
steps_per_level: 100
step_size: 1.0e-5
