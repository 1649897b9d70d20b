"""Gait quality: the gait each trained controller ends with, in Newton, at fixed commands.

    python experiments/gait_quality/run.py LABEL=POLICY [LABEL=POLICY ...] [--seconds 10] [--device cpu]
                                           [--out DIR] [--rerun]

For each bundle (e.g. ``decap=runs/a/policy.pt imitation_only=runs/b/policy.pt``) and each of its deployment
controllers (``position``: the position policy, whose rollouts are the imitation reference by construction;
``torque``: the torque policy alone; ``assisted``: torque policy + low-gain PD, the paper's deployment), one world
per command of :data:`COMMANDS` (stand, walk forward, turn; fractions of the bundle's training command range) runs
on flat ground from the standing spawn. After a transient of :data:`decap_diff.quality.TRANSIENT_S`, per foot and
world (the rollouts and figures are :mod:`decap_diff.quality`'s, which the training run's quality card uses too):

- base height (mean, std) and its difference to the position controller's at the same command;
- duty factor (share of time in contact), stance and swing durations, touch-downs per second;
- foot clearance: the highest foot-sphere bottom above the ground in each complete swing (mean over swings);
- posture: joint-angle RMS distance to the default pose, mean |roll| and |pitch|; forward velocity vs command.

Writes ``results/gait_quality.csv`` (one row per bundle, controller and command), ``results/gait_quality.json``
(the same plus per-foot figures) and ``results/gait_<label>.png`` (contact pattern and foot heights over 3 s of
the forward command, per controller). ``--rerun`` also writes a recording per bundle (``decap_diff.play``).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np
import torch

from decap_diff.quality import TRANSIENT_S, figures, rollout, runs_of

COMMANDS = {"stand": (0.0, 0.0, 0.0), "forward": (0.8, 0.0, 0.0), "turn": (0.0, 0.0, 0.8)}
"""Commands as fractions of the bundle's largest training command (|v_x|, |v_y|, |ω_z|)."""


def plot(label: str, traces: dict[str, dict], dt: float, spec, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    world = list(COMMANDS).index("forward")
    fig, axes = plt.subplots(2, len(traces), figsize=(4.2 * len(traces), 5.2), squeeze=False, sharex=True)
    start, length = round(TRANSIENT_S / dt), round(3.0 / dt)
    for col, (controller, trace) in enumerate(traces.items()):
        end = min(start + length, int(trace["fall_step"][world]))
        t = np.arange(start, end) * dt
        for i, foot in enumerate(spec.feet):
            on = trace["foot_contact"][start:end, world, i]
            for s, e, value in runs_of(on):
                if value:
                    axes[0, col].broken_barh([(t[s], (e - s) * dt)], (i - 0.4, 0.8), color="tab:blue")
            axes[1, col].plot(t, trace["foot_height"][start:end, world, i] - spec.foot_radius, label=foot)
        axes[0, col].set_yticks(range(len(spec.feet)), spec.feet)
        fell = int(trace["fall_step"][world]) < trace["base_height"].shape[0]
        axes[0, col].set_title(f"{label}: {controller}" + (" (fell)" if fell else ""))
        axes[1, col].set_xlabel("time [s]")
        axes[1, col].set_ylabel("foot clearance [m]")
    axes[1, 0].legend(fontsize=7, loc="upper right")
    fig.suptitle("forward command: stance (bars) and foot height above ground")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    from decap_diff.deploy.cli import device

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("policies", nargs="+", help="LABEL=POLICY (a policy.pt bundle)")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--device", type=device, default="", help="cpu or cuda (default: CUDA when present)")
    p.add_argument("--out", default="", help="experiment directory (default: next to run.py)")
    p.add_argument("--rerun", action="store_true", help="also write a rerun recording per bundle (decap_diff.play)")
    args = p.parse_args()
    if args.seconds <= TRANSIENT_S + 1.0:
        p.error(f"--seconds must exceed {TRANSIENT_S + 1.0} (the transient plus one second of gait)")
    torch.set_num_threads(1)
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # no init banner, no line per loaded module
    from decap_diff.play import available_controllers, check_bundle, command_range_of
    from decap_diff.policies.bundle import BundleError, load_bundle

    out = Path(args.out) if args.out else Path(__file__).parent
    results = out / "results"
    results.mkdir(parents=True, exist_ok=True)
    rows = []
    for item in args.policies:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            p.error(f"expected LABEL=POLICY, got {item!r}")
        try:
            bundle = load_bundle(path)
            spec = check_bundle(bundle, path)
        except (BundleError, ValueError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        command_range, _ = command_range_of(bundle, None)
        commands = np.array([np.multiply(c, command_range) for c in COMMANDS.values()])
        traces = {c: rollout(bundle, c, commands, args.seconds, args.device) for c in available_controllers(bundle)}
        reference = {}
        for controller, trace in traces.items():
            for w, name in enumerate(COMMANDS):
                row = {"policy": label, "controller": controller, "command": name,
                       "vx_cmd": commands[w, 0], "wz_cmd": commands[w, 2], **figures(trace, w, bundle.control_dt,
                                                                                  spec)}
                if controller == "position" and "base_height_mean" in row:
                    reference[name] = row["base_height_mean"]
                rows.append(row)
        for row in rows:
            if row["policy"] == label and "base_height_mean" in row and row["command"] in reference:
                row["base_height_vs_position"] = row["base_height_mean"] - reference[row["command"]]
        plot(label, traces, bundle.control_dt, spec, results / f"gait_{label}.png")
        if args.rerun:
            from decap_diff.play import PlayCfg, play

            play(bundle, list(traces), PlayCfg(duration=args.seconds, device=args.device), path,
                 results / f"gait_{label}.rrd")
        print(f"{label}: {len(traces)} controllers x {len(COMMANDS)} commands", flush=True)
    (results / "gait_quality.json").write_text(json.dumps(rows, indent=1, default=float))
    flat = [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items() if k != "feet"} for r in rows]
    keys = list(dict.fromkeys(k for r in flat for k in r))
    with open(results / "gait_quality.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(flat)
    for r in flat:
        print({k: r.get(k) for k in ("policy", "controller", "command", "fell", "base_height_mean", "duty_factor",
                                     "clearance_m", "touchdowns_per_s", "vx_mean", "posture_rms_rad")})
    print(f"wrote {results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
