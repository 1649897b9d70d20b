"""Structured-config schemas of ``python -m decap_diff.train``, registered with Hydra's ConfigStore.

YAML files under ``conf/`` only set values; a key that is not in these dataclasses is a Hydra error naming it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from decap_diff.priors import ScheduleCfg
from decap_diff.sim.env import EnvCfg
from decap_diff.sim.model import SimCfg

STAGES = ("position", "collect", "torque", "all")


@dataclass
class PPOCfg:
    """PPO hyperparameters (rsl-rl-lib); defaults are the paper's (legged_gym's)."""

    num_steps_per_env: int = 24
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.01
    learning_rate: float = 1e-3
    max_grad_norm: float = 1.0
    schedule: str = "adaptive"
    desired_kl: float = 0.01
    actor_hidden_dims: list[int] = field(default_factory=lambda: [512, 256, 128])
    critic_hidden_dims: list[int] = field(default_factory=lambda: [512, 256, 128])
    activation: str = "elu"
    init_noise_std: float = 1.0
    tf32: bool = True


@dataclass
class CollectCfg:
    """Imitation-data collection: one deterministic rollout of the position policy per command.

    Attributes:
        lin_vel_x: Commanded forward velocities [m/s] (the grid is their product with the two lists below).
        lin_vel_y: Commanded lateral velocities [m/s].
        ang_vel_z: Commanded yaw rates [rad/s].
        steps: Steps per trajectory (T); 0 means one full episode.
    """

    lin_vel_x: list[float] = field(default_factory=lambda: [-0.5, -0.25, 0.0, 0.25, 0.5])
    lin_vel_y: list[float] = field(default_factory=lambda: [-0.25, 0.0, 0.25])
    ang_vel_z: list[float] = field(default_factory=lambda: [-0.5, 0.0, 0.5])
    steps: int = 0


@dataclass
class LearnableUpdateCfg:
    """How the learnable schedule gets its gradient from differentiable rollouts (``sim/diff.py``).

    Attributes:
        interval: PPO iterations between schedule updates.
        worlds: Worlds of the differentiable rollout (states sampled from the training worlds).
        horizon_s: Rollout horizon [s].
        dt: Rollout physics step [s] (<= 0.0005 for accurate gradients).
    """

    interval: int = 10
    worlds: int = 8
    horizon_s: float = 0.05
    dt: float = 0.0005


@dataclass
class TrainCfg:
    """Training loop settings.

    Attributes:
        iterations: PPO iterations per stage; -1 picks the machine's default (1000 on CUDA, 50 on a CPU).
        seed: Seed of networks, sampling and the environment.
        save_interval: Iterations between checkpoints.
        log_interval: Iterations between progress lines.
        eval_steps: Steps of the prior-free evaluation rollout after the torque stage (0 skips it).
        quality: After the torque stage, the gait quality cards of the exported bundle's position and torque
            controllers (``summary.json["quality"]``, :func:`decap_diff.quality.quality_card`: forward command at
            0.8 x the training |v_x|, 16 worlds on CUDA and 2 on a CPU, 2 s settling then 8 s measured); ``false``
            skips them.
    """

    iterations: int = -1
    seed: int = 0
    save_interval: int = 50
    log_interval: int = 10
    eval_steps: int = 500
    quality: bool = True
    ppo: PPOCfg = field(default_factory=PPOCfg)
    collect: CollectCfg = field(default_factory=CollectCfg)
    learnable: LearnableUpdateCfg = field(default_factory=LearnableUpdateCfg)


@dataclass
class Config:
    """The whole run.

    Attributes:
        stage: ``position``, ``collect``, ``torque`` or ``all``.
        resume: Continue the run in ``hydra.run.dir`` from its last checkpoints and finished stages.
        position_policy: Checkpoint of a trained position stage to start ``collect``/``torque`` from (default:
            this run's).
        imitation: ``imitation.npz`` to start the torque stage from (default: this run's).
    """

    stage: str = "all"
    resume: bool = False
    position_policy: str = ""
    imitation: str = ""
    sim: SimCfg = field(default_factory=lambda: SimCfg(world_count=-1))
    env: EnvCfg = field(default_factory=EnvCfg)
    prior: ScheduleCfg = field(default_factory=ScheduleCfg)
    train: TrainCfg = field(default_factory=TrainCfg)


def register() -> None:
    """Register the schema as ``base_config`` (the first entry of ``config.yaml``'s defaults)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="base_config", node=Config)
