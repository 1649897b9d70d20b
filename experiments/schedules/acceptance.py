"""The learnable schedule's acceptance with the closed loop and the calibrated twin (CPU).

    python experiments/schedules/acceptance.py [--robot go1] [--updates 5] [--out FILE]

Issue 17, item 3: (a) constant gradients of -0.001 and -0.01 must learn different curves; (b) with the defaults
(``LearnableSchedule`` lr 0.5, weight_penalty 0.1, the curve starting as the paper's exponential), where the policy
cannot track the reference alone the learned weight must stay above the exponential curve, and where it tracks
alone fall below it. (b) runs the trainer's own ``ScheduleUpdater`` on a 2-world Go1 torque env: the twin is the robot
config's calibrated one (``train.learnable.twin``, stepped as the training simulator), the horizon the default
0.05 s, ``closed_loop`` on, so the actor is evaluated at every policy step on the twin's observation. The actors:

- *cannot track*: the reference is the default pose with the knees 0.3 rad further bent; the actor is a weak PD
  (``--weak-gain`` 0.1 x the prior's gains) towards it, computed from the observation (joint_pos_rel, joint_vel);
- *tracks alone*: the robot settles under the full prior for 1 s, the reference is the pose it then holds, and the
  actor applies the prior's holding torque plus a PD (``--strong-gain`` 2 x the prior's gains) towards that pose.

Each setting starts from a fresh schedule at global step 600 and takes ``--updates`` updates.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

import numpy as np
import torch

STEP = 600  # global policy step of the updates (a quarter of the deadline)
DEADLINE = 2400


def constant_gradient_curves() -> dict:
    """(a): the default learnable schedule fed constant dL^/dw of -0.001 and -0.01, 20 updates at 240 + 24 k."""
    from decap_diff.priors import LearnableSchedule

    steps = list(range(0, DEADLINE + 1, 240))
    curves = {}
    for gradient in (-0.001, -0.01):
        schedule = LearnableSchedule(deadline_step=DEADLINE)
        for k in range(20):
            schedule.update_from_gradient(240 + 24 * k, gradient)
        curves[str(gradient)] = [float(schedule.weight(s)) for s in steps]
    a, b = np.array(curves["-0.001"]), np.array(curves["-0.01"])
    return {"steps": steps, "curves": curves, "max_difference": float(np.abs(a - b).max()),
            "different": bool(np.abs(a - b).max() > 1e-3)}


def _setting(robot: str, tracks_alone: bool, updates: int, gain: float) -> dict:
    """(b): one setting's updates through the trainer's ScheduleUpdater; returns the scalars and the weights."""
    from decap_diff.conf.schema import LearnableUpdateCfg
    from decap_diff.imitation import standing_reference
    from decap_diff.learnable import ScheduleUpdater
    from decap_diff.priors import ConstantSchedule, ScheduleCfg, make_schedule
    from decap_diff.robots import get_spec
    from decap_diff.sim.env import EnvCfg, LeggedEnv
    from decap_diff.sim.model import SimCfg
    from decap_diff.sim.sysid import robot_twin

    spec = get_spec(robot)
    twin, training_sim = robot_twin(robot)
    sim = SimCfg(device="cpu", world_count=2, min_armature=training_sim.min_armature)
    reference = standing_reference(spec, steps=50, dt=sim.control_dt)
    if not tracks_alone:
        reference.q_ref[..., 2::3] -= 0.3  # knees (calf joints) 0.3 rad further bent
    schedule = make_schedule(ScheduleCfg(name="learnable", learnable_init="exponential", deadline_step=DEADLINE))
    exponential = make_schedule(ScheduleCfg(name="learnable", learnable_init="exponential", deadline_step=DEADLINE))
    env = LeggedEnv(EnvCfg(robot=robot, action_mode="decap_torque"), sim, reference=reference,
                    schedule=ConstantSchedule(1.0))
    for _ in range(50):  # 1 s under the full prior
        env.step(torch.zeros(env.num_envs, spec.dof_count))
    env.schedule = schedule
    scale = env.cfg.torque_action_scale
    default_pose = torch.as_tensor(spec.per_joint(spec.default_joint_pos), dtype=torch.float32)
    kp, kd = env.kp[0].float(), env.kd[0].float()
    if tracks_alone:
        held = env.joint_q[:, 7:].mean(dim=0).clone()
        holding = (kp * (env.reference_at(env.ref_q)[0] - held)).float()  # the prior's torque at the held pose
        env.ref_q[:] = held
        target, feedforward = held, holding
    else:
        target, feedforward = env.reference_at(env.ref_q)[0].float(), torch.zeros(spec.dof_count)

    def actor(obs):
        observation = obs["policy"]
        q = default_pose + observation[:, 6:18]
        qd = observation[:, 18:30] / 0.05  # joint_vel is observed x 0.05
        return (feedforward + gain * (kp * (target - q) - kd * qd)) / scale

    env.global_step = STEP
    updater = ScheduleUpdater(env, LearnableUpdateCfg(worlds=2, twin=twin))
    rows = []
    for _ in range(updates):
        start = time.perf_counter()
        scalars = updater.update(actor, schedule)
        rows.append({key.split("/")[1]: float(value) for key, value in scalars.items()} | {
            "weight_at_step": float(schedule.weight(STEP)), "wall_s": time.perf_counter() - start})
    prior_free = rows[-1]["loss_prior_free"]
    actor_text = f"holding torque + PD at {gain:g} x the prior's gains" if tracks_alone else (
        f"PD at {gain:g} x the prior's gains")
    return {"tracks_alone": tracks_alone, "actor": actor_text, "gain": gain, "horizon_s": updater.rollout.cfg.horizon,
            "closed_loop": updater.cfg.closed_loop, "twin": {k: getattr(updater.rollout.cfg, k) for k in (
                "contact_ke", "contact_kf", "contact_mu", "armature_scale", "joint_friction", "torque_hold",
                "loss_every", "position_lead", "min_armature")},
            "prior_free_joint_rmse_rad": float(np.sqrt(prior_free)), "updates": rows,
            "weight_at_step": float(schedule.weight(STEP)), "exponential_at_step": float(exponential.weight(STEP)),
            "above_exponential": bool(schedule.weight(STEP) > exponential.weight(STEP))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robot", default="go1")
    parser.add_argument("--updates", type=int, default=5)
    parser.add_argument("--weak-gain", type=float, default=0.1, help="the actor's PD gains / the prior's, cannot track")
    parser.add_argument("--strong-gain", type=float, default=2.0, help="the same, tracks alone")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "acceptance_closed_loop_cpu.json"))
    args = parser.parse_args()
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    torch.set_num_threads(1)
    start = time.perf_counter()
    report = {"device": "cpu", "robot": args.robot, "step": STEP, "deadline_step": DEADLINE,
              "commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                       cwd=Path(__file__).parent).stdout.strip(),
              "constant_gradients": constant_gradient_curves()}
    report["cannot_track"] = _setting(args.robot, tracks_alone=False, updates=args.updates, gain=args.weak_gain)
    report["tracks_alone"] = _setting(args.robot, tracks_alone=True, updates=args.updates, gain=args.strong_gain)
    report["holds"] = {"constant_gradients_differ": report["constant_gradients"]["different"],
                       "cannot_track_stays_above": report["cannot_track"]["above_exponential"],
                       "tracks_alone_falls_below": not report["tracks_alone"]["above_exponential"]}
    report["wall_s"] = time.perf_counter() - start
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report["holds"]), json.dumps({k: (report[k]["weight_at_step"], report[k]["exponential_at_step"],
                                                        report[k]["updates"][-1]["dLrel_dw_g0"]) for k in (
                                                            "cannot_track", "tracks_alone")}))


if __name__ == "__main__":
    main()
