# HMC with Stan's warm-up (dual-averaged step size, windowed diagonal or dense metric).
_target_: genmcmc.samplers.HMC
step_size: 0.1
num_steps: 10
jitter_num_steps: false
inverse_mass_matrix: null
metric: diag                # or dense (Stan's dense_e)
adapt_step_size: true
adapt_mass_matrix: true
per_chain_step_size: false  # true: one adapted step size per chain
target_accept: 0.8
divergence_threshold: 1000.0
wrap: false                 # true: chains on the unit torus [0, 1)^d (primary sample space)
compile: false             # true: the hot kernel through torch.compile (docs/samplers.md)
