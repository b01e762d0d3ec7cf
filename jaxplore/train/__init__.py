"""Training jobs: host loops around jitted steps, checkpoints, metric logs, config loading.

Modules:
  config      get_config() files and `--config.key=value` overrides (type-checked).
  checkpoint  orbax checkpoints in workdir/checkpoints/<step> + JSON sidecar; shape checks.
  logging     JSON-lines + TensorBoard metric writer.
  mapper      `train(config, workdir)`: the mapper + pose-estimator training job.
"""
