# Metropolis-adjusted Langevin with hmc's warm-up: step_size toward acceptance 0.574, windowed metric.
_target_: genmcmc.samplers.MALA
step_size: 0.01
inverse_mass_matrix: null
metric: diag                # or dense
adapt_step_size: true
adapt_mass_matrix: true
per_chain_step_size: false
target_accept: 0.574
wrap: false                 # true: chains on the unit torus [0, 1)^d (primary sample space)
compile: false             # true: the hot kernel through torch.compile (docs/samplers.md)
