# Variational diffusion model (Kingma et al. 2021, https://arxiv.org/abs/2107.00630) with a
# small UNet, sized for the 8×8 digits. Continuous-time bound in bits/dim with the discrete
# decoder once num_levels is set. train.py passes num_levels and data_range from the data
# module (17 levels for digits, 256 for MNIST / CIFAR-10); experiments must keep the data
# non-dequantised (data.dequantize: false).
_target_: genmcmc.models.vdm.VDM
net:
  _target_: genmcmc.models.nets.UNet
  _partial_: true
  base_channels: 32
  channel_mults: [1, 2]
  num_res_blocks: 1
  time_scale: 1000.0  # the net sees τ = (γ − gamma_min)/(gamma_max − gamma_min) ∈ [0, 1]
lr: 1.0e-3
noise_schedule: fixed  # or learned (monotone network, paper App. H)
gamma_min: null  # null: 2 ln(bin / 6), a sixth of a grey level (-7.74 on 17); -13.3 if continuous
gamma_max: 5.0
num_levels: null  # default only: train.py passes the data's; null = Gaussian decoder
data_range: [-1.0, 1.0]  # default only: train.py passes the data's
antithetic_time_sampling: true
num_timesteps: 1000
minimise_variance: true  # learned schedule: its shape minimises the bound's variance
