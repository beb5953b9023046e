# Offline by default: `wandb sync RUN_DIR/wandb/offline-run-*` uploads later.
defaults:
  - logger_schema
  - _self_
backends: [csv, wandb]
wandb_mode: offline
