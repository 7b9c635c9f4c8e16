# @package _global_
# Score SDE, VE (Song et al. 2021), on the 8×8 digits with the DDPM-sized UNet: 1500 Adam steps
# as ddpm_digits (about 3.5 minutes on 2 CPU cores); the final grid by Song et al.'s PC sampler
# (configs/diffusion_sampler/pc_ve.yaml: reverse-diffusion predictor + one ULA corrector step
# per level, snr 0.16). docs/score_sde.md.
#   python train.py experiment=sde_digits diffusion_sampler=ode
defaults:
  - override /data: digits
  - override /model: score_sde
  - override /diffusion_sampler: pc_ve

data:
  data_range: [-1.0, 1.0]
  batch_size: 128
model:
  lr: 1.0e-3
trainer:
  max_epochs: 125          # 12 batches per epoch: 1500 steps
  check_val_every_n_epoch: 10
callbacks:
  ema:
    decay: 0.995
