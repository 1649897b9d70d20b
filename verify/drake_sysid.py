"""Open-loop DecAP rollouts in the Drake twin: the reference ``python -m decap_diff.sim.sysid --reference drake``
fits the differentiable twin to (instead of MuJoCo-Warp, the training simulator).

:class:`DrakeRollout` is a :class:`decap_diff.sim.sysid.ReferenceRollout`, as the training simulator is: states and
inputs in Newton's layout, the DecAP law ``clamp(tau_policy + w (Kp (q_ref - q) - Kd qd), -effort, effort)``
evaluated once per Drake step from the state at its start (as the training simulator evaluates it once per 5 ms
step), and the joint coordinates after every step. The plant is :func:`verify.drake_plant.build_twin`'s (SAP, point
contact, flat ground) with its joint PD removed, so that the law above is the only actuation, and the training
config's armature floor.

State conventions: Newton's free joint has ``joint_q = [p_W (3), quaternion x y z w]`` of the base origin and
``joint_qd = [v_W of the base's centre of mass (3), omega_W (3)]``; Drake's floating base takes the pose and the
spatial velocity of the body origin, ``v_origin = v_com - omega x (R p_com)``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from decap_diff.robots.spec import RobotSpec
from decap_diff.sim.model import FREE_COORDS, FREE_DOFS, SimCfg
from decap_diff.sim.sysid import ReferenceRollout


class DrakeRollout(ReferenceRollout):
    """Open-loop DecAP rollouts of ``sim.world_count`` states, one after another, in one Drake plant.

    Args:
        spec: The robot (its committed SDF).
        sim: ``dt`` (the Drake step [s]), ``decimation`` (Drake steps per policy step), ``min_armature`` and
            ``world_count`` (states per rollout); the rest is unused.
    """

    def __init__(self, spec: RobotSpec, sim: SimCfg) -> None:
        from pydrake.systems.analysis import Simulator

        from verify.drake_plant import build_twin
        from verify.rollout import quiet_half_space_warning

        quiet_half_space_warning()
        self.spec = spec
        self.sim_cfg = dataclasses.replace(sim, graph=False)
        self.twin = twin = build_twin(spec, dt=sim.dt, pd_gains={name: (0.0, 0.0) for name in spec.joint_names},
                                      min_armature=sim.min_armature)
        plant = self.plant = twin.plant
        self.context = twin.diagram.CreateDefaultContext()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        instance = [int(i) for i in plant.GetJointActuatorIndices()
                    if plant.get_joint_actuator(i).model_instance() == twin.robot]
        self._input_index = np.array([instance.index(int(a)) for a in twin.actuator_index])
        self._actuation = np.zeros(len(instance))
        self._actuation_value = plant.get_actuation_input_port(twin.robot).FixValue(self.plant_context,
                                                                                    self._actuation)
        self.base = plant.GetBodyByName(spec.base, twin.robot)
        self._com_b = np.asarray(self.base.CalcCenterOfMassInBodyFrame(self.plant_context))
        self._kp = spec.per_joint(spec.prior_kp)
        self._kd = spec.per_joint(spec.prior_kd)
        self._effort = np.array([j.effort for j in spec.actuated_joints])
        self.simulator = Simulator(twin.diagram, self.context)
        self._final: tuple[np.ndarray, np.ndarray] | None = None

    def set_state(self, joint_q: np.ndarray, joint_qd: np.ndarray) -> None:
        """One world's state in Newton's layout, shapes (7 + J,) and (6 + J,), into the plant."""
        from pydrake.common.eigen_geometry import Quaternion
        from pydrake.math import RigidTransform
        from pydrake.multibody.math import SpatialVelocity

        plant, context = self.plant, self.plant_context
        x, y, z, w = joint_q[3:7] / np.linalg.norm(joint_q[3:7])
        pose = RigidTransform(Quaternion(w, x, y, z), joint_q[:3])
        plant.SetFreeBodyPose(context, self.base, pose)
        q = plant.GetPositions(context)
        q[self.twin.q_index] = joint_q[FREE_COORDS:]
        plant.SetPositions(context, q)
        v_com, omega = joint_qd[:3], joint_qd[3:6]
        v_origin = v_com - np.cross(omega, pose.rotation().matrix() @ self._com_b)
        plant.SetFreeBodySpatialVelocity(context, self.base, SpatialVelocity(w=omega, v=v_origin))
        v = plant.GetVelocities(context)
        v[self.twin.v_index] = joint_qd[FREE_DOFS:]
        plant.SetVelocities(context, v)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The plant's state in Newton's layout: ``joint_q`` (7 + J,) and ``joint_qd`` (6 + J,), float64."""
        plant, context = self.plant, self.plant_context
        pose = plant.EvalBodyPoseInWorld(context, self.base)
        velocity = plant.EvalBodySpatialVelocityInWorld(context, self.base)
        w, x, y, z = pose.rotation().ToQuaternion().wxyz()
        omega = np.asarray(velocity.rotational())
        v_com = np.asarray(velocity.translational()) + np.cross(omega, pose.rotation().matrix() @ self._com_b)
        q, v = plant.GetPositions(context), plant.GetVelocities(context)
        joint_q = np.concatenate([pose.translation(), [x, y, z, w], q[self.twin.q_index]])
        return joint_q, np.concatenate([v_com, omega, v[self.twin.v_index]])

    def rollout(self, joint_q, joint_qd, q_ref, tau_policy, weight: float, steps: int) -> np.ndarray:
        """Joint coordinates after each of ``steps`` Drake steps, shape (steps + 1, W, 7 + J) (start first).

        Args:
            joint_q, joint_qd: Start states, shapes (W, 7 + J), (W, 6 + J).
            q_ref, tau_policy: Per policy step (``decimation`` Drake steps), shape (S, W, J) with
                S >= steps / decimation.
            weight: Prior weight (one for all joints).
        """
        joint_q, joint_qd = np.asarray(joint_q, np.float64), np.asarray(joint_qd, np.float64)
        q_ref, tau_policy = np.asarray(q_ref, np.float64), np.asarray(tau_policy, np.float64)
        W, decimation = self.world_count, self.sim_cfg.decimation
        out = np.zeros((steps + 1, W, joint_q.shape[1]))
        final_q, final_qd = np.zeros_like(joint_q), np.zeros_like(joint_qd)
        for world in range(W):
            self.context.SetTime(0.0)
            self.set_state(joint_q[world], joint_qd[world])
            self.simulator.Initialize()
            q, qd = self.state()
            out[0, world] = q
            for k in range(steps):
                s = k // decimation
                prior = self._kp * (q_ref[s, world] - q[FREE_COORDS:]) - self._kd * qd[FREE_DOFS:]
                tau = np.clip(tau_policy[s, world] + weight * prior, -self._effort, self._effort)
                self._actuation[self._input_index] = tau
                self._actuation_value.GetMutableData().get_mutable_value().SetFromVector(self._actuation)
                self.simulator.AdvanceTo((k + 1) * self.dt)
                q, qd = self.state()
                out[k + 1, world] = q
            final_q[world], final_qd[world] = q, qd
        self._final = (final_q, final_qd)
        return out

    def final_state(self) -> tuple[np.ndarray, np.ndarray]:
        """``(joint_q, joint_qd)`` of every world after the latest :meth:`rollout`, float64."""
        if self._final is None:
            raise RuntimeError("no rollout yet")
        return self._final
