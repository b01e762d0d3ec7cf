"""Training jobs: the one host loop, metric logs, config loading, and the jobs that use them.

Modules:
  config      get_config() files, their bases and `--config.key=value` overrides (typed).
  loop        the host loop every job runs (`loop.run(loop.Job(...))`): resume, cadences,
              the non-finite stop, logs, checkpoints, curves, I/O errors in one line.
  logging     JSON-lines + TensorBoard metric writer, the steady step rate.
  mapper      `train(config, workdir)`: the mapper + pose-estimator job.
  clip        `train(config, workdir)`: our CLIP, contrastive, on the described views.
  captioner   `train(config, workdir)`: the captioner, XE then SCST, on frozen CLIP features.
Checkpoints are `jaxplore.checkpoint`; loading trained models for inference is in the
packages that own them (`mapping.load`, `caption.load`), which never import this one.
"""
