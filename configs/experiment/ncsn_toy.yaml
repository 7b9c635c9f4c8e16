# @package _global_
# NCSN with a residual MLP on eight gaussians (2-D), 3000 Adam steps (a few CPU minutes),
# sampled by annealed Langevin on the model's 20 levels; the final metric is the MMD against
# fresh data. docs/score.md.
#   python train.py experiment=ncsn_toy data=two_moons model.sigma_max=7.5
defaults:
  - override /data: eight_gaussians
  - override /model: score_mlp
  - override /sampler: annealed_langevin_ncsn   # sampler=ula|mala|... replace it cleanly

data:
  batch_size: 256          # 40 batches per epoch
trainer:
  max_epochs: 75
  check_val_every_n_epoch: 5
num_grid_samples: 2000
