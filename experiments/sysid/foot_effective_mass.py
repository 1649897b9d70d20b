"""A foot's effective mass along the contact normal, 1 / (J M⁻¹ Jᵀ), from MuJoCo's mass matrix at sysid's states.

    python experiments/sysid/foot_effective_mass.py robot=go1

The held-out states of ``decap_diff.sim.sysid`` (16 worlds, seed 1) are set into the training simulator's CPU MuJoCo
model (``SolverMuJoCo.mj_model``); for each foot sphere, J is the vertical row of the translational Jacobian at its
lowest point. This is the mass MuJoCo's soft contact scales its reference acceleration by
(``experiments/sysid/README.md``).
"""

from __future__ import annotations

import argparse

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. robot=go1")
    args = parser.parse_args(argv)

    import mujoco

    from decap_diff.sim.sysid import cpu_training_sim, training_states

    spec, sim = cpu_training_sim(args.overrides)
    states = training_states(sim, 1, 0.1)
    m = sim.env.solver.mj_model
    d = mujoco.MjData(m)
    feet = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE]
    masses = []
    for q in states.joint_q:
        d.qpos[:] = np.concatenate([q[:3], [q[6], q[3], q[4], q[5]], q[7:]])  # Newton's quaternion is xyzw
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        inertia = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, inertia)
        inverse = np.linalg.inv(inertia)
        row = []
        for g in feet:
            jac_p, jac_r = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jac(m, d, jac_p, jac_r, d.geom_xpos[g] - [0.0, 0.0, m.geom_size[g][0]], m.geom_bodyid[g])
            row.append(1.0 / (jac_p[2] @ inverse @ jac_p[2]))
        masses.append(row)
    masses = np.array(masses)
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g]) or str(g) for g in feet]
    print(f"{spec.name}: effective mass along the normal per foot over {len(masses)} states [kg]")
    for name, column in zip(names, masses.T, strict=True):
        print(f"  {name}: mean {column.mean():.3f}, min {column.min():.3f}, max {column.max():.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
