# Lightning Trainer on the CPU; checkpoints are written atomically (genmcmc.runs.AtomicCheckpointIO).
_target_: lightning.pytorch.Trainer
default_root_dir: ${output_dir}
accelerator: cpu
devices: 1
max_epochs: 125             # the default run: 1500 steps of DDPM on the digits
max_steps: -1
precision: 32-true          # bf16-mixed / 16-mixed on GPUs
gradient_clip_val: 1.0
accumulate_grad_batches: 1
check_val_every_n_epoch: 10
log_every_n_steps: 10
num_sanity_val_steps: 0
deterministic: false
fast_dev_run: false         # or N: run N batches of train/val once (smoke test)
enable_progress_bar: true
plugins:
  - _target_: genmcmc.runs.AtomicCheckpointIO
