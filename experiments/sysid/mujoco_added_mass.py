"""How much of MuJoCo-Warp's contact response is its added mass: the part a penalty contact cannot have.

    python experiments/sysid/mujoco_added_mass.py robot=go1 [--fine-dt 0.0005] [--json FILE]

MuJoCo's soft contact row pushes with ``f = D (a_ref - a)``, ``a_ref = -k d r - b v``, ``D = d / ((1 - d) w)``
(``mujoco_warp/_src/constraint.py``: impedance d, the row's inverse weight w, penetration r, normal speed v, the
row's acceleration a): a spring of stiffness ``D k d``, a damper ``D b``, and an added mass ``D`` on the contact. A
force law of contact, as the twin's, has the spring and the damper only. This rolls the training simulator (16
worlds, the held-out states of seed 1, 0.1 s, the DecAP law at w = 1, 0.1, 0.02) at a constant impedance d with
``k`` and ``b`` given directly (solref's negative form) such that ``D k d`` and ``D b`` stay those of training at
its full impedance 0.95 (``k d / (1 - d) = 50000 s⁻²``, ``b d / (1 - d) = 2000 s⁻¹`` times 1/w), and compares its
joints with the unchanged simulator's: only the added mass changes, from 19/w in training to d / (1 - d) / w. With
``--fine-dt`` both run at that step (the DecAP torque held over each 5 ms training step), where MuJoCo's own step
error is small and the stiff low-impedance contacts stay stable (at the training step they do not below d = 0.8),
and each variant is also compared with the training simulator at its own step, read half a training step ahead as
the twin reads it (``DiffCfg.position_lead``, as ``mujoco_step_floor.py``): at a low impedance that is a penalty
contact with MuJoCo's spring and damper inside MuJoCo's own dynamics, about the closest a penalty-contact twin can
come.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

WEIGHTS = (1.0, 0.1, 0.02)
TRAINING_IMPEDANCE = 0.95  # geom_solimp d_width of training, reached beyond 1 mm of penetration
TRAINING_TIME_CONSTANT = 0.02  # geom_solref[0] of training [s], damping ratio 1


def matched_solref(d: float) -> tuple[float, float]:
    """solref in MuJoCo's direct form (``-k d²``, ``-b d`` at d_max = d) for a constant impedance ``d`` whose spring
    ``D k d`` and damper ``D b`` equal training's at impedance 0.95 (``D = d / ((1 - d) w)``)."""
    d0 = TRAINING_IMPEDANCE
    k0 = 1.0 / (d0 * d0 * TRAINING_TIME_CONSTANT ** 2)  # 2770 s⁻²
    b0 = 2.0 / (d0 * TRAINING_TIME_CONSTANT)  # 105 s⁻¹
    gain0, gain = d0 / (1.0 - d0), d / (1.0 - d)
    k = k0 * d0 * gain0 / (d * gain)
    b = b0 * gain0 / gain
    return -k * d * d, -b * d


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. robot=go1")
    parser.add_argument("--fine-dt", type=float, default=0.0, help="MuJoCo-Warp's step [s]; 0: the training step")
    parser.add_argument("--impedances", type=float, nargs="+", default=[0.95, 0.9, 0.8, 0.6, 0.3, 0.1])
    parser.add_argument("--json", default="", help="also write the report here")
    args = parser.parse_args(argv)

    from decap_diff.sim.model import FREE_COORDS, FREE_DOFS
    from decap_diff.sim.sysid import cpu_training_sim, emit_report, training_states

    spec, sim = cpu_training_sim(args.overrides)
    training = sim
    scenario = training_states(sim, 1, 0.1)  # the held-out states of decap_diff.sim.sysid, in the training step
    dt = sim.sim_cfg.dt
    if args.fine_dt:
        try:
            sim = sim.finer(args.fine_dt)
        except ValueError as error:
            parser.error(f"--fine-dt: {error}")
    ratio = sim.torque_hold
    steps = round(0.1 / dt) * ratio
    model = sim.env.solver.mjw_model
    solref, solimp = model.geom_solref.numpy().copy(), model.geom_solimp.numpy().copy()

    def joints(weight: float, led: bool = False) -> np.ndarray:
        s = scenario
        q = sim.rollout(s.joint_q, s.joint_qd, s.q_ref, s.tau_policy, weight, steps)[:, :, FREE_COORDS:]
        after = q[ratio::ratio]  # after each training step
        if not led:
            return after
        qd = np.gradient(q, dt / ratio, axis=0)
        return after + 0.5 * dt * (qd[ratio::ratio] - np.asarray(s.joint_qd)[None, :, FREE_DOFS:])

    def rmse(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.sqrt(np.mean((a - b) ** 2)))

    base = {w: joints(w) for w in WEIGHTS}
    s = scenario
    trained = {w: training.rollout(s.joint_q, s.joint_qd, s.q_ref, s.tau_policy, w, steps // ratio)[1:, :, FREE_COORDS:]
               for w in WEIGHTS} if ratio > 1 else None
    rows = []
    for d in args.impedances:
        ref, imp = solref.copy(), solimp.copy()
        ref[..., 0:2] = matched_solref(d)
        imp[..., 0:2] = d
        model.geom_solref.assign(ref)
        model.geom_solimp.assign(imp)
        row = {"impedance": d, "added_mass_per_inverse_weight": round(d / (1.0 - d), 3),
               "solref": [round(v, 2) for v in matched_solref(d)], "joint_rmse_rad": {}}
        try:
            for w in WEIGHTS:
                row["joint_rmse_rad"][str(w)] = round(rmse(joints(w), base[w]), 5)
                if trained is not None:
                    row.setdefault("joint_rmse_vs_training_step_rad", {})[str(w)] = round(
                        rmse(joints(w, led=True), trained[w]), 5)
        finally:
            model.geom_solref.assign(solref)
            model.geom_solimp.assign(solimp)
        rows.append(row)
        print(f"d {d:4.2f} (added mass {d / (1 - d):5.2f}/w; training 19/w) "
              + "  ".join(f"w {w}: {v:.4f}" for w, v in row["joint_rmse_rad"].items())
              + ("  against training's step: " + "  ".join(f"{v:.4f}" for v in
                                                          row["joint_rmse_vs_training_step_rad"].values())
                 if trained is not None else ""), file=sys.stderr)
    report = {"robot": spec.name, "device": "cpu", "dt": dt / ratio, "training_dt": dt,
              "states": {"worlds": 16, "seed": 1, "horizon_s": 0.1}, "weights": list(WEIGHTS),
              "reference": "the training contact (solref 0.02 1, solimp 0.9 0.95 0.001) at the same step",
              "rows": rows}
    emit_report(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
