# Song et al. (2021)'s PC sampler for the VE SDE: the reverse-diffusion predictor and one
# registry-ULA corrector step per level at snr 0.16, 200 levels (pc.yaml with its predictor).
#   python train.py experiment=sde_digits diffusion_sampler=pc_ve diffusion_sampler.snr=0.1
defaults:
  - pc
  - _self_

predictor: reverse_diffusion
