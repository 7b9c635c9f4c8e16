model_checkpoint:
  _target_: genmcmc.runs.ModelCheckpoint   # Lightning's, with last.ckpt written at the end of fit
  dirpath: ${output_dir}/checkpoints
  filename: "epoch{epoch:03d}"
  auto_insert_metric_name: false
  monitor: val/loss
  mode: min
  save_top_k: 1
  save_last: true
