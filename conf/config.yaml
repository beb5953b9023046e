# daqn-train's default: DAQN on Four Rooms with grid observations, sized for 2 CPU cores.
# Every key is declared in daqn/config.py (TrainConfig); a misspelt key fails at start-up.
defaults:
  - train_schema
  - env: four_rooms
  - agent: daqn
  - logger: csv
  - _self_
  # the evaluation protocol: quick (the default job's), paper (the paper's text), original (the
  # original implementation's, for comparisons with its logs); after _self_ so that it wins
  - eval: quick

seed: 0
total_frames: 150000
device: auto
resume: false
progress: true

checkpoint:
  every_frames: 50000

collector:
  num_envs: 1
  frames_per_batch: 32

hydra:
  # daqn.run_dir writes .hydra/ itself once the run directory passed its checks, and the log file
  # opens on its first record: a refused launch leaves the directory as it was
  output_subdir: null
  job_logging:
    handlers:
      file:
        delay: true
  run:
    dir: outputs/${env.name}/${agent.name}/seed${seed}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}-${env.name}-${agent.name}-seed${seed}
