defaults:
  - base_config
  - robot: go1
  - rewards: shaped
  - prior: exponential
  - terrain: flat
  - randomization: none
  - train: default
  - _self_

hydra:
  run:
    dir: runs/${env.robot}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
