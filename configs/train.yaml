# python train.py                                   # the default: DDPM on the 8×8 digits
# python train.py experiment=vae_digits trainer.max_epochs=50 model.lr=2e-4
# python train.py model=ddpm_mlp data=two_moons diffusion_sampler=ddim
# python train.py -m model.lr=1e-4,3e-4             # multirun sweep
defaults:
  - _self_                   # first: the groups and experiment=... override these values
  - data: digits
  - model: ddpm
  - sampler: null            # registry MCMC sampler (vae, hvae, ebm, ncsn): sampler=hmc ...
  - diffusion_sampler: null  # diffusion/score generation (ddpm, vdm, score_sde): diffusion_sampler=ddim ...
  - optimizer: adam
  - trainer: cpu
  - callbacks: default
  - logger: csv
  - hydra: default
  - experiment: null

seed: 0
ckpt_path: null          # resume: path of a checkpoint written by a previous run (e.g. .../last.ckpt)
output_dir: ${hydra:runtime.output_dir}
num_grid_samples: 64     # samples drawn at the end of training (grid + quality metric); 0: none
validate_at_end: true    # run the validation loop once more on the final (EMA) weights
