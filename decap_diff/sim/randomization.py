"""Domain randomization and observation noise for :class:`~decap_diff.sim.env.LeggedEnv` (off by default).

What is drawn when, per world (uniform draws from the env's seeded generator, all on the device):

- **startup** (once, when the env is built; legged_gym draws friction and mass when it creates the actors):
  ``friction`` (the sliding friction of every geom of the world, the ground's included, so that MuJoCo's contact
  friction, the larger of the two geoms', is the drawn value) and ``added_base_mass`` [kg] on the base body;
- **reset** (for the worlds being reset): ``motor_strength`` (a factor on the applied torque), ``kp_factor`` and
  ``kd_factor`` (factors on the PD gains), per joint;
- **interval**: every ``push_interval_s`` every world's base velocity in x and y is set to U(-v, v),
  v = ``push_max_vel`` (legged_gym's ``_push_robots``);
- **every step**: policy observations get U(-n, n) noise per term, ``n = obs_noise[term]`` in the term's physical
  unit (before its scale; legged_gym's ``noise_scales`` times ``noise_level``). The critic sees clean values.

A range whose ends are equal to the identity (friction (0, 0): the spec's friction; mass (0, 0); factors (1, 1))
changes nothing and draws nothing. ``stages`` names the training stages that see the randomized robot; the env
itself ignores it (the trainer hands the other stages the nominal robot).
"""

from __future__ import annotations

from dataclasses import dataclass, field


def _legged_gym_noise() -> dict[str, float]:
    # legged_gym's LeggedRobotCfg.noise.noise_scales (noise_level 1), by this library's observation term names
    return {"joint_pos_rel": 0.01, "joint_vel": 1.5, "base_lin_vel": 0.1, "base_ang_vel": 0.2,
            "projected_gravity": 0.05}


@dataclass
class RandomizationCfg:
    """Domain randomization (see the module docstring for when each is drawn).

    Attributes:
        friction: Friction coefficient range; (0, 0) keeps the robot spec's friction.
        added_base_mass: Mass added to the base body [kg].
        motor_strength: Factor on the applied torque, per world and joint.
        kp_factor: Factor on the PD stiffness, per world and joint.
        kd_factor: Factor on the PD damping, per world and joint.
        push_interval_s: Seconds between pushes; 0 never pushes.
        push_max_vel: Largest pushed base velocity per horizontal axis [m/s].
        obs_noise: Noise amplitude per policy observation term [the term's unit]; empty = no noise.
        stages: Training stages (``position``, ``torque``) trained on the randomized robot; the others, the
            imitation data and the prior-free evaluation use the nominal one.
    """

    friction: tuple[float, float] = (0.0, 0.0)
    added_base_mass: tuple[float, float] = (0.0, 0.0)
    motor_strength: tuple[float, float] = (1.0, 1.0)
    kp_factor: tuple[float, float] = (1.0, 1.0)
    kd_factor: tuple[float, float] = (1.0, 1.0)
    push_interval_s: float = 0.0
    push_max_vel: float = 0.0
    obs_noise: dict[str, float] = field(default_factory=dict)
    stages: tuple[str, ...] = ("position", "torque")


STAGES = ("position", "torque")
"""The training stages ``RandomizationCfg.stages`` may name."""

IDENTITY = {"friction": (0.0, 0.0), "added_base_mass": (0.0, 0.0), "motor_strength": (1.0, 1.0),
            "kp_factor": (1.0, 1.0), "kd_factor": (1.0, 1.0)}
"""The range of each drawn quantity that changes nothing (and draws nothing)."""


def varies(cfg: RandomizationCfg, name: str) -> bool:
    """True when the range of ``name`` (a key of :data:`IDENTITY`) changes something."""
    return tuple(getattr(cfg, name)) != IDENTITY[name]


def pushes(cfg: RandomizationCfg) -> bool:
    """True when the robots are pushed."""
    return cfg.push_interval_s > 0 and cfg.push_max_vel > 0


def is_identity(cfg: RandomizationCfg) -> bool:
    """True when ``cfg`` changes nothing (the default)."""
    return not any(varies(cfg, name) for name in IDENTITY) and not pushes(cfg) and not any(cfg.obs_noise.values())


def check(cfg: RandomizationCfg, obs_names) -> list[str]:
    """Problems of ``cfg`` (empty when valid): ranges low <= high, factors and friction >= 0, known noise terms."""
    problems = []
    for name in IDENTITY:
        low, high = getattr(cfg, name)
        if low > high:
            problems.append(f"env.randomization.{name}={[low, high]}: low must not exceed high")
        if name != "added_base_mass" and low < 0:
            problems.append(f"env.randomization.{name}={[low, high]}: must be >= 0")
    if cfg.push_interval_s < 0 or cfg.push_max_vel < 0:
        problems.append("env.randomization.push_interval_s and push_max_vel must be >= 0")
    unknown = sorted(set(cfg.obs_noise) - set(obs_names))
    if unknown:
        problems.append(f"env.randomization.obs_noise: {unknown} are not policy observation terms "
                        f"(valid: {', '.join(obs_names)})")
    if any(v < 0 for v in cfg.obs_noise.values()):
        problems.append("env.randomization.obs_noise: amplitudes must be >= 0")
    stray = [s for s in cfg.stages if s not in STAGES]
    if stray:
        problems.append(f"env.randomization.stages: {stray} are not training stages (valid: {', '.join(STAGES)})")
    return problems


def uniform(low: float, high: float, shape, generator, device):
    """U(low, high) of ``shape`` from ``generator`` (a torch tensor)."""
    import torch

    return low + (high - low) * torch.rand(shape, device=device, generator=generator)
