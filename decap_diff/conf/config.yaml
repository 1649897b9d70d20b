defaults:
  - base_config
  - rewards: shaped
  - prior: exponential
  - terrain: flat
  - randomization: none
  - robot: go1  # after the groups that a robot's defaults may override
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
