"""Newton vs Drake on flat ground: ``python verify/sim2sim.py POLICY [--sidecar FILE] [--seeds N] [--duration S]
[--commands constant:VX,VY,WZ|FILE] [--out DIR]``.

Runs the same policy (a bundle, or a foreign network with its sidecar), the same seeds and command schedules
(:mod:`decap_diff.commands`) through the same deployment loop (:func:`decap_diff.deploy.loop.run_rollouts`) and
the same fall and metric definitions (:mod:`decap_diff.metrics`) on flat ground in both simulators:

- Drake through its backend (``verify.rollout.run_sweep`` at level 0, point contact, SAP);
- Newton through a subprocess ``python -m decap_diff.play ... --json`` (MuJoCo-Warp at the policy's sim dt), so
  this module never imports Warp, Newton or ``decap_diff.sim``.

Both run at once (the Newton subprocess beside the Drake sweep). Writes into ``--out``:

- ``sim2sim.json``: settings, both simulators' per-rollout records and aggregates, and per controller the
  comparison (each aggregate side by side with the gap Newton − Drake, and per-seed fall agreement);
- ``sim2sim.md``: the comparison tables;
- ``sim2sim.png``: per-rollout distributions (survival time, tracking errors, torque) side by side;
- ``newton.json`` and ``newton.log``: the player's own report and output (a failed Newton run leaves its output
  in ``newton.log.new`` and the last report's files as they were).

Bad input (a corrupt bundle or sidecar, an unknown controller, a policy the Newton env cannot run) stops with
``error: ...`` and exit code 2; a failed Newton run exits with 1.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

log = logging.getLogger("verify.sim2sim")

ROOT = Path(__file__).resolve().parents[1]
FORMAT = "decap_diff.sim2sim"
VERSION = 1
SIMULATORS = ("drake", "newton")

COMPARED: dict[str, tuple[str, str, str]] = {
    "fall_rate": ("fall rate", "share", "{:.2f}"),
    "survival_time_mean": ("survived", "s", "{:.2f}"),
    "lin_vel_error_rms_mean": ("v error RMS", "m/s", "{:.3f}"),
    "yaw_rate_error_rms_mean": ("ω error RMS", "rad/s", "{:.3f}"),
    "roll_rms_mean": ("roll RMS", "rad", "{:.3f}"),
    "pitch_rms_mean": ("pitch RMS", "rad", "{:.3f}"),
    "torque_abs_mean_mean": ("mean |τ|", "N·m", "{:.2f}"),
    "torque_max_max": ("max |τ|", "N·m", "{:.1f}"),
    "power_mean_mean": ("power", "W", "{:.1f}"),
    "distance_mean": ("distance", "m", "{:.2f}"),
    "base_height_mean_mean": ("base height mean", "m", "{:.3f}"),
    "base_height_min_min": ("base height min", "m", "{:.3f}"),
}
"""Aggregate -> (label, unit, format) compared side by side, in table order."""

DISTRIBUTIONS: dict[str, str] = {
    "survival_time": "survival time [s]",
    "lin_vel_error_rms": "v error RMS [m/s]",
    "yaw_rate_error_rms": "ω error RMS [rad/s]",
    "torque_abs_mean": "mean |τ| [N·m]",
}
"""Per-rollout metrics plotted in ``sim2sim.png``."""


# --------------------------------------------------------------------------------------------------- comparison


def compare(drake: Sequence[Mapping[str, Any]], newton: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per controller: both simulators' aggregates side by side, the gaps, and per-seed fall agreement.

    Args:
        drake: Drake records (``controller``, ``level``, ``seed``, ``metrics``).
        newton: Newton records, same fields.

    Returns:
        One row per controller (Drake's order, then Newton-only ones): ``controller``, ``rollouts`` per simulator,
        ``drake`` and ``newton`` (aggregates of :func:`decap_diff.metrics.aggregate`), ``gap`` {aggregate: Newton −
        Drake} for :data:`COMPARED`, ``paired_seeds``, ``fall_agreement`` (share of paired seeds where both fell or
        both survived), ``survival_gap_mean`` (mean over paired seeds of Newton − Drake survival time [s]).
    """
    from decap_diff.metrics import aggregate

    rows = []
    aggregates = {name: {row["controller"]: row for row in aggregate(records)}
                  for name, records in (("drake", drake), ("newton", newton))}
    controllers = list(dict.fromkeys([r["controller"] for r in drake] + [r["controller"] for r in newton]))
    for controller in controllers:
        by_sim = {name: aggregates[name].get(controller) for name in SIMULATORS}
        gap = {}
        for key in COMPARED:
            values = [None if by_sim[name] is None else by_sim[name].get(key) for name in SIMULATORS]
            gap[key] = None if None in values else float(values[1] - values[0])
        seeds = {name: {r["seed"]: r["metrics"] for r in records if r["controller"] == controller}
                 for name, records in (("drake", drake), ("newton", newton))}
        paired = sorted(set(seeds["drake"]) & set(seeds["newton"]))
        agree = [bool(seeds["drake"][s]["fell"]) == bool(seeds["newton"][s]["fell"]) for s in paired]
        survival = [seeds["newton"][s]["survival_time"] - seeds["drake"][s]["survival_time"] for s in paired]
        rows.append({
            "controller": controller,
            "rollouts": {name: 0 if by_sim[name] is None else by_sim[name]["rollouts"] for name in SIMULATORS},
            "drake": by_sim["drake"],
            "newton": by_sim["newton"],
            "gap": gap,
            "paired_seeds": len(paired),
            "fall_agreement": float(sum(agree) / len(agree)) if agree else None,
            "survival_gap_mean": float(sum(survival) / len(survival)) if survival else None,
        })
    return rows


def _fmt(value: Any, pattern: str = "{:.3f}") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return pattern.format(value)


def _signed(value: Any, pattern: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return ("+" if value >= 0 else "") + pattern.format(value)


def markdown(report: Mapping[str, Any]) -> str:
    """``sim2sim.md``: what was run and, per controller, each figure in Drake and Newton with the gap."""
    s, policy = report["settings"], report["policy"]
    newton_dev = report["newton"].get("device") or "–"
    lines = [
        "# Sim-to-sim: Newton vs Drake, flat ground",
        "",
        f"- policy: `{policy.get('source')}` (robot `{policy.get('robot')}`, networks "
        f"{', '.join(sorted(policy.get('networks', {})))}, commit {policy.get('git_commit') or '–'})",
        f"- {s['seeds']} seeds x {s['duration']} s per controller, "
        + (f"the same commands in both (--commands {s['commands']})" if s.get("commands") else
           f"same seeded command schedules in both (forward, lateral, turn, stop; magnitudes 0.6-1.0 x "
           f"{tuple(s['command_range'])}, {s['command_range_source']})")
        + f"; schedules identical: {'yes' if report['commands_match'] else 'NO'}",
        f"- Drake: point contact, SAP, dt {s['drake_dt']} s. Newton: MuJoCo-Warp, dt {s['newton_dt']} s x "
        f"{s['newton_decimation']}, device {newton_dev}",
        f"- fall: termination-link contact, |roll| or |pitch| > {s['max_tilt']} rad, or base height < "
        f"{s['min_base_height']:.3f} m (one definition, `decap_diff.metrics`)",
        "",
    ]
    for row in report["comparison"]:
        lines += [f"## {row['controller']}", "",
                  f"Rollouts: Drake {row['rollouts']['drake']}, Newton {row['rollouts']['newton']}; per-seed fall "
                  f"agreement {_fmt(row['fall_agreement'], '{:.2f}')} over {row['paired_seeds']} seeds; mean "
                  f"survival gap {_signed(row['survival_gap_mean'], '{:.2f}')} s (Newton − Drake).", "",
                  "| figure | Drake | Newton | gap (Newton − Drake) |", "|---|---:|---:|---:|"]
        for key, (label, unit, pattern) in COMPARED.items():
            drake = None if row["drake"] is None else row["drake"].get(key)
            newton = None if row["newton"] is None else row["newton"].get(key)
            lines.append(f"| {label} [{unit}] | {_fmt(drake, pattern)} | {_fmt(newton, pattern)} | "
                         f"{_signed(row['gap'][key], pattern)} |")
        reasons = {name: (row[name] or {}).get("fall_reasons") or {} for name in SIMULATORS}
        if any(reasons.values()):
            lines += ["", "Fall reasons: " + "; ".join(
                f"{name} " + (", ".join(f"{k} {v}" for k, v in sorted(r.items())) or "none")
                for name, r in reasons.items())]
        lines.append("")
    perf = report["performance"]
    lines += [f"Errors are RMS over time in the base frame until a fall, averaged over seeds. Wall time: Drake "
              f"sweep {_fmt(perf.get('drake_wall_s'), '{:.1f}')} s, Newton run "
              f"{_fmt(perf.get('newton_wall_s'), '{:.1f}')} s (side by side).", "", "![distributions](sim2sim.png)", ""]
    return "\n".join(lines)


def plot_distributions(report: Mapping[str, Any], path: Path) -> None:
    """Per-rollout distributions of :data:`DISTRIBUTIONS`: per controller, Drake and Newton side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = {name: report[name]["records"] for name in SIMULATORS}
    controllers = [row["controller"] for row in report["comparison"]]
    colors = {"drake": "tab:blue", "newton": "tab:orange"}
    fig, axes = plt.subplots(1, len(DISTRIBUTIONS), figsize=(3.6 * len(DISTRIBUTIONS), 3.6), dpi=120,
                             squeeze=False)
    rng = np.random.default_rng(0)
    for ax, (metric, label) in zip(axes[0], DISTRIBUTIONS.items(), strict=True):
        for c, controller in enumerate(controllers):
            for k, name in enumerate(SIMULATORS):
                values = [r["metrics"].get(metric) for r in records[name] if r["controller"] == controller]
                values = [v for v in values if v is not None and math.isfinite(v)]
                x = c + (k - 0.5) * 0.36
                if values:
                    ax.boxplot([values], positions=[x], widths=0.28, showfliers=False, patch_artist=True,
                               boxprops={"facecolor": colors[name], "alpha": 0.35},
                               medianprops={"color": colors[name]})
                    ax.scatter(x + rng.uniform(-0.07, 0.07, len(values)), values, s=10, color=colors[name],
                               zorder=3, label=name if c == 0 else None)
        ax.set_xticks(range(len(controllers)))
        ax.set_xticklabels(controllers)
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"Newton vs Drake, flat ground, {report['settings']['seeds']} seeds x "
                 f"{report['settings']['duration']} s", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_outputs(out: Path, report: Mapping[str, Any]) -> dict[str, Path]:
    """Write ``sim2sim.json``, ``sim2sim.md`` and ``sim2sim.png`` into ``out``; returns name -> path."""
    from decap_diff.deploy.report import write_json

    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "sim2sim.json", "md": out / "sim2sim.md", "png": out / "sim2sim.png"}
    write_json(paths["json"], report)
    paths["md"].write_text(markdown(report))
    plot_distributions(report, paths["png"])
    return paths


# --------------------------------------------------------------------------------------------------- runs


def newton_command(policy: str, controllers: Sequence[str], seeds: int, duration: float, command_range: Sequence[float],
                   max_tilt: float, min_base_height: float, json_path: Path, device: str, sidecar: str | None = None,
                   trust_torchscript: bool = False, commands: str | None = None) -> list[str]:
    """The ``decap_diff.play`` command line of the Newton side (one world per seed, seeds 0..N-1)."""
    command = [sys.executable, "-m", "decap_diff.play", str(policy), "--controller", ",".join(controllers),
               "--worlds", str(seeds), "--seed", "0", "--duration", repr(float(duration)),
               "--command-range", ",".join(repr(float(v)) for v in command_range),
               "--max-tilt", repr(float(max_tilt)), "--min-base-height", repr(float(min_base_height)),
               "--json", str(json_path), "-q"]
    if sidecar:
        command += ["--sidecar", str(sidecar)] + (["--trust-torchscript"] if trust_torchscript else [])
    if commands:
        command += ["--commands", commands]
    if device:
        command += ["--device", device]
    return command


def _schedules_match(drake: Sequence[Mapping[str, Any]], newton: Sequence[Mapping[str, Any]]) -> bool:
    """True when every (controller, seed) run in both simulators followed the same command schedule."""
    newton_commands = {(r["controller"], r["seed"]): r["commands"] for r in newton}
    pairs = [(r["commands"], newton_commands.get((r["controller"], r["seed"]))) for r in drake]
    return bool(pairs) and all(n is not None and _close(d, n) for d, n in pairs)


def _close(a: Any, b: Any) -> bool:
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float | int) and isinstance(b, float | int):
        return abs(float(a) - float(b)) <= 1e-9 * max(1.0, abs(float(a)))
    return a == b


# --------------------------------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    from decap_diff.deploy import cli

    parser = cli.parser(
        "python verify/sim2sim.py",
        "Newton vs Drake on flat ground: the same policy (a bundle, or a foreign network with --sidecar), seeds,\n"
        "commands and deployment loop in both; writes sim2sim.json, sim2sim.md, sim2sim.png into --out.",
        "  python verify/sim2sim.py experiments/results/go1_decap_h100/policy.pt --seeds 20 --device cpu\n"
        "  python verify/sim2sim.py policy.onnx --sidecar policy.yaml --commands constant:0.3,0,0 --seeds 3")
    cli.add_rollout_arguments(parser)
    parser.add_argument("--seeds", type=cli.positive(int), default=10, help="seeds per controller (10)")
    parser.add_argument("--out", help="output folder (default: sim2sim next to the policy)")
    parser.add_argument("--dt", type=cli.positive(float), default=0.002, help="Drake physics step [s] (0.002)")
    parser.add_argument("--device", type=cli.device, default="",
                        help="Newton device: cpu, cuda or cuda:N (default: CUDA when present)")
    parser.add_argument("--jobs", type=cli.positive(int), default=None,
                        help="Drake worker processes (default: cores − 1, the Newton run takes one)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the comparison; returns the exit code (0 success, 1 Newton run failed, 2 bad input)."""
    from decap_diff.deploy import cli

    args = build_parser().parse_args(argv)
    cli.start(args)
    from decap_diff.deploy.policy import PolicyError
    from decap_diff.policies.bundle import BundleError
    from decap_diff.robots import get_spec
    from verify.rollout import prepare_sweep, run_sweep, sweep_tasks

    try:
        plan = prepare_sweep(args, dt=args.dt)
    except (BundleError, PolicyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2

    policy, names, cfg, command_range = plan.policy, plan.controllers, plan.cfg, plan.cfg.command_range
    spec = get_spec(policy.robot)
    min_height = cfg.base_height_threshold(spec)
    out = Path(args.out) if args.out else Path(args.policy).resolve().parent / "sim2sim"
    out.mkdir(parents=True, exist_ok=True)
    newton_json, newton_log = out / "newton.json", out / "newton.log"
    # this run's Newton files go beside the last report's and replace them only once the run succeeded
    new_json, new_log = out / "newton.json.new", out / "newton.log.new"
    new_json.unlink(missing_ok=True)
    command = newton_command(str(Path(args.policy).resolve()), names, args.seeds, args.duration, command_range,
                             args.max_tilt, min_height, new_json, args.device,
                             None if args.sidecar is None else str(Path(args.sidecar).resolve()),
                             args.trust_torchscript, args.commands.text)
    log.info("%s: %s x %d seeds x %.1f s on flat ground, Drake and Newton side by side", policy.source,
             ",".join(names), args.seeds, args.duration)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    wall = time.perf_counter()
    with new_log.open("w") as log_file:
        newton = subprocess.Popen(command, cwd=ROOT, env=env, stdout=log_file, stderr=subprocess.STDOUT)
        try:
            jobs = args.jobs or max(1, len(os.sched_getaffinity(0)) - 1)
            tasks = sweep_tasks(names, [0], list(range(args.seeds)))
            drake_results = run_sweep(plan.source, tasks, cfg, jobs=jobs, policy=policy)
            drake_wall = time.perf_counter() - wall
            log.info("Drake: %d rollouts in %.1f s; waiting for Newton", len(drake_results), drake_wall)
            returncode = newton.wait()
        except BaseException:
            newton.kill()
            raise
    newton_wall = time.perf_counter() - wall
    if returncode != 0 or not new_json.is_file():
        tail = "\n".join(new_log.read_text().splitlines()[-20:])
        print(f"error: the Newton run failed (exit {returncode}; its output: {new_log}; the last report in {out} is "
              f"kept): {' '.join(command)}\n{tail}", file=sys.stderr)
        return 2 if returncode == 2 else 1
    os.replace(new_json, newton_json)
    os.replace(new_log, newton_log)
    played = json.loads(newton_json.read_text())

    drake_records = [r.to_dict() for r in drake_results]
    for record in drake_records:
        record.pop("trace", None)
    newton_records = played["records"]
    report = {
        "format": FORMAT,
        "version": VERSION,
        "policy": policy.summary,
        "settings": {"seeds": args.seeds, "duration": args.duration, "controllers": names, "level": 0,
                     "commands": args.commands.text,
                     "command_range": list(command_range), "command_range_source": plan.range_source,
                     "max_tilt": args.max_tilt, "min_base_height": min_height, "drake_dt": cfg.dt,
                     "newton_dt": played["settings"]["dt"], "newton_decimation": played["settings"]["decimation"],
                     "newton_command": command},
        "commands_match": _schedules_match(drake_records, newton_records),
        "comparison": compare(drake_records, newton_records),
        "drake": {"records": drake_records},
        "newton": {"records": newton_records, "device": played.get("device"),
                   "performance": played.get("performance")},
        "performance": {"drake_wall_s": drake_wall, "newton_wall_s": newton_wall, "drake_jobs": jobs,
                        "cores": len(os.sched_getaffinity(0))},
    }
    if not report["commands_match"]:
        log.warning("the two simulators did not follow the same command schedules; see sim2sim.json")
    paths = write_outputs(out, report)
    print(paths["md"].read_text().split("\n![")[0].rstrip())
    print(f"\nsim2sim: {paths['json']}  {paths['md']}  {paths['png']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
