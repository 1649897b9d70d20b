"""The batched legged-robot environment: Newton physics, the paper's observations and rewards, three action modes.

The step runs in one fixed order, with no host round trip:

    action -> decimation x (policy torque + weighted PD -> clamp -> joint_f -> solver step) -> contact flags
    -> counters -> terminations -> rewards -> resets -> observations

The substeps (torque kernel, solver, contact kernel) are captured once in a graph and replayed (a CUDA graph on
the GPU; Warp's CPU graphs replay bit-identically and run about 20x faster than the eager loop here), or run as
a plain loop with ``sim.graph=false``. Torch and Warp share one stream, and every torch tensor below is a
zero-copy view built once.

The step is split into host phases (the prior weight, the counters) and device phases that neither read the device
from the host nor change host state (:meth:`LeggedEnv.step`), so that a trainer can replay the device phases as CUDA
graphs around the physics graph (``decap_diff.policies.rollout``).
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass, field

import numpy as np
import torch

from decap_diff.imitation import ImitationData
from decap_diff.robots import get_spec
from decap_diff.sim import terms
from decap_diff.sim.model import FREE_COORDS, FREE_DOFS, SimCfg, build_model, initial_joint_q
from decap_diff.sim.randomization import RandomizationCfg, pushes, uniform, varies
from decap_diff.terrain import TerrainCfg

log = logging.getLogger(__name__)


TERMINATIONS = ("contact", "tilt", "nonfinite", "time_out")
"""Causes of an episode's end, logged per PPO iteration as ``Episode_Termination/<cause>`` (worlds that ended so):
a termination link touching the ground, roll or pitch past ``max_tilt``, a blown-up state, the time limit."""


class ActionMode(enum.Enum):
    """How a policy action a becomes joint torque (applied at every physics substep)."""

    POSITION = "position"  # τ = Kp(q_default + s·a − q) − Kd·q̇
    TORQUE = "torque"  # τ = s·a
    DECAP_TORQUE = "decap_torque"  # τ = s·a + w(t)·(Kp(q̂ − q) − Kd·q̇), Sood et al. 2024

    @classmethod
    def parse(cls, name: str) -> ActionMode:
        try:
            return cls(name)
        except ValueError:
            raise ValueError(f"unknown action mode '{name}'; valid: {', '.join(m.value for m in cls)}") from None


def _task_rewards() -> dict[str, float]:
    # Paper Table I weights; the environment multiplies them by the control dt. Penalties carry negative weights.
    return {
        "track_lin_vel_xy_exp": 1.0,
        "track_ang_vel_z_exp": 1.0,
        "collisions_count": -1.0,
        "action_rate_l2": -0.01,
        "flat_orientation_l2": -5.0,
        "ang_vel_xy_l2": -0.05,
        "lin_vel_z_l2": -2.0,
        "joint_torques_l2": -1e-5,
        "joint_motion_l2": -2.5e-7,
        "feet_slip_l2": -0.04,
    }


def _imitation_rewards() -> dict[str, float]:
    # Paper Table II weights, base height with the original code's -30 on the squared error.
    return {
        "imitation_joint_pos_exp": 1.5,
        "imitation_foot_pos_exp": 1.5,
        "imitation_foot_height_exp": 1.5,
        "imitation_base_height_l2": -30.0,
    }


@dataclass
class ShapingCfg:
    """Targets of the shaping terms (``sim/terms.py``; weights live in ``EnvCfg.position_rewards``).

    Attributes:
        base_height: Target base height [m]; 0 takes the robot spec's nominal base height.
        swing_height: Foot-centre height a foot in the air should reach [m] (unitree_rl_gym's Go2: 0.08).
        air_time_s: Swing duration from which a touch-down earns reward [s] (legged_gym: 0.5).
        command_deadband: Command norm ‖(v_x, v_y, ω_z)‖ under which the robot should stand still.
        soft_joint_limit: Soft joint limits as this fraction of each joint's range about its middle (legged_gym 0.9).
    """

    base_height: float = 0.0
    swing_height: float = 0.08
    air_time_s: float = 0.5
    command_deadband: float = 0.1
    soft_joint_limit: float = 0.9


@dataclass
class CommandCfg:
    """Velocity commands: uniform ranges, resampled every ``resample_s`` (ignored when following a reference)."""

    lin_vel_x: tuple[float, float] = (-0.5, 0.5)
    lin_vel_y: tuple[float, float] = (-0.5, 0.5)
    ang_vel_z: tuple[float, float] = (-0.5, 0.5)
    resample_s: float = 10.0


@dataclass
class EnvCfg:
    """Environment settings.

    Attributes:
        robot: Robot variant (``decap_diff.robots``).
        action_mode: ``position``, ``torque`` or ``decap_torque``.
        position_action_scale: s for position actions [rad] (0.25 quadruped, 0.5 hexapod).
        torque_action_scale: s for torque actions [N·m] (8.0 in the paper).
        episode_length_s: Episode length [s] (1000 policy steps at 50 Hz).
        obs_clip: Observation clip.
        action_clip: Action clip (on the raw policy output).
        rewards: Task reward weights by term name (x control dt).
        position_rewards: Extra terms added to ``rewards`` in the position action mode only (shaping against a
            crouch; empty = the paper's pure Table I position stage). The Hydra default ``rewards=shaped`` fills it.
        shaping: Targets of the shaping terms.
        imitation_rewards: Imitation reward weights (used when a reference is given).
        imitation_scale: Multiplier on the three exponential imitation weights (the paper's reward-scale study);
            the base-height penalty keeps its weight.
        policy_obs: Policy observation terms in order (the paper's layout by default).
        critic_obs: Critic observation terms (may add privileged terms).
        reset_joint_scale: Joint angles at reset are the default pose times U(lo, hi) (legged_gym).
        reset_base_vel: Base linear and angular velocities at reset are U(−v, v) per axis [m/s, rad/s].
        max_tilt: Terminate when roll or pitch exceeds this [rad] (contact terminations come from the spec).
        contact_max_dist: Contacts closer than this count as touching [m].
        blowup_speed: A joint speed above this marks a world as blown up (reset, no reward) [rad/s].
        commands: Command sampling.
        terrain: Ground (flat by default).
        randomization: Domain randomization and observation noise (none by default; ``randomization=decap`` is the
            authors' Go1 set, ``randomization=robust`` adds observation noise).
    """

    robot: str = "go1"
    action_mode: str = "position"
    position_action_scale: float = 0.25
    torque_action_scale: float = 8.0
    episode_length_s: float = 20.0
    obs_clip: float = 100.0
    action_clip: float = 100.0
    rewards: dict[str, float] = field(default_factory=_task_rewards)
    position_rewards: dict[str, float] = field(default_factory=dict)
    shaping: ShapingCfg = field(default_factory=ShapingCfg)
    imitation_rewards: dict[str, float] = field(default_factory=_imitation_rewards)
    imitation_scale: float = 1.0
    policy_obs: list[str] = field(default_factory=lambda: list(terms.POLICY_OBS))
    critic_obs: list[str] = field(default_factory=lambda: list(terms.CRITIC_OBS))
    reset_joint_scale: tuple[float, float] = (0.5, 1.5)
    reset_base_vel: float = 0.5
    max_tilt: float = 1.0
    contact_max_dist: float = 0.0
    blowup_speed: float = 1000.0
    commands: CommandCfg = field(default_factory=CommandCfg)
    terrain: TerrainCfg = field(default_factory=TerrainCfg)
    randomization: RandomizationCfg = field(default_factory=RandomizationCfg)


class LeggedEnv:
    """``world_count`` robots of one variant, stepped in lockstep; implements rsl-rl-lib's ``VecEnv`` contract.

    Args:
        cfg: Environment settings.
        sim: Physics settings.
        reference: Imitation data; required for ``decap_torque`` and for imitation rewards. Each world follows one
            trajectory (re-drawn at reset): its commands and, for the prior and rewards, q̂ at its episode step.
        schedule: Prior weight schedule (``decap_diff.priors.Schedule``) for ``decap_torque``; its step is the
            global policy-step counter :attr:`global_step`.
        seed: Seed of every random draw of the environment.
    """

    def __init__(self, cfg: EnvCfg, sim: SimCfg, reference: ImitationData | None = None, schedule=None,
                 seed: int = 0) -> None:
        import warp as wp

        from decap_diff.terrain import generate

        self.cfg = cfg
        self.sim_cfg = sim
        self.spec = get_spec(cfg.robot)
        self.mode = ActionMode.parse(cfg.action_mode)
        terms.check_obs_names(cfg.policy_obs)
        terms.check_obs_names(cfg.critic_obs)
        terms.check_reward_names(cfg.rewards)
        terms.check_reward_names(cfg.position_rewards)
        terms.check_reward_names(cfg.imitation_rewards)
        from decap_diff.sim import randomization

        problems = randomization.check(cfg.randomization, cfg.policy_obs)
        if problems:
            raise ValueError("; ".join(problems))
        if self.mode is ActionMode.DECAP_TORQUE and (reference is None or schedule is None):
            raise ValueError("action_mode 'decap_torque' needs imitation data and a prior schedule")
        if sim.decimation % 2:
            raise ValueError(f"sim.decimation must be even (state ping-pong), got {sim.decimation}")
        self.reference = reference
        self.schedule = schedule
        self.prior_gains = None  # a LearnableGains the trainer trains (checkpointed with the schedule), or None

        self.terrain = generate(cfg.terrain)
        self.model, self.layout = build_model(self.spec, sim, self.terrain)
        self.device = str(self.model.device)
        self.torch_device = torch.device("cuda", self.model.device.ordinal) if self.model.device.is_cuda else \
            torch.device("cpu")
        if self.model.device.is_cuda:
            # One stream for Warp and torch: kernels, graph replays and torch ops stay ordered without syncs.
            torch.cuda.set_stream(wp.stream_to_torch(self.model.device))
        self.generator = torch.Generator(device=self.torch_device).manual_seed(seed)

        self.num_envs = sim.world_count
        self.num_actions = self.spec.dof_count
        self.max_episode_length = int(round(cfg.episode_length_s / sim.control_dt))
        self.global_step = 0
        self.auto_reset = True
        """Reset worlds whose episode ended at every step (training); a deployment rollout turns it off and decides
        itself when a rollout ends."""
        self._build_solver()
        self._build_buffers()
        self._build_reference()
        self._randomize_startup()
        self._graph = None
        self._reset_worlds(torch.ones(self.num_envs, dtype=torch.bool, device=self.torch_device))
        self._update_frame()
        self._compute_observations()
        self.pop_episode_stats()  # the initial reset finished no episode

    # --- construction -------------------------------------------------------------------------------------------

    def _build_solver(self) -> None:
        import newton

        sim = self.sim_cfg
        self.solver = newton.solvers.SolverMuJoCo(
            self.model,
            nconmax=sim.contacts_per_world,  # both capacities are per world
            njmax=sim.constraints_per_world,
            iterations=sim.iterations,
            ls_iterations=sim.ls_iterations,
        )
        # MuJoCo-Warp prints a line from inside its kernels whenever a world hits a limit (thousands of lines per
        # stage for the line search); the env counts those world-steps instead (Sim/overflow_*) and logs them once.
        import mujoco_warp

        self.solver.mjw_model.opt.warn_overflow = 0
        bits = mujoco_warp.OverflowType
        self._overflow_bits = {"ls_iterations": int(bits.LS_ITERATIONS), "iterations": int(bits.ITERATIONS),
                               "capacity": int(bits.ALL & ~bits.LS_ITERATIONS & ~bits.ITERATIONS)}
        self.overflow_names = tuple(self._overflow_bits)
        self._overflow_warned = False
        self.state_0, self.state_1 = self.model.state(), self.model.state()
        self.control = self.model.control()
        newton.eval_fk(self.model, self.model.joint_q, self.model.joint_qd, self.state_0)

    def _build_buffers(self) -> None:
        import warp as wp

        W, J, dev = self.num_envs, self.num_actions, self.torch_device
        spec, layout = self.spec, self.layout
        wdev = self.model.device

        def wp_array(values, shape=None):
            arr = np.asarray(values, dtype=np.float32)
            return wp.array(arr if shape is None else np.broadcast_to(arr, shape).copy(), dtype=float, device=wdev)

        # Warp buffers the substep kernel reads; torch writes them through views before every graph replay.
        self._wp_tau_ff = wp.zeros((W, J), dtype=float, device=wdev)
        self._wp_q_target = wp.zeros((W, J), dtype=float, device=wdev)
        self._wp_tau = wp.zeros((W, J), dtype=float, device=wdev)
        self._wp_tau_pd = wp.zeros((W, J), dtype=float, device=wdev)
        self._wp_pd_weight = wp_array(np.zeros(J))
        self._wp_limit = wp_array([j.effort for j in spec.actuated_joints])
        if self.mode is ActionMode.POSITION:
            kp, kd = spec.per_joint(spec.kp), spec.per_joint(spec.kd)
        else:
            kp, kd = spec.per_joint(spec.prior_kp), spec.per_joint(spec.prior_kd)
        # per world and joint: the gains times the worlds' randomization factors (1 unless randomized)
        self._wp_kp, self._wp_kd = wp_array(kp, (W, J)), wp_array(kd, (W, J))
        self._wp_strength = wp_array(np.ones(J), (W, J))
        self._wp_contact = wp.zeros((W, layout.body_count), dtype=float, device=wdev)
        self._wp_reset_mask = wp.zeros(W, dtype=bool, device=wdev)
        self._wp_overflow = wp.zeros(W, dtype=wp.int32, device=wdev)
        self._wp_overflow_bits = wp.array(list(self._overflow_bits.values()), dtype=wp.int32, device=wdev)
        self._wp_overflow_counts = wp.zeros(len(self._overflow_bits), dtype=wp.int32, device=wdev)
        F = len(spec.feet)
        self._wp_foot_body = wp.array(np.asarray(layout.foot_bodies, dtype=np.int32), dtype=wp.int32, device=wdev)
        # per foot [s]: air time, contact time, last swing, last stance; one buffer, so that a reset is one fill
        self._wp_gait_times = wp.zeros((4, W, F), dtype=float, device=wdev)
        self._wp_gait_views = tuple(self._wp_gait_times[i] for i in range(4))  # (W, F) views for the kernel
        self._wp_last_contact = wp.ones((W, F), dtype=float, device=wdev)
        self._wp_touchdown_air = wp.zeros((W, F), dtype=float, device=wdev)

        view = wp.to_torch
        self.tau_ff, self.q_target = view(self._wp_tau_ff), view(self._wp_q_target)
        self.kp, self.kd = view(self._wp_kp), view(self._wp_kd)  # [N·m/rad], [N·m·s/rad], (W, J)
        self.motor_strength = view(self._wp_strength)  # factor on the applied torque, (W, J)
        self.effort_limit = view(self._wp_limit)  # [N·m], (J,)
        self._base_kp, self._base_kd = self.kp[0].clone(), self.kd[0].clone()
        self._kp_factor, self._kd_factor = torch.ones(W, J, device=dev), torch.ones(W, J, device=dev)
        self.joint_torque, self.joint_torque_pd = view(self._wp_tau), view(self._wp_tau_pd)
        self.pd_weight = view(self._wp_pd_weight)
        self.body_contact = view(self._wp_contact)
        self.reset_mask = view(self._wp_reset_mask)
        self.overflow_counts = view(self._wp_overflow_counts)  # world-steps at a solver limit, per category
        self.foot_gait_times = view(self._wp_gait_times)  # (4, W, F), the four below
        # [s] since the foot left the ground / touched down; of its last complete swing / stance, (W, F) each
        self.foot_air_time, self.foot_contact_time, self.foot_last_air_time, self.foot_last_stance_time = (
            self.foot_gait_times.unbind(0))
        self.last_foot_contact = view(self._wp_last_contact)  # 1 where the foot touched at the last step
        self.foot_touchdown_air_time = view(self._wp_touchdown_air)  # [s] of swings ending at this step, else 0
        # MuJoCo-Warp's acceleration warm start: per-world solver state that outlives a reset of joint_q/joint_qd
        self.solver_warmstart = view(self.solver.mjw_data.qacc_warmstart)
        self.joint_q = view(self.state_0.joint_q).view(W, layout.coord_count)
        self.joint_qd = view(self.state_0.joint_qd).view(W, layout.dof_count)
        self.body_q = view(self.state_0.body_q).view(W, layout.body_count, 7)
        self.body_qd = view(self.state_0.body_qd).view(W, layout.body_count, 6)

        def t(values):
            return torch.as_tensor(np.asarray(values), dtype=torch.float32, device=dev)

        self.default_joint_pos = t(spec.per_joint(spec.default_joint_pos))
        self.joint_lower = t([j.lower for j in spec.actuated_joints])
        self.joint_upper = t([j.upper for j in spec.actuated_joints])
        self.initial_q = t(initial_joint_q(spec))
        self.foot_index = torch.as_tensor(layout.foot_bodies, device=dev)
        self.termination_index = torch.as_tensor(layout.bodies(spec.termination_links), device=dev, dtype=torch.long)
        self.penalised_index = torch.as_tensor(layout.bodies(spec.penalised_links), device=dev, dtype=torch.long)

        # Constants live on the device from the start: a torch.tensor(...) built inside the step would be a
        # host-to-device copy, which waits for the queued GPU work every step.
        self._gravity_w = t([0.0, 0.0, -1.0]).expand(W, 3)
        c = self.cfg.commands
        self._command_low = t([c.lin_vel_x[0], c.lin_vel_y[0], c.ang_vel_z[0]])
        self._command_high = t([c.lin_vel_x[1], c.lin_vel_y[1], c.ang_vel_z[1]])
        self._obs_scale = {
            name: t(term.scale) if isinstance(term.scale, tuple) else float(term.scale)
            for name, term in terms.OBS_TERMS.items()
        }

        self.actions = torch.zeros(W, J, device=dev)
        self.last_actions = torch.zeros(W, J, device=dev)
        self.last_joint_vel = torch.zeros(W, J, device=dev)
        self.commands = torch.zeros(W, 3, device=dev)
        self.episode_length_buf = torch.zeros(W, dtype=torch.long, device=dev)
        self.reset_buf = torch.zeros(W, dtype=torch.bool, device=dev)
        self.time_out_buf = torch.zeros(W, dtype=torch.bool, device=dev)
        self.rew_buf = torch.zeros(W, device=dev)
        self.nonfinite_count = torch.zeros((), dtype=torch.long, device=dev)
        self.nonfinite_action_count = torch.zeros((), dtype=torch.long, device=dev)

        dt = self.sim_cfg.control_dt
        task = dict(self.cfg.rewards)
        if self.mode is ActionMode.POSITION:
            task.update(self.cfg.position_rewards)
        self.reward_weights = {n: w * dt for n, w in task.items() if w != 0.0}
        if self.reference is not None:
            self.reward_weights.update({
                n: w * dt * (self.cfg.imitation_scale if n in terms.IMITATION_EXP_TERMS else 1.0)
                for n, w in self.cfg.imitation_rewards.items() if w != 0.0})
        elif any(n in terms.IMITATION_TERMS for n in self.reward_weights):
            raise ValueError("imitation reward terms need imitation data (a reference)")
        self.episode_sums = {n: torch.zeros(W, device=dev) for n in self.reward_weights}
        self.shaping_targets = self._shaping_targets()
        # Sums of finished episodes since the last `pop_episode_stats` (one host read per PPO iteration).
        self._finished = {n: torch.zeros((), device=dev) for n in self.reward_weights}
        self._finished_count = torch.zeros((), device=dev)
        self._finished_length = torch.zeros((), device=dev)
        self._prior_abs = torch.zeros((), device=dev)
        self._policy_abs = torch.zeros((), device=dev)
        self._tracking_sq = torch.zeros((), device=dev)
        self._tracking_steps = 0
        self._termination_counts = torch.zeros(len(TERMINATIONS), dtype=torch.long, device=dev)
        self._velocity_error = torch.zeros(2, device=dev)  # sums over steps of the world-mean |error| (xy, yaw)
        self._metric_steps = 0

    def _shaping_targets(self) -> terms.ShapingTargets:
        """The shaping terms' targets for this robot: config values, the spec's nominal height, soft limits."""
        from decap_diff.robots.spec import nominal_base_height

        c = self.cfg.shaping
        middle = 0.5 * (self.joint_lower + self.joint_upper)
        half = 0.5 * (self.joint_upper - self.joint_lower) * c.soft_joint_limit
        return terms.ShapingTargets(
            base_height=c.base_height if c.base_height > 0 else nominal_base_height(self.spec),
            swing_height=c.swing_height,
            air_time=c.air_time_s,
            command_deadband=c.command_deadband,
            joint_soft_lower=middle - half,
            joint_soft_upper=middle + half,
        )

    def _build_reference(self) -> None:
        """Move the imitation data to the device, once; worlds gather their step from it."""
        self.trajectory = torch.zeros(self.num_envs, dtype=torch.long, device=self.torch_device)
        if self.reference is None:
            return
        ref = self.reference.validate("reference", self.spec.name, self.spec.joint_names, list(self.spec.feet))

        def t(a):
            return torch.as_tensor(np.asarray(a, dtype=np.float32), device=self.torch_device)

        self.ref_q, self.ref_base_height = t(ref.q_ref), t(ref.base_height)
        self.ref_foot_pos_b, self.ref_foot_height = t(ref.ee_pos_body), t(ref.foot_height)
        self.ref_commands = t(ref.commands)
        self.ref_length = ref.length

    # --- VecEnv contract ------------------------------------------------------------------------------------------

    def get_observations(self):
        from tensordict import TensorDict

        return TensorDict({"policy": self.obs_policy, "critic": self.obs_critic}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor):
        """Advance every world by one policy step.

        Args:
            actions: Raw policy outputs, shape (world_count, joint_count).

        Returns:
            (observations, rewards (W,), dones (W,), extras) as rsl-rl-lib expects; ``extras["time_outs"]`` marks
            episodes cut by the time limit.
        """
        self.begin_step()
        self.apply_actions(actions)
        self.simulate()
        self.count_step()
        return self.finish_step()

    # --- the step's phases: host work, device work, physics ---------------------------------------------------------
    #
    # `step` is `begin_step` (host) -> `apply_actions` (device) -> `simulate` (the substeps' graph) -> `count_step`
    # (host) -> `finish_step` (device). The two device phases touch no host state and read no device value on the
    # host, so they can be captured as CUDA graphs and replayed (`decap_diff.policies.rollout`): every buffer they
    # carry from one step to the next is written in place, and what they rebind (STEP_REBOUND) is the step's own
    # derived output. The host phases keep the counters and decide what depends on the global step.

    STEP_REBOUND = ("frame", "blown_up", "time_out_buf", "reset_buf", "obs_policy", "obs_critic")
    """Attributes that :meth:`finish_step` rebinds to new tensors at every step (the frame, the terminations, the
    observations); every other tensor attribute keeps its storage across steps. A replayed capture of the step writes
    the tensors made during its capture, so whoever replays it puts them back with :meth:`restore_step_outputs`."""

    def begin_step(self) -> None:
        """Host work before a step: this step's prior weight onto the device (a copy, no read of the device)."""
        if self.mode is ActionMode.DECAP_TORQUE:
            self._write_prior_weight()

    def apply_actions(self, actions: torch.Tensor) -> None:
        """Device work before the physics: the clean, clipped action into :attr:`actions`, and the torques, PD targets
        and PD weights the substeps read.

        Args:
            actions: Raw policy outputs, shape (world_count, joint_count).
        """
        # A non-finite action would reach the torque clamp as NaN (which Warp's clamp turns into a limit): the world's
        # action is rejected (zeroed) and counted instead (Sim/nonfinite_actions).
        bad = ~torch.isfinite(actions).all(dim=1, keepdim=True)
        self.nonfinite_action_count += bad.sum()
        clean = torch.where(bad, torch.zeros_like(actions), actions)
        self.actions.copy_(torch.clamp(clean, -self.cfg.action_clip, self.cfg.action_clip))
        self._apply_action()

    def simulate(self) -> None:
        """The physics of one policy step: ``sim.decimation`` substeps (one graph replay when ``sim.graph``)."""
        self._simulate()

    def count_step(self) -> None:
        """Host counters of a step, after its physics: the global step (which the prior schedule and the pushes read)
        and the steps the logged diagnostics average over."""
        self.global_step += 1
        self._metric_steps += 1
        if self.reference is not None:
            self._tracking_steps += 1

    def finish_step(self):
        """Device work after the physics: frame, terminations, rewards, diagnostics, resets, pushes, commands and
        observations; returns what :meth:`step` returns."""
        self.episode_length_buf += 1
        self._update_frame()
        self._check_terminations()
        self._compute_rewards()
        self._accumulate_diagnostics()
        self.last_actions.copy_(self.actions)
        self.last_joint_vel.copy_(self.frame.joint_vel)
        if self.auto_reset:
            self._reset_worlds(self.reset_buf)
        self._push()
        if self.cfg.commands.resample_s > 0 and self.reference is None:
            period = max(1, int(round(self.cfg.commands.resample_s / self.sim_cfg.control_dt)))
            self._resample_commands((self.episode_length_buf % period == 0) & (self.episode_length_buf > 0))
        self._update_frame()
        self._compute_observations()
        extras = {"time_outs": self.time_out_buf.clone(), "log": {}}
        return self.get_observations(), self.rew_buf.clone(), self.reset_buf.clone(), extras

    def regular_step(self) -> bool:
        """Whether the next step's host decisions are those of most steps: worlds reset automatically and no push is
        due. A captured step records one set of such decisions; the other steps run eagerly."""
        return self.auto_reset and not self._push_due(self.global_step + 1)

    def step_outputs(self) -> dict:
        """The tensors of :attr:`STEP_REBOUND` as they are bound now."""
        return {name: getattr(self, name) for name in self.STEP_REBOUND}

    def restore_step_outputs(self, outputs: dict) -> None:
        """Bind :attr:`STEP_REBOUND` to ``outputs`` (from :meth:`step_outputs`), e.g. after a graph replay."""
        for name, value in outputs.items():
            setattr(self, name, value)

    # --- the step, in order -------------------------------------------------------------------------------------

    def _apply_action(self) -> None:
        """Write the policy torque, PD target and PD weight the substeps read."""
        a = self.actions
        if self.mode is ActionMode.POSITION:
            self.tau_ff.zero_()
            torch.add(self.default_joint_pos, a, alpha=self.cfg.position_action_scale, out=self.q_target)
            self.pd_weight.fill_(1.0)
            return
        torch.mul(a, self.cfg.torque_action_scale, out=self.tau_ff)
        if self.mode is ActionMode.DECAP_TORQUE:
            self.q_target.copy_(self.reference_at(self.ref_q))  # the weight came in `begin_step`
        else:
            self.pd_weight.zero_()

    def _write_prior_weight(self) -> None:
        """w(t) of the schedule at the global step into the per-joint weight the substeps read (a host phase).

        One host-to-device copy of (joint_count,) floats, from pinned memory on CUDA: it does not wait for the queued
        work, and since it is no kernel argument, a captured step does not freeze it either. Its float32 values
        are those a fill with the schedule's host float gives.
        """
        w = self.schedule.weight(self.global_step)
        if isinstance(w, torch.Tensor) and w.numel() > 1:
            values = w.tolist()
            row = [values[g] for g in self.joint_groups(len(values))]
        else:
            row = [float(w)] * self.num_actions
        host = torch.tensor(row, dtype=torch.float32)
        if self.torch_device.type == "cuda":
            self.pd_weight.copy_(host.pin_memory(), non_blocking=True)
        else:
            self.pd_weight.copy_(host)

    def joint_groups(self, group_count: int) -> np.ndarray:
        """Joint -> schedule group: joints grouped by their position within each leg (e.g. hip/thigh/calf)."""
        per_leg = self.num_actions // len(self.spec.feet)
        return (np.arange(self.num_actions) % per_leg) % group_count

    def _substeps(self) -> None:
        import warp as wp

        from decap_diff.sim.kernels import (
            foot_air_time_kernel,
            ground_contact_kernel,
            overflow_count_kernel,
            overflow_or_kernel,
        )

        W, layout = self.num_envs, self.layout
        self._wp_overflow.zero_()
        for _ in range(self.sim_cfg.decimation):
            self._launch_torque()
            self.solver.step(self.state_0, self.state_1, self.control, None, self.sim_cfg.dt)
            wp.launch(overflow_or_kernel, dim=W, inputs=[self.solver.mjw_data.overflow], outputs=[self._wp_overflow],
                      device=self.model.device)
            self.state_0, self.state_1 = self.state_1, self.state_0
        data = self.solver.mjw_data
        self._wp_contact.zero_()
        wp.launch(
            ground_contact_kernel,
            dim=data.naconmax,
            inputs=[data.nacon, data.contact.geom, data.contact.dist, data.contact.worldid,
                    self.solver.mjc_geom_to_newton_shape, self.model.shape_body, layout.body_count,
                    self.cfg.contact_max_dist],
            outputs=[self._wp_contact],
            device=self.model.device,
        )
        air, contact, last_air, last_stance = self._wp_gait_views
        wp.launch(foot_air_time_kernel, dim=air.shape,
                  inputs=[self._wp_contact, self._wp_foot_body, self.sim_cfg.control_dt],
                  outputs=[air, contact, self._wp_last_contact, self._wp_touchdown_air, last_air, last_stance],
                  device=self.model.device)
        wp.launch(overflow_count_kernel, dim=(W, len(self.overflow_names)),
                  inputs=[self._wp_overflow, self._wp_overflow_bits], outputs=[self._wp_overflow_counts],
                  device=self.model.device)

    def _launch_torque(self) -> None:
        """The torque law of one substep (``kernels.joint_torque_kernel``) into ``control.joint_f``."""
        import warp as wp

        from decap_diff.sim.kernels import joint_torque_kernel

        layout = self.layout
        wp.launch(
            joint_torque_kernel,
            dim=(self.num_envs, self.num_actions),
            inputs=[self.state_0.joint_q, self.state_0.joint_qd, self._wp_tau_ff, self._wp_q_target, self._wp_kp,
                    self._wp_kd, self._wp_pd_weight, self._wp_strength, self._wp_limit, layout.coord_count,
                    FREE_COORDS, layout.dof_count, FREE_DOFS],
            outputs=[self.control.joint_f, self._wp_tau, self._wp_tau_pd],
            device=self.model.device,
        )

    def _simulate(self) -> None:
        import warp as wp

        if not self.sim_cfg.graph:
            self._substeps()
            return
        if self._graph is None:
            # Warm-up (compiles kernels, lets the solver allocate outside the capture), then capture; the warm-up
            # must not advance the worlds, so their state and the solver's warm start are put back afterwards.
            saved = [wp.clone(a) for a in self._warmup_state()]
            self._substeps()
            with wp.ScopedCapture(self.model.device) as capture:
                self._substeps()
            self._graph = capture.graph
            for array, copy in zip(self._warmup_state(), saved, strict=True):
                wp.copy(array, copy)
        wp.capture_launch(self._graph)

    def _warmup_state(self) -> list:
        s = self.state_0
        return [s.joint_q, s.joint_qd, s.body_q, s.body_qd, self.solver.mjw_data.qacc_warmstart, self._wp_gait_times,
                self._wp_last_contact, self._wp_overflow_counts]

    def reference_at(self, table: torch.Tensor, lag: int = 0) -> torch.Tensor:
        """Each world's entry of a (N, T, ...) reference table at its episode step minus ``lag`` (clamped).

        Entry k of the imitation data is the state the position policy reached after its (k+1)-th step. Before a
        step (episode step k) the prior's target is entry k; after it (the counter is k+1) the rewards compare
        the reached state with entry k too, so they read with ``lag=1``.
        """
        step = torch.clamp(self.episode_length_buf - lag, min=0, max=self.ref_length - 1)
        return table[self.trajectory, step]

    def _ground_height(self, xy: torch.Tensor) -> torch.Tensor:
        """Ground height under points (..., 2) [m]."""
        if self._height_grid is None:
            return torch.zeros(xy.shape[:-1], device=xy.device)
        ij = torch.floor((xy - self._height_origin) / self._height_cell).long()
        i = ij[..., 0].clamp(0, self._height_grid.shape[0] - 1)
        j = ij[..., 1].clamp(0, self._height_grid.shape[1] - 1)
        inside = (ij[..., 0] >= 0) & (ij[..., 0] < self._height_grid.shape[0]) & (ij[..., 1] >= 0) & (
            ij[..., 1] < self._height_grid.shape[1])
        return torch.where(inside, self._height_grid[i, j], torch.zeros_like(xy[..., 0]))

    @property
    def _height_grid(self):
        if not hasattr(self, "_height_grid_cache"):
            if self.terrain is None or self.terrain.is_flat:
                self._height_grid_cache = None
            else:
                self._height_grid_cache = torch.as_tensor(self.terrain.heights, dtype=torch.float32,
                                                          device=self.torch_device)
                self._height_origin = torch.as_tensor(self.terrain.origin, dtype=torch.float32,
                                                      device=self.torch_device)
                self._height_cell = float(self.terrain.cell)
        return self._height_grid_cache

    def _update_frame(self) -> None:
        """Derive every quantity the terms read from the state views (once per step)."""
        q, qd = self.joint_q, self.joint_qd
        quat = q[:, 3:7]
        gravity = self._gravity_w
        base_pos = q[:, :3]
        joint_pos = q[:, FREE_COORDS:]
        joint_vel = qd[:, FREE_DOFS:]
        feet = self.body_q[:, self.foot_index]
        foot_pos_w = feet[:, :, :3]
        foot_rel = foot_pos_w - base_pos[:, None, :]
        foot_pos_b = terms.quat_rotate_inverse(quat[:, None, :].expand(-1, foot_rel.shape[1], -1), foot_rel)
        contact = self.body_contact
        self.frame = terms.Frame(
            base_pos_w=base_pos,
            base_quat_w=quat,
            base_lin_vel_b=terms.quat_rotate_inverse(quat, qd[:, :3]),
            base_ang_vel_b=terms.quat_rotate_inverse(quat, qd[:, 3:6]),
            projected_gravity_b=terms.quat_rotate_inverse(quat, gravity),
            base_height=base_pos[:, 2] - self._ground_height(base_pos[:, :2]),
            joint_pos=joint_pos,
            joint_pos_rel=joint_pos - self.default_joint_pos,
            joint_vel=joint_vel,
            joint_acc=(joint_vel - self.last_joint_vel) / self.sim_cfg.control_dt,
            joint_torque=self.joint_torque,
            action=self.actions,
            last_action=self.last_actions,
            foot_pos_b=foot_pos_b,
            foot_height=foot_pos_w[:, :, 2] - self._ground_height(foot_pos_w[:, :, :2]),
            foot_vel_w=self.body_qd[:, self.foot_index, :3],
            foot_contact=contact[:, self.foot_index],
            penalised_contact=contact[:, self.penalised_index],
            commands=self.commands,
            foot_touchdown_air_time=self.foot_touchdown_air_time,
            foot_last_air_time=self.foot_last_air_time,
            foot_last_stance_time=self.foot_last_stance_time,
            shaping=self.shaping_targets,
        )
        if self.reference is not None:
            self.frame.ref_joint_pos = self.reference_at(self.ref_q, lag=1)
            self.frame.ref_base_height = self.reference_at(self.ref_base_height, lag=1)
            self.frame.ref_foot_pos_b = self.reference_at(self.ref_foot_pos_b, lag=1)
            self.frame.ref_foot_height = self.reference_at(self.ref_foot_height, lag=1)

    def _check_terminations(self) -> None:
        f = self.frame
        contact = torch.any(self.body_contact[:, self.termination_index] > 0, dim=1)
        roll, pitch = terms.roll_pitch(f.base_quat_w)
        tilted = (torch.abs(roll) > self.cfg.max_tilt) | (torch.abs(pitch) > self.cfg.max_tilt)
        # A world whose state is non-finite or whose joints spin past any physical speed has blown up: it is
        # reset, earns no reward for this step, and is counted (Sim/nonfinite_resets).
        finite = torch.isfinite(self.joint_q).all(dim=1) & torch.isfinite(self.joint_qd).all(dim=1)
        nonfinite = ~finite | (torch.nan_to_num(self.joint_qd, nan=0.0).abs().amax(dim=1) > self.cfg.blowup_speed)
        self.blown_up = nonfinite
        self.nonfinite_count += nonfinite.sum()
        self.time_out_buf = self.episode_length_buf >= self.max_episode_length
        self.reset_buf = contact | tilted | nonfinite | self.time_out_buf
        f.terminated = (contact | tilted | nonfinite).float()  # the failures (is_terminated), not the time limit
        # per cause (TERMINATIONS order); a world ending for two causes at once counts under both
        self._termination_counts += torch.stack([contact, tilted, nonfinite, self.time_out_buf]).sum(dim=1)

    def _compute_rewards(self) -> None:
        self.rew_buf.zero_()
        valid = (~self.blown_up).float()
        for name, weight in self.reward_weights.items():
            value = torch.nan_to_num(terms.REWARD_TERMS[name](self.frame), nan=0.0, posinf=0.0, neginf=0.0)
            value = value * (weight * valid)
            self.rew_buf += value
            self.episode_sums[name] += value

    def _accumulate_diagnostics(self) -> None:
        """Prior share of torque and joint tracking error, summed on the device for per-iteration logging."""
        self._prior_abs += self.joint_torque_pd.abs().mean()
        self._policy_abs += self.tau_ff.abs().mean()
        f = self.frame
        self._velocity_error += torch.stack([
            torch.linalg.vector_norm(f.commands[:, :2] - f.base_lin_vel_b[:, :2], dim=1).mean(),
            (f.commands[:, 2] - f.base_ang_vel_b[:, 2]).abs().mean()])
        if self.reference is not None:  # the steps these sums cover are counted on the host (count_step)
            self._tracking_sq += torch.mean((self.frame.joint_pos - self.frame.ref_joint_pos) ** 2)

    def _reset_worlds(self, mask: torch.Tensor) -> None:
        """Reset the worlds where ``mask`` is set, on the device; other worlds are left bit-identical."""
        W, J, dev, g = self.num_envs, self.num_actions, self.torch_device, self.generator
        lo, hi = self.cfg.reset_joint_scale
        scale = lo + (hi - lo) * torch.rand(W, J, device=dev, generator=g)
        new_q = self.initial_q.expand(W, -1).clone()
        new_q[:, FREE_COORDS:] = torch.clamp(self.default_joint_pos * scale, self.joint_lower, self.joint_upper)
        v = self.cfg.reset_base_vel
        new_qd = torch.zeros(W, self.layout.dof_count, device=dev)
        new_qd[:, :FREE_DOFS] = v * (2 * torch.rand(W, FREE_DOFS, device=dev, generator=g) - 1)
        m = mask[:, None]
        self.joint_q.copy_(torch.where(m, new_q, torch.nan_to_num(self.joint_q)))
        self.joint_qd.copy_(torch.where(m, new_qd, torch.nan_to_num(self.joint_qd)))
        self.reset_mask.copy_(mask)
        self._refresh_bodies()
        # MuJoCo-Warp keeps its own per-world solver state across steps (the acceleration warm start): after a blow-up
        # it stays NaN and would poison the reset world on every later step, so it is cleared with the world. (One
        # masked fill; Newton's SolverMuJoCo.reset clears more buffers but cost 0.3 of the env's H200 step rate.)
        self.solver_warmstart.masked_fill_(m, 0.0)
        self.foot_gait_times.masked_fill_(m[None], 0.0)
        self.last_foot_contact.masked_fill_(m, 1.0)
        self._randomize_reset(m)

        done = mask.float()
        for name, sums in self.episode_sums.items():
            self._finished[name] += torch.sum(sums * done)
            sums.mul_(1.0 - done)
        self._finished_count += done.sum()
        self._finished_length += torch.sum(self.episode_length_buf * done)
        self.episode_length_buf.mul_(~mask)
        self.actions.mul_(1.0 - m.float())
        self.last_actions.mul_(1.0 - m.float())
        self.last_joint_vel.mul_(1.0 - m.float())
        if self.reference is not None:
            draw = torch.randint(0, self.ref_q.shape[0], (W,), device=dev, generator=g)
            self.trajectory.copy_(torch.where(mask, draw, self.trajectory))
        self._resample_commands(mask)

    def _refresh_bodies(self) -> None:
        """Forward kinematics for the reset worlds so body poses match the new coordinates."""
        import newton

        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0,
                       mask=self._wp_reset_mask)

    def _resample_commands(self, mask: torch.Tensor) -> None:
        if self.reference is not None:
            self.commands.copy_(self.reference_at(self.ref_commands))
            return
        W, g = self.num_envs, self.generator
        lo, hi = self._command_low, self._command_high
        draw = lo + (hi - lo) * torch.rand(W, 3, device=self.torch_device, generator=g)
        self.commands.copy_(torch.where(mask[:, None], draw, self.commands))

    def _compute_observations(self) -> None:
        if self.reference is not None:
            self.commands.copy_(self.reference_at(self.ref_commands))
        self.obs_policy = self._observation(self.cfg.policy_obs, self.cfg.randomization.obs_noise)
        self.obs_critic = self._observation(self.cfg.critic_obs)

    def _observation(self, names: list[str], noise: dict[str, float] | None = None) -> torch.Tensor:
        """The terms ``names`` scaled and concatenated; ``noise`` adds U(-n, n) per term (before its scale)."""
        parts = []
        for name in names:
            value = terms.OBS_TERMS[name].fn(self.frame)
            amplitude = (noise or {}).get(name, 0.0)
            if amplitude:
                value = value + uniform(-amplitude, amplitude, value.shape, self.generator, self.torch_device)
            parts.append(value * self._obs_scale[name])
        return torch.clamp(torch.cat(parts, dim=1), -self.cfg.obs_clip, self.cfg.obs_clip)

    # --- randomization (decap_diff.sim.randomization) -------------------------------------------------------------

    def _randomize_startup(self) -> None:
        """Per-world friction and added base mass, drawn once (nothing is drawn for an identity range)."""
        import newton
        import warp as wp

        r, W, dev, g = self.cfg.randomization, self.num_envs, self.torch_device, self.generator
        if varies(r, "friction"):
            self.friction = uniform(*r.friction, (W,), g, dev)
            # every geom of a world, the ground's too: MuJoCo takes the larger friction of a contact's two geoms
            wp.to_torch(self.solver.mjw_model.geom_friction)[:, :, 0] = self.friction[:, None]
        if varies(r, "added_base_mass"):
            self.added_base_mass = uniform(*r.added_base_mass, (W,), g, dev)
            mass = wp.to_torch(self.model.body_mass).view(W, self.layout.body_count)
            inv_mass = wp.to_torch(self.model.body_inv_mass).view(W, self.layout.body_count)
            base = self.layout.base_body
            mass[:, base] += self.added_base_mass
            inv_mass[:, base] = 1.0 / mass[:, base]
            self.solver.notify_model_changed(newton.ModelFlags.BODY_INERTIAL_PROPERTIES)

    def _randomize_reset(self, mask: torch.Tensor) -> None:
        """Motor strength and PD gain factors of the worlds in ``mask`` (W, 1); identity ranges draw nothing."""
        r, W, J, dev, g = self.cfg.randomization, self.num_envs, self.num_actions, self.torch_device, self.generator
        if varies(r, "motor_strength"):
            self.motor_strength.copy_(torch.where(mask, uniform(*r.motor_strength, (W, J), g, dev),
                                                  self.motor_strength))
        if varies(r, "kp_factor") or varies(r, "kd_factor"):
            self._kp_factor.copy_(torch.where(mask, uniform(*r.kp_factor, (W, J), g, dev), self._kp_factor))
            self._kd_factor.copy_(torch.where(mask, uniform(*r.kd_factor, (W, J), g, dev), self._kd_factor))
            torch.mul(self._base_kp, self._kp_factor, out=self.kp)
            torch.mul(self._base_kd, self._kd_factor, out=self.kd)

    def _push_due(self, step: int) -> bool:
        """Whether a push happens at the end of the step that brings the global step to ``step``."""
        r = self.cfg.randomization
        if not pushes(r):
            return False
        interval = max(1, int(round(r.push_interval_s / self.sim_cfg.control_dt)))
        return step % interval == 0

    def _push(self) -> None:
        """Every ``push_interval_s``: set every world's base velocity in x and y to U(-v, v) (legged_gym)."""
        import newton

        if not self._push_due(self.global_step):
            return
        v = self.cfg.randomization.push_max_vel
        self.joint_qd[:, :2] = uniform(-v, v, (self.num_envs, 2), self.generator, self.torch_device)
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0)

    def set_pd_gains(self, kp, kd, torque_limits=None) -> None:
        """Set the PD gains (and torque limits) the substeps use, env joint order, each shape (J,) or (W, J).

        Randomized gain factors, if any, keep multiplying the new gains.

        Args:
            kp: Stiffness [N·m/rad].
            kd: Damping [N·m·s/rad].
            torque_limits: Symmetric torque limits [N·m], shape (J,); ``None`` keeps the spec's effort limits.
        """
        def t(values):
            return torch.as_tensor(np.asarray(values), dtype=torch.float32, device=self.torch_device)

        self._base_kp, self._base_kd = t(kp), t(kd)
        torch.mul(self._base_kp, self._kp_factor, out=self.kp)
        torch.mul(self._base_kd, self._kd_factor, out=self.kd)
        if torque_limits is not None:
            self.effort_limit.copy_(t(torque_limits))

    def set_commands(self, commands: torch.Tensor) -> None:
        """Set every world's command (v_x, v_y [m/s], ω_z [rad/s]), shape (world_count, 3), and refresh the
        observations; with ``commands.resample_s = 0`` they stay until a world resets."""
        self.commands.copy_(commands)
        self._update_frame()
        self._compute_observations()

    # --- layout and logging ---------------------------------------------------------------------------------------

    def observation_layout(self, names: list[str] | None = None) -> list[dict]:
        """The policy observation layout for a bundle: ordered terms with dim, scale and clip."""
        out = []
        for name in names or self.cfg.policy_obs:
            term = terms.OBS_TERMS[name]
            dim = term.dim(self.num_actions, len(self.spec.feet))
            scale = list(term.scale) if isinstance(term.scale, tuple) else float(term.scale)
            out.append({"name": name, "dim": dim, "scale": scale, "clip": None})
        return out

    def pop_episode_stats(self) -> dict[str, float]:
        """Per-term mean episode sums of the episodes finished since the last call, plus diagnostics (one sync)."""
        count = self._finished_count.clamp(min=1.0)
        stats = {f"Episode_Reward/{n}": self._finished[n] / count for n in self._finished}
        stats["Episode/length"] = self._finished_length / count
        stats["Episode/finished"] = self._finished_count.clone()
        if self.mode is ActionMode.DECAP_TORQUE:
            total = self._prior_abs + self._policy_abs
            stats["Prior/share_of_torque"] = self._prior_abs / torch.clamp(total, min=1e-9)
        stats["Sim/nonfinite_resets"] = self.nonfinite_count.clone()
        stats["Sim/nonfinite_actions"] = self.nonfinite_action_count.clone()
        for index, name in enumerate(self.overflow_names):
            stats[f"Sim/overflow_{name}"] = self.overflow_counts[index]  # cumulative world-steps, like nonfinite_resets
        if self._tracking_steps:
            stats["Imitation/joint_rmse"] = torch.sqrt(self._tracking_sq / self._tracking_steps)
        for index, name in enumerate(TERMINATIONS):
            stats[f"Episode_Termination/{name}"] = self._termination_counts[index]
        if self._metric_steps:
            stats["Metrics/error_vel_xy"] = self._velocity_error[0] / self._metric_steps
            stats["Metrics/error_vel_yaw"] = self._velocity_error[1] / self._metric_steps
        values = torch.stack([torch.as_tensor(v, dtype=torch.float32, device=self.torch_device)
                              for v in stats.values()]).cpu().tolist()
        for v in self._finished.values():
            v.zero_()
        for v in (self._finished_count, self._finished_length, self._prior_abs, self._policy_abs, self._tracking_sq,
                  self._termination_counts, self._velocity_error):
            v.zero_()
        self._tracking_steps = self._metric_steps = 0
        out = dict(zip(stats, values, strict=True))
        if not self._overflow_warned and any(out[f"Sim/overflow_{n}"] > 0 for n in self.overflow_names):
            self._overflow_warned = True
            log.warning("MuJoCo-Warp reached a solver limit (world-steps so far: %s; sim.iterations=%d, "
                        "sim.ls_iterations=%d); counted from now on as Sim/overflow_* and not printed again",
                        {n: int(out[f"Sim/overflow_{n}"]) for n in self.overflow_names}, self.sim_cfg.iterations,
                        self.sim_cfg.ls_iterations)
        return out

    @property
    def prior_weight(self) -> float:
        """Current mean prior weight (0 for modes without a prior)."""
        if self.mode is not ActionMode.DECAP_TORQUE:
            return 0.0
        w = self.schedule.weight(self.global_step)
        return float(w.mean()) if isinstance(w, torch.Tensor) else float(w)

