# Collect posterior samples of the weights with an SGLD-family optimizer (optimizer=sgld):
# the default callbacks without EMA, since an average of a chain's states is not a posterior
# sample (and EMA would replace the final weights by that average).
defaults:
  - model_checkpoint
  - on_exception
  - _self_

posterior_sampling:
  _target_: genmcmc.optim.PosteriorSampling
  burn_in_steps: 1000
  thin: 100
  max_samples: 20
