# ChEES-HMC: jittered HMC whose trajectory length is adapted across the chains (Hoffman et al. 2021).
_target_: genmcmc.samplers.ChEES
step_size: 0.1
trajectory_length: 1.0      # initial T; a transition integrates h*T, h from a Halton sequence
max_num_steps: 1000
inverse_mass_matrix: null
metric: diag                # or dense
adapt_step_size: true
adapt_mass_matrix: true
adapt_trajectory_length: true
per_chain_step_size: false
target_accept: 0.651        # of the harmonic-mean acceptance
learning_rate: 0.025        # Adam on log T
divergence_threshold: 1000.0
compile: false             # true: the hot kernel through torch.compile (docs/samplers.md)
