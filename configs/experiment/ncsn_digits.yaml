# @package _global_
# NCSN with a small UNet on the 8x8 digits in [-1, 1]: 1500 Adam steps, EMA 0.995, sampled
# by annealed Langevin on the model's 24 levels, 20 steps per level with the step NCSNv2's
# technique 4 gives for them (480 network evaluations per sample). docs/score.md.
#   python train.py experiment=ncsn_digits sampler.steps_per_level=5 sampler.step_size=1.2e-5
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
