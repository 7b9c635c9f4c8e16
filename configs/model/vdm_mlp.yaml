# Variational diffusion model (Kingma et al. 2021, https://arxiv.org/abs/2107.00630) with an
# MLP, for continuous 2-D toys: Gaussian decoder, bound in nats/dim, no clipping of x̂0.
_target_: genmcmc.models.vdm.VDM
net:
  _target_: genmcmc.models.nets.MLP
  _partial_: true
  hidden_dim: 256
  num_layers: 3
  time_scale: 1000.0  # the net sees τ = (γ − gamma_min)/(gamma_max − gamma_min) ∈ [0, 1]
lr: 1.0e-3
noise_schedule: fixed  # or learned (monotone network, paper App. H)
gamma_min: null  # null: 2 ln(bin / 6), a sixth of a grey level (-7.74 on 17); -13.3 if continuous
gamma_max: 5.0
num_levels: null  # continuous data: Gaussian decoder (train.py passes the data's)
data_range: null  # unbounded toys: no clipping of x̂0 (train.py passes the data's)
antithetic_time_sampling: true
num_timesteps: 1000
minimise_variance: true  # learned schedule: its shape minimises the bound's variance
