"""Warp kernels of the physics substep: the joint torque law and ground-contact flags.

They run inside the captured CUDA graph (or the plain CPU loop), so they read only device arrays.
"""

from __future__ import annotations

import warp as wp


@wp.func
def pd_torque(q_target: float, q: float, qd: float, kp: float, kd: float) -> float:
    """The prior's PD torque ``kp * (q_target - q) - kd * qd`` [N·m] (unweighted)."""
    return kp * (q_target - q) - kd * qd


@wp.func
def applied_torque(tau_feedforward: float, pd: float, weight: float, strength: float, limit: float) -> float:
    """The library's one torque law: ``clamp(k * (tau_ff + w * pd), -limit, limit)`` [N·m].

    ``tau_ff`` is the policy's torque (a·s; 0 for position actions), ``pd`` the PD torque of :func:`pd_torque`, ``w``
    its weight (DecAP's w(t); 1 for position actions, 0 for plain torque), ``k`` the motor strength (1 unless
    randomized). Used by :func:`joint_torque_kernel` (training) and by the differentiable rollout
    (``sim/diff.py``); :func:`decap_diff.priors.prior.applied_torque` is the same law for NumPy and torch.
    """
    return wp.clamp(strength * (tau_feedforward + weight * pd), -limit, limit)


@wp.kernel
def joint_torque_kernel(
    joint_q: wp.array[float],
    joint_qd: wp.array[float],
    tau_feedforward: wp.array2d[float],
    q_target: wp.array2d[float],
    kp: wp.array2d[float],
    kd: wp.array2d[float],
    pd_weight: wp.array[float],
    motor_strength: wp.array2d[float],
    effort_limit: wp.array[float],
    coord_count: int,
    coord_offset: int,
    dof_count: int,
    dof_offset: int,
    joint_f: wp.array[float],
    tau_applied: wp.array2d[float],
    tau_pd: wp.array2d[float],
):
    """``tau = clamp(k * (tau_ff + w * (kp * (q_target - q) - kd * qd)), -limit, limit)`` for every world and joint.

    One law covers every action mode: position (tau_ff = 0, w = 1), torque (w = 0) and DecAP (tau_ff = a·s,
    w = prior weight, q_target = reference). Launched with dim (world_count, joint_count).

    Args:
        joint_q: Joint coordinates, flat (world_count * coord_count,).
        joint_qd: Joint velocities [rad/s], flat (world_count * dof_count,).
        tau_feedforward: Policy torque held over the substeps [N·m], (world_count, joint_count).
        q_target: PD target angles [rad], (world_count, joint_count).
        kp: PD stiffness [N·m/rad], (world_count, joint_count).
        kd: PD damping [N·m·s/rad], (world_count, joint_count).
        pd_weight: Weight of the PD term per joint, (joint_count,).
        motor_strength: Factor k on the torque (1 unless randomized), (world_count, joint_count).
        effort_limit: Torque limit per joint [N·m], (joint_count,).
        coord_count: Joint coordinates per world.
        coord_offset: Index of the first actuated coordinate within a world (after the free joint).
        dof_count: DoFs per world.
        dof_offset: Index of the first actuated DoF within a world.
        joint_f: Output generalized forces, flat (world_count * dof_count,).
        tau_applied: Output applied torque [N·m], (world_count, joint_count).
        tau_pd: Output weighted PD part before clamping [N·m], (world_count, joint_count).
    """
    world, j = wp.tid()
    q = joint_q[world * coord_count + coord_offset + j]
    qd = joint_qd[world * dof_count + dof_offset + j]
    pd = pd_torque(q_target[world, j], q, qd, kp[world, j], kd[world, j])
    tau = applied_torque(tau_feedforward[world, j], pd, pd_weight[j], motor_strength[world, j], effort_limit[j])
    joint_f[world * dof_count + dof_offset + j] = tau
    tau_applied[world, j] = tau
    tau_pd[world, j] = pd_weight[j] * pd


@wp.kernel
def ground_contact_kernel(
    contact_count: wp.array[int],
    contact_geom: wp.array[wp.vec2i],
    contact_dist: wp.array[float],
    contact_world: wp.array[int],
    geom_to_shape: wp.array2d[wp.int32],
    shape_body: wp.array[wp.int32],
    body_count: int,
    max_dist: float,
    in_contact: wp.array2d[float],
):
    """Mark every robot body touching something (robot-robot contacts are filtered, so: the ground).

    Launched over the contact capacity; entries past the active count are skipped.

    Args:
        contact_count: Active contacts, (1,).
        contact_geom: MuJoCo geom pair per contact.
        contact_dist: Signed distance per contact [m]; negative is penetration.
        contact_world: World per contact.
        geom_to_shape: MuJoCo geom -> Newton shape, (world_count, geom_count).
        shape_body: Newton shape -> global body index (-1 for static ground).
        body_count: Bodies per world.
        max_dist: Contacts with distance above this are ignored [m].
        in_contact: Output flags, (world_count, body_count); must be zeroed before launch.
    """
    tid = wp.tid()
    if tid >= contact_count[0]:
        return
    if contact_dist[tid] > max_dist:
        return
    world = contact_world[tid]
    pair = contact_geom[tid]
    for k in range(2):
        geom = pair[k]
        if geom >= 0:
            shape = geom_to_shape[world, geom]
            if shape >= 0:
                body = shape_body[shape]
                if body >= 0:
                    in_contact[world, body - world * body_count] = 1.0


@wp.kernel
def overflow_or_kernel(overflow: wp.array[wp.int32], accumulated: wp.array[wp.int32]):
    """OR one substep's MuJoCo-Warp overflow bits (``OverflowType``, per world) into a per-policy-step mask."""
    world = wp.tid()
    accumulated[world] = accumulated[world] | overflow[world]


@wp.kernel
def overflow_count_kernel(accumulated: wp.array[wp.int32], category_bits: wp.array[wp.int32],
                          counts: wp.array[wp.int32]):
    """Count the worlds whose policy-step overflow mask has any bit of each category (one count per category).

    Launched with dim (world_count, category_count); ``counts`` accumulates over steps until it is zeroed.
    """
    world, category = wp.tid()
    if accumulated[world] & category_bits[category] != 0:
        wp.atomic_add(counts, category, 1)


@wp.kernel
def foot_air_time_kernel(
    in_contact: wp.array2d[float],
    foot_body: wp.array[wp.int32],
    dt: float,
    air_time: wp.array2d[float],
    contact_time: wp.array2d[float],
    last_contact: wp.array2d[float],
    touchdown_air_time: wp.array2d[float],
    last_air_time: wp.array2d[float],
    last_stance_time: wp.array2d[float],
):
    """Advance each foot's air and contact time by one policy period; report the swings and stances that just ended.

    A foot in the air for k policy steps that touches down at the next one reports (k + 1) periods (the flight
    between its last and its first contact sample) in ``touchdown_air_time`` at that step and keeps it in
    ``last_air_time``; every other entry of ``touchdown_air_time`` is 0. A stance of k contact samples ends the same
    way at lift-off, in ``last_stance_time`` (Isaac Lab's contact sensor's last air and contact times). Launched
    with dim (world_count, foot_count) once per policy step, after the contact flags.

    Args:
        in_contact: Ground-contact flag per body, (world_count, body_count).
        foot_body: Body index (within a world) of each foot, (foot_count,).
        dt: Policy period [s].
        air_time: Seconds since each foot left the ground (0 in contact), (world_count, foot_count); updated.
        contact_time: Seconds since each foot touched down (0 in the air), (world_count, foot_count); updated.
        last_contact: Contact flag of the previous policy step, (world_count, foot_count); updated.
        touchdown_air_time: Output [s], (world_count, foot_count).
        last_air_time: Duration of each foot's last complete swing [s]; updated at touch-downs.
        last_stance_time: Duration of each foot's last complete stance [s]; updated at lift-offs.
    """
    world, foot = wp.tid()
    contact = in_contact[world, foot_body[foot]] > 0.0
    air = air_time[world, foot] + dt
    stance = contact_time[world, foot] + dt
    touchdown_air_time[world, foot] = 0.0
    if contact:
        if last_contact[world, foot] == 0.0:
            touchdown_air_time[world, foot] = air
            last_air_time[world, foot] = air
        air_time[world, foot] = 0.0
        contact_time[world, foot] = stance
        last_contact[world, foot] = 1.0
    else:
        if last_contact[world, foot] == 1.0:
            last_stance_time[world, foot] = stance
        air_time[world, foot] = air
        contact_time[world, foot] = 0.0
        last_contact[world, foot] = 0.0
