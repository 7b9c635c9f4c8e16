# Random-walk Metropolis–Hastings; warm-up adapts `scale` toward acceptance 0.234.
_target_: genmcmc.samplers.MH
scale: 1.0
adapt_scale: true
per_chain_step_size: false  # true: one adapted scale per chain
target_accept: null
