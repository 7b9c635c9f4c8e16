# @package _global_
# EBM (MLP energy) on eight gaussians by persistent CD with ULA at T = 1 (matched Langevin),
# a replay buffer of 10 000 states; 600 steps, about a minute of CPU time. Final metric: MMD of
# model.sample() (long-run chains from noise) against fresh data; val/nll and val/kl are exact
# (grid quadrature). docs/ebm.md.
#   python train.py experiment=ebm_toy
#   python train.py experiment=ebm_toy sampler=mh model.num_warmup=10
defaults:
  - override /data: eight_gaussians
  - override /model: ebm
  - override /sampler: ula    # step_size 0.01 (its default); no sampler keys here, so sampler= may pick any

data:
  batch_size: 256          # 40 batches per epoch
model:
  lr: 2.0e-3
  num_steps: 20
  energy_l2: 0.01          # weak: alpha * E^2 caps how deep the modes can be
trainer:
  max_epochs: 15
  check_val_every_n_epoch: 5
callbacks:
  ema: null                # no weight EMA: it would keep averaging weights that the guard rolls back
  model_checkpoint:
    monitor: val/nll       # the exact test NLL (val/loss is the CD loss, not a likelihood)
num_grid_samples: 2000
