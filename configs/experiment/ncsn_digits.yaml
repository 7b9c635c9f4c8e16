# @package _global_
# NCSN with a small UNet on the 8x8 digits in [-1, 1]: 1500 Adam steps, EMA 0.995, sampled
# by annealed Langevin on the model's 24 levels with NCSNv2's T = 5 steps per level (its
# CIFAR-10 setting) and the step its technique 4 gives for T = 5. docs/score.md.
#   python train.py experiment=ncsn_digits sampler.steps_per_level=20 sampler.step_size=5e-6
defaults:
  - override /data: digits
  - override /model: score
  - override /sampler: annealed_langevin_ncsnv2   # sampler=ula|mala|... replace it cleanly

data:
  data_range: [-1.0, 1.0]
  batch_size: 128
trainer:
  max_epochs: 125          # 12 batches per epoch: 1500 steps
  check_val_every_n_epoch: 10
callbacks:
  ema:
    decay: 0.995
num_grid_samples: 64
