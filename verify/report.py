"""The Drake verification report: aggregates per controller and roughness level, ``report.json``, ``report.md``, plots.

``report.json``::

    format "decap_diff.drake_report", version 1
    policy        the policy's summary (origin, source, robot, joints, layout, networks, gains, commit)
    settings      the rollout settings (duration, dt, terrain kind and size, command ranges, fall thresholds)
    records       one per rollout: controller, level, seed, metrics, terrain record, command schedule, timing
    aggregates    one per (controller, level): fall rate and means over seeds (see AGGREGATE_FIELDS)
    terrains      the terrain record of every (level, seed)
    traces        attitude traces of the first seed per controller and level (time, roll, pitch, ...)
    performance   CPU seconds per 10 s of simulated time, sweep wall time, jobs, machine
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from decap_diff.deploy.loop import RolloutRecord
from decap_diff.deploy.report import write_json
from decap_diff.metrics import AGGREGATE_FIELDS, aggregate, format_outcomes  # noqa: F401  (AGGREGATE_FIELDS re-exported)

FORMAT = "decap_diff.drake_report"
VERSION = 1

def performance(results: Sequence[RolloutRecord], wall_s: float | None, jobs: int) -> dict[str, Any]:
    """CPU cost figures: per rollout and per 10 s of simulated time (simulation only, and with the plant build)."""
    sim_time = np.array([r.timing["sim_time_s"] for r in results])
    sim_cpu = np.array([r.timing["sim_cpu_s"] for r in results])
    cpu = np.array([r.timing["cpu_s"] for r in results])
    full = sim_time >= max(sim_time.max(initial=0.0) - 1e-9, 1e-9)  # rollouts that ran the whole duration
    out: dict[str, Any] = {
        "rollouts": len(results),
        "jobs": jobs,
        "sweep_wall_s": wall_s,
        "cpu_s_total": float(cpu.sum()),
        "simulated_s_total": float(sim_time.sum()),
        "sim_cpu_s_per_10s": float(10.0 * sim_cpu.sum() / sim_time.sum()) if sim_time.sum() > 0 else None,
        "build_cpu_s_mean": float(np.mean([r.timing["build_cpu_s"] for r in results])) if results else None,
    }
    if np.any(full):
        out["full_rollout_duration_s"] = float(sim_time[full][0])
        out["full_rollout_cpu_s_mean"] = float(cpu[full].mean())
        out["full_rollout_cpu_s_max"] = float(cpu[full].max())
    return out


def build_report(results: Sequence[RolloutRecord], policy_summary: Mapping[str, Any], settings: Mapping[str, Any],
                 perf: Mapping[str, Any]) -> dict[str, Any]:
    """The ``report.json`` document (see the module docstring)."""
    terrains: dict[str, Any] = {}
    traces = []
    first_seed = min((r.seed for r in results), default=0)
    records = []
    for r in results:
        terrains.setdefault(f"level{r.level}_seed{r.seed}", r.terrain)
        if r.trace is not None and r.seed == first_seed:
            traces.append({"controller": r.controller, "level": r.level, "seed": r.seed, **r.trace})
        record = r.to_dict()
        record.pop("trace")
        record["terrain"] = {"digest": r.terrain["digest"], "kind": (r.terrain.get("cfg") or {}).get("kind"),
                             "max_height": r.terrain["max_height"]}
        records.append(record)
    return {
        "format": FORMAT,
        "version": VERSION,
        "policy": dict(policy_summary),
        "settings": dict(settings),
        "records": records,
        "aggregates": aggregate(results),
        "terrains": terrains,
        "traces": traces,
        "performance": dict(perf),
    }


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    return f"{value:.{digits}f}"


def _percent(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f} %"


def markdown(report: Mapping[str, Any]) -> str:
    """``report.md``: what was run, one table row per controller and level, the cost."""
    policy, settings, perf = report["policy"], report["settings"], report["performance"]
    lines = [
        "# Drake verification report",
        "",
        f"- policy: `{policy.get('source')}` ({policy.get('origin')}, robot `{policy.get('robot')}`, networks "
        f"{', '.join(sorted(policy.get('networks', {})))}, commit {policy.get('git_commit') or '–'})",
        f"- rollouts: {settings['duration']} s at dt {settings['dt']} s (point contact, SAP), control dt "
        f"{policy.get('control_dt')} s, seeds {settings['seeds']}, levels {settings['levels']} "
        f"(level 0 flat, otherwise `{settings['terrain_kind']}`, {settings['terrain_side']} m square)",
        (f"- commands: one command {tuple(settings['constant_command'])} held for the whole rollout"
         if settings.get("constant_command") else
         "- commands: the schedule of --commands FILE (" + "; ".join(
             f"{s['start']:g}-{s['end']:g} s {tuple(s['command'])}" for s in settings["command_file"]) + ")"
         if settings.get("command_file") else
         f"- commands: forward, lateral, turn, stop segments, seeded magnitudes of 0.6-1.0 x the range (|v_x|, |v_y|, "
         f"|ω_z|) <= {tuple(settings['command_range'])} ({settings['command_range_source']})")
        + "; a fall is a termination-link contact, |roll| or "
        f"|pitch| > {settings['max_tilt']} rad, or base height < {settings['min_base_height']:.3f} m",
        "",
        "| controller | level | falls | outcomes | survived [s] | v err [m/s] | ω err [rad/s] | roll RMS [rad] | "
        "pitch RMS [rad] | base height mean / min [m] | mean abs τ [N·m] | max τ [N·m] | at limit | power [W] |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in report["aggregates"]:
        lines.append(
            f"| {row['controller']} | {row['level']} | {row['falls']}/{row['rollouts']} | {format_outcomes(row)} | "
            f"{_fmt(row['survival_time_mean'], 2)} | {_fmt(row['lin_vel_error_rms_mean'])} | "
            f"{_fmt(row['yaw_rate_error_rms_mean'])} | {_fmt(row['roll_rms_mean'])} | {_fmt(row['pitch_rms_mean'])} | "
            f"{_fmt(row.get('base_height_mean_mean'))} / {_fmt(row.get('base_height_min_min'))} | "
            f"{_fmt(row['torque_abs_mean_mean'], 2)} | {_fmt(row['torque_max_max'], 2)} | "
            f"{_percent(row['torque_limit_fraction_mean'])} | {_fmt(row['power_mean_mean'], 1)} |"
        )
    falls = [r for r in report["aggregates"] if r["fall_reasons"]]
    if falls:
        lines += ["", "Fall reasons: " + "; ".join(
            f"{r['controller']} L{r['level']}: " + ", ".join(f"{k} {v}" for k, v in sorted(r["fall_reasons"].items()))
            for r in falls)]
    lines += [
        "",
        "Outcomes (decap_diff.metrics.OUTCOMES): `fell`; `collapsed`, the base under 0.65 x the nominal height for "
        "over 0.5 s; `stalled`, under 25 % of the commanded travel; else `ok`. "
        f"Errors are RMS over time in the base frame (until a fall), averaged over seeds; max columns are the max "
        f"over seeds. Cost: {_fmt(perf.get('sim_cpu_s_per_10s'), 2)} s CPU per 10 s simulated (simulation loop), "
        f"plant build {_fmt(perf.get('build_cpu_s_mean'), 3)} s CPU; {perf['rollouts']} rollouts in "
        f"{_fmt(perf.get('sweep_wall_s'), 1)} s wall on {perf['jobs']} process(es).",
        "",
        "![fall rate](fall_rate.png)",
        "",
        "![attitude](attitude.png)",
        "",
    ]
    return "\n".join(lines)


def plot_fall_rate(report: Mapping[str, Any], path: Path) -> None:
    """Fall rate, and the share of rollouts that are not ``ok`` (fell, collapsed, stalled), against roughness level,
    one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5), dpi=120, sharey=True)
    controllers = list(dict.fromkeys(row["controller"] for row in report["aggregates"]))
    styles = [("o", "-"), ("s", "--"), ("^", ":"), ("D", "-.")]

    def not_ok(row):
        counts = row.get("outcomes")
        return 1.0 - counts["ok"] / row["rollouts"] if counts else row["fall_rate"]

    for ax, value, label in ((axes[0], lambda r: r["fall_rate"], "fall rate"),
                             (axes[1], not_ok, "share not ok (fell, collapsed, stalled)")):
        for k, controller in enumerate(controllers):
            rows = sorted((r for r in report["aggregates"] if r["controller"] == controller),
                          key=lambda r: r["level"])
            marker, line = styles[k % len(styles)]
            # A small sideways offset keeps equal rates of different controllers visible.
            offset = 0.04 * (k - 0.5 * (len(controllers) - 1))
            ax.plot([r["level"] + offset for r in rows], [value(r) for r in rows], marker=marker, linestyle=line,
                    label=controller)
        ax.set_xlabel("roughness level")
        ax.set_title(label, fontsize=9)
        ax.set_xticks(sorted({r["level"] for r in report["aggregates"]}))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("share of rollouts")
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].legend()
    fig.suptitle(f"Drake ({report['settings']['terrain_kind']} terrain)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_attitude(report: Mapping[str, Any], path: Path) -> None:
    """Roll and pitch against time of the first seed, one column per level, one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traces = report["traces"]
    levels = sorted({t["level"] for t in traces}) or [0]
    fig, axes = plt.subplots(2, len(levels), figsize=(4 * len(levels), 5), dpi=120, squeeze=False, sharex=True)
    for column, level in enumerate(levels):
        for trace in (t for t in traces if t["level"] == level):
            for row, key in enumerate(("roll", "pitch")):
                axes[row, column].plot(trace["time"], trace[key], label=trace["controller"], lw=1)
        axes[0, column].set_title(f"level {level}, seed {traces[0]['seed'] if traces else '-'}")
        axes[1, column].set_xlabel("time [s]")
    axes[0, 0].set_ylabel("roll [rad]")
    axes[1, 0].set_ylabel("pitch [rad]")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    if traces:
        axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_report(out_dir: str | Path, report: Mapping[str, Any]) -> dict[str, Path]:
    """Write ``report.json``, ``report.md``, ``fall_rate.png`` and ``attitude.png`` into ``out_dir``.

    Returns:
        Name -> path of each file written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "report.json", "md": out / "report.md", "fall_rate": out / "fall_rate.png",
             "attitude": out / "attitude.png"}
    write_json(paths["json"], report)
    paths["md"].write_text(markdown(report))
    plot_fall_rate(report, paths["fall_rate"])
    plot_attitude(report, paths["attitude"])
    return paths
