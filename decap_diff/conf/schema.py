"""Structured-config schemas of ``python -m decap_diff.train``, registered with Hydra's ConfigStore.

YAML files under ``conf/`` only set values; a key that is not in these dataclasses is a Hydra error naming it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from decap_diff.priors import ScheduleCfg
from decap_diff.sim.env import EnvCfg
from decap_diff.sim.model import SimCfg

STAGES = ("position", "collect", "torque", "all")


PPO_UPDATES = ("auto", "rsl", "sync_free", "graph")
"""``train.ppo.update``: rsl-rl-lib's update, the same without host reads, or that captured in a CUDA graph;
``auto`` is ``graph`` on one CUDA device and ``rsl`` otherwise (see :mod:`decap_diff.policies.update`)."""
ROLLOUTS = ("auto", "eager", "graph")
"""``train.rollout``: the rollout's policy steps run eagerly, or replay CUDA graphs of the act and of the env's torch
side around the physics graph; ``auto`` is ``graph`` on one CUDA device and ``eager`` otherwise (see
:mod:`decap_diff.policies.rollout`)."""
LOGGERS = ("tensorboard", "wandb")
"""Values of ``train.logger``."""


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
    update: str = "auto"
    """``rsl`` (rsl-rl-lib's update), ``sync_free`` (the same without host reads), ``graph`` (that, replayed as a
    CUDA graph per minibatch) or ``auto`` (``graph`` on one CUDA device, else ``rsl``): see
    :mod:`decap_diff.policies.update` and ``benchmarks/README.md`` (H100: 0.036 s per update against 0.220 s)."""


@dataclass
class CollectCfg:
    """Imitation-data collection: one deterministic rollout of the position policy per command.

    Attributes:
        lin_vel_x: Commanded forward velocities [m/s] (the grid is their product with the two lists below).
        lin_vel_y: Commanded lateral velocities [m/s].
        ang_vel_z: Commanded yaw rates [rad/s].
        steps: Steps per trajectory (T); 0 means one full episode.
        switch_s: Seconds between command switches within a trajectory; 0 holds one command per trajectory (the
            paper's collection). With 5 the Go1 torque policy fell 3/20 on flat ground and 3/20 on level-1 boards in
            Drake, against 2/5 and 3/5 with 0 (``experiments/results/go1_h100_switch``). With
            switches, segment s of trajectory i follows command (i + s x shift) of the grid, so every trajectory
            moves through several commands and the torque policy sees the transitions in its reference (the
            position policy saw them in training: commands resample every ``env.commands.resample_s``).
    """

    lin_vel_x: list[float] = field(default_factory=lambda: [-0.5, -0.25, 0.0, 0.25, 0.5])
    lin_vel_y: list[float] = field(default_factory=lambda: [-0.25, 0.0, 0.25])
    ang_vel_z: list[float] = field(default_factory=lambda: [-0.5, 0.0, 0.5])
    steps: int = 0
    switch_s: float = 5.0


@dataclass
class TwinCfg:
    """The differentiable twin's physical figures (``sim.diff.DiffCfg``), fitted to the training simulator by
    ``python -m decap_diff.sim.sysid robot=<robot>``, which writes them into the robot's config.

    Attributes:
        contact_ke: Contact normal stiffness [N/m].
        contact_kd: Contact normal damping [N·s/m]: ``"penalty"`` at 4 mm of penetration, in proportion to it
            (Hunt-Crossley); ``"pyramid"`` constant, at full impedance.
        contact_kf: Viscous friction slope below the Coulomb limit [N·s/m] (``"penalty"`` only).
        contact_mu: Coulomb friction coefficient; ``None`` takes the spec's.
        contact_law: ``"penalty"`` or ``"pyramid"`` (MuJoCo's pyramidal soft contact without its added mass;
            ``sim.diff.DiffCfg.contact_law``).
        contact_impedance: ``"pyramid"``'s impedance ramp, MuJoCo's solimp (5 numbers); ``None``: none.
        armature_scale: Factor on every actuated joint's armature (after the ``sim.min_armature`` floor).
        joint_damping: Viscous joint damping [N·m·s/rad]; ``None`` keeps the spec's.
        joint_friction: Smoothed Coulomb joint friction [N·m] (0: none).
        friction_velocity: Joint speed [rad/s] of the friction's tanh smoothing.
        match_training_step: Hold the twin's torque over one training step, sample its loss after each and read its
            angles with the half-step lead of the training simulator's integrator (``sysid.training_step_figures``).
    """

    contact_ke: float = 2.0e4
    contact_kd: float = 0.0
    contact_kf: float = 500.0
    contact_mu: float | None = None
    contact_law: str = "penalty"
    contact_impedance: list[float] | None = None
    armature_scale: float = 1.0
    joint_damping: float | None = None
    joint_friction: float = 0.0
    friction_velocity: float = 0.1
    match_training_step: bool = True


@dataclass
class LearnableUpdateCfg:
    """How the learnable schedule gets its gradient from differentiable rollouts (``sim/diff.py``).

    Attributes:
        interval: PPO iterations between schedule updates.
        worlds: Worlds of the differentiable rollout (states sampled from the training worlds).
        horizon_s: Rollout horizon [s], at most 0.2.
        dt: Rollout physics step [s] (<= 0.0005 for accurate gradients).
        twin: The twin's figures (a robot config's calibrated block sets them).
        closed_loop: The actor acts at every policy step of the rollout on the twin's observation (else its
            current action is held over the horizon).
        graph: On CUDA, replay the rollouts as captured CUDA graphs after their first call (``DiffCfg.graph``;
            off until its GPU test has passed).
        tile_gemm: Featherstone's inertia matrix and its factor through Warp's tile API (``DiffCfg.tile_gemm``):
            the same gradients to 2e-5 on the CPU; off until ``bench learnable`` has timed it on a GPU.
        gains: Also learn the prior's gains from the same rollouts (``prior=learnable`` only): their distribution
            over the joint groups of a leg at a fixed geometric mean, and each group's damping ratio
            (:class:`decap_diff.priors.gains.LearnableGains`); off: the robot's fixed prior gains, as in the paper.
        gain_lr: Gradient-descent step size on the gains' log factors.
        gain_bound: Largest factor between a learned and a nominal gain (and Kd/Kp ratio), > 1.
        gain_max_step: Largest change of one log factor in one update.
    """

    interval: int = 10
    worlds: int = 8
    horizon_s: float = 0.05
    dt: float = 0.0005
    twin: TwinCfg = field(default_factory=TwinCfg)
    closed_loop: bool = True
    graph: bool = False
    tile_gemm: bool = False
    gains: bool = False
    gain_lr: float = 0.1
    gain_bound: float = 2.0
    gain_max_step: float = 0.1


def _export_kinds() -> tuple[str, ...]:
    """Values of ``train.exports``: the keys of :data:`decap_diff.policies.export.EXPORTS`."""
    from decap_diff.policies.export import EXPORTS

    return tuple(EXPORTS)


@dataclass
class TrainCfg:
    """Training loop settings.

    Attributes:
        iterations: PPO iterations per stage; -1 picks the machine's default (1000 on CUDA, 50 on a CPU).
        seed: Seed of networks, sampling and the environment.
        save_interval: Iterations between checkpoints; -1 picks the machine's default (50 on CUDA, 10 on a CPU,
            so that a CPU-sized run has checkpoints to resume from before its end).
        keep_checkpoints: Checkpoint history per stage: the newest ``model_<iteration>.pt`` kept beside
            ``checkpoint.pt`` (0: none, -1: all).
        log_interval: Iterations between progress lines.
        logger: ``tensorboard`` (the run's ``tb/<stage>/``), or ``wandb``: the same TensorBoard logs mirrored into a
            Weights & Biases run in ``<run dir>/wandb/`` (the ``wandb`` extra; ``wandb_mode=offline`` by default, so
            it works without network: ``wandb sync`` uploads it later).
        wandb_project: The Weights & Biases project.
        wandb_mode: ``offline`` or ``online``.
        eval_steps: Steps of the prior-free evaluation rollout after the torque stage (0 skips it).
        eval_at: Torque-stage iterations after which the prior-free evaluation also runs (e.g. ``[800]``, where
            the paper finds the prior negligible); each result goes into ``summary.json`` under
            ``eval_without_prior_at`` and TensorBoard's ``Eval/*``.
        quality: After the torque stage, the gait quality cards of the exported bundle's position and torque
            controllers (``summary.json["quality"]``, :func:`decap_diff.quality.quality_card`: forward command at
            0.8 x the training |v_x|, 16 worlds on CUDA and 2 on a CPU, 2 s settling then 8 s measured); ``false``
            skips them.
        exports: The deployment files written beside ``policy.pt`` per network (:mod:`decap_diff.policies.export`):
            any of ``onnx``, ``torchscript`` and ``program``; ``[]`` writes the bundle alone (what the experiment
            runners' ``--tiny`` smoke tests do: on a CPU the ONNX export takes about 9 s for a run's first network,
            3 s for the next).
        rollout: ``eager``, ``graph`` (each policy step of the rollouts replays CUDA graphs of the act and of the
            env's torch side around the physics graph) or ``auto`` (``graph`` on one CUDA device, else ``eager``):
            see :mod:`decap_diff.policies.rollout`. The default stays ``eager`` until the graph path has run on a GPU
            (``tests/test_rollout.py::test_graph_rollout_matches_eager`` and ``bench train --rollout eager,graph``).
    """

    iterations: int = -1
    seed: int = 0
    save_interval: int = -1
    keep_checkpoints: int = 5
    log_interval: int = 10
    logger: str = "tensorboard"
    wandb_project: str = "decap_diff"
    wandb_mode: str = "offline"
    eval_steps: int = 500
    eval_at: list[int] = field(default_factory=list)
    quality: bool = True
    exports: list[str] = field(default_factory=lambda: list(_export_kinds()))
    rollout: str = "eager"  # "auto" once the graph path has been checked on a GPU (benchmarks/README.md)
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


class ConfigError(ValueError):
    """A configuration value out of its valid range (raised before any environment is built)."""


def validate(cfg: Config) -> None:
    """Check every numeric setting against its valid range; raise :class:`ConfigError` listing each bad key.

    Runs before anything is built or trained, so that a bad value costs no compute (Hydra already refuses unknown
    keys and wrong types).
    """
    import math

    from decap_diff.sim import randomization

    problems: list[str] = []

    def need(ok: bool, key: str, value, rule: str) -> None:
        if not ok:
            problems.append(f"{key}={value!r}: {rule}")

    def positive(key: str, value) -> None:
        need(isinstance(value, int | float) and math.isfinite(value) and value > 0, key, value, "must be > 0")

    def at_least(key: str, value, low: int, auto: bool = False) -> None:
        rule = f"must be >= {low}" + (" or -1 (the machine's default)" if auto else "")
        need(value >= low or (auto and value == -1), key, value, rule)

    need(cfg.stage in STAGES, "stage", cfg.stage, f"valid: {', '.join(STAGES)}")
    sim, env, train, ppo = cfg.sim, cfg.env, cfg.train, cfg.train.ppo
    positive("sim.dt", sim.dt)
    need(sim.decimation >= 2 and sim.decimation % 2 == 0, "sim.decimation", sim.decimation,
         "must be an even integer >= 2 (the state buffers ping-pong once per substep)")
    at_least("sim.world_count", sim.world_count, 1, auto=True)
    for key in ("contacts_per_world", "constraints_per_world", "iterations", "ls_iterations"):
        at_least(f"sim.{key}", getattr(sim, key), 1)
    need(sim.min_armature >= 0, "sim.min_armature", sim.min_armature, "must be >= 0")
    positive("env.episode_length_s", env.episode_length_s)
    positive("env.position_action_scale", env.position_action_scale)
    positive("env.torque_action_scale", env.torque_action_scale)
    need(env.imitation_scale >= 0, "env.imitation_scale", env.imitation_scale, "must be >= 0")
    problems += randomization.check(env.randomization, env.policy_obs)
    at_least("train.iterations", train.iterations, 0, auto=True)
    at_least("train.save_interval", train.save_interval, 1, auto=True)
    at_least("train.log_interval", train.log_interval, 1)
    need(train.logger in LOGGERS, "train.logger", train.logger, f"valid: {', '.join(LOGGERS)}")
    need(train.wandb_mode in ("offline", "online"), "train.wandb_mode", train.wandb_mode, "valid: offline, online")
    need(train.keep_checkpoints >= -1, "train.keep_checkpoints", train.keep_checkpoints, "must be >= 0, or -1 (all)")
    at_least("train.eval_steps", train.eval_steps, 0)
    need(all(it >= 1 for it in train.eval_at), "train.eval_at", train.eval_at, "iterations must be >= 1")
    at_least("train.collect.steps", train.collect.steps, 0)
    need(train.collect.switch_s >= 0, "train.collect.switch_s", train.collect.switch_s, "must be >= 0 (0: no switch)")
    for key in ("lin_vel_x", "lin_vel_y", "ang_vel_z"):
        need(len(getattr(train.collect, key)) > 0, f"train.collect.{key}", getattr(train.collect, key),
             "must list at least one command")
    for key in ("num_steps_per_env", "num_learning_epochs", "num_mini_batches"):
        at_least(f"train.ppo.{key}", getattr(ppo, key), 1)
    positive("train.ppo.learning_rate", ppo.learning_rate)
    need(ppo.update in PPO_UPDATES, "train.ppo.update", ppo.update, f"valid: {', '.join(PPO_UPDATES)}")
    kinds = _export_kinds()
    need(set(train.exports) <= set(kinds), "train.exports", list(train.exports), f"valid: {', '.join(kinds)}")
    need(train.rollout in ROLLOUTS, "train.rollout", train.rollout, f"valid: {', '.join(ROLLOUTS)}")
    at_least("train.learnable.interval", train.learnable.interval, 1)
    at_least("train.learnable.worlds", train.learnable.worlds, 1)
    need(0 < train.learnable.horizon_s <= 0.2, "train.learnable.horizon_s", train.learnable.horizon_s,
         "must lie in (0, 0.2] s (decap_diff.learnable.MAX_HORIZON_S)")
    positive("train.learnable.dt", train.learnable.dt)
    need(not train.learnable.gains or cfg.prior.name == "learnable", "train.learnable.gains", train.learnable.gains,
         f"learns the prior's gains with the learnable schedule's rollouts: needs prior=learnable (not "
         f"{cfg.prior.name})")
    positive("train.learnable.gain_lr", train.learnable.gain_lr)
    need(math.isfinite(train.learnable.gain_bound) and train.learnable.gain_bound > 1, "train.learnable.gain_bound",
         train.learnable.gain_bound, "must be > 1")
    positive("train.learnable.gain_max_step", train.learnable.gain_max_step)
    if not problems and env.episode_length_s < sim.dt * sim.decimation:
        problems.append(f"env.episode_length_s={env.episode_length_s!r}: shorter than one control step "
                        f"(sim.dt x sim.decimation = {sim.dt * sim.decimation} s)")
    if problems:
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(problems))


def register() -> None:
    """Register the schema as ``base_config`` (the first entry of ``config.yaml``'s defaults)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="base_config", node=Config)
