# Multinomial NUTS with the generalised U-turn criterion (Stan/NumPyro/BlackJAX) and hmc's warm-up.
_target_: genmcmc.samplers.NUTS
step_size: 0.1
max_tree_depth: 10          # at most 2^10 - 1 leapfrog steps per transition
inverse_mass_matrix: null
metric: diag                # or dense
adapt_step_size: true
adapt_mass_matrix: true
per_chain_step_size: false
target_accept: 0.8
divergence_threshold: 1000.0
compile: false             # true: the hot kernel through torch.compile (docs/samplers.md)
