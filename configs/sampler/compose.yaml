# Kernel composition (genmcmc/samplers/compose.py): registry kernels, each invariant for the
# target, combined into one. order=random draws ONE kernel per step with `weights` and moves
# every chain with it; order=cycle runs them in turn (weights must then be null). Each kernel
# keeps its own warm-up, fed on the steps it ran. Here: MH's Gaussian random walk (its scale
# adapted toward acceptance 0.234) for big moves, MALA for local gradient-guided ones.
#   python sample.py target=banana sampler=compose
#   python sample.py target=banana sampler=compose sampler.order=cycle sampler.weights=null
#   python sample.py target=banana sampler=compose sampler.kernels.1.step_size=0.1
_target_: genmcmc.samplers.Compose
_convert_: all               # pass the built kernels as a plain list (OmegaConf cannot hold them)
kernels:
  - _target_: genmcmc.samplers.MH
    scale: 1.0
  - _target_: genmcmc.samplers.MALA
    step_size: 0.01
weights: [0.5, 0.5]
order: random               # or cycle
