"""Packed sweeps: several ``decap_diff.train`` runs on one machine at once.

    python -m decap_diff.sweep --pack 4 --root runs/seeds robot=go1 stage=torque train.seed=0,1,2,3 \\
        position_policy=RUN/position/checkpoint.pt imitation=RUN/imitation.npz

A comma list outside brackets sweeps that override (Hydra's multirun syntax; several lists give their product);
every combination is one run in ``ROOT/<the swept values>`` with its own log ``train.log``. ``--pack K`` keeps K
runs going at once. Whether that gains throughput depends on how idle one run leaves the machine: three torque
stages side by side on one H200 (rsl-rl-lib's update) gained nothing over one after another;
``python -m decap_diff.bench packed`` measures it. Each run is its own process with its own seed, so a packed run
computes what it computes alone: bit for bit on the CPU (``tests/test_sweep.py``), on a GPU up to the
nondeterminism of its atomic sums (the benchmark reports the difference). A finished run is skipped and an
interrupted one resumed, so a sweep spread over several sessions is the same command again.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

LAST_STAGE = {"all": "torque", "position": "position", "collect": "collect", "torque": "torque"}
"""The stage whose entry in ``summary.json`` marks a run with ``stage=<key>`` finished."""


@dataclass
class Job:
    """One training run: its folder and its Hydra overrides (``hydra.run.dir`` is added)."""

    run_dir: Path
    overrides: list[str]
    wall_s: float = field(default=0.0, compare=False)

    @property
    def stage(self) -> str:
        return next((o.split("=", 1)[1] for o in reversed(self.overrides) if o.startswith("stage=")), "all")

    def summary(self) -> dict | None:
        """The run's ``summary.json`` if the run has finished its last stage, else None."""
        path = self.run_dir / "summary.json"
        if not path.exists():
            return None
        summary = json.loads(path.read_text())
        return summary if LAST_STAGE.get(self.stage, "torque") in summary.get("stages", {}) else None

    def command(self) -> list[str]:
        resume = (self.run_dir / "config.yaml").exists()
        return [sys.executable, "-m", "decap_diff.train", *self.overrides, f"hydra.run.dir={self.run_dir}",
                *(["resume=true"] if resume else [])]


def split_top_level(value: str) -> list[str]:
    """``"0,1,[a,b]"`` -> ``["0", "1", "[a,b]"]``: commas inside brackets or quotes do not split."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(value):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(value[start:i])
            start = i + 1
    return [*parts, value[start:]]


def expand(overrides: list[str], root: Path) -> list[Job]:
    """One job per combination of the swept overrides (in the order given), each in ``root/<key=value,...>``."""
    fixed, swept = [], []
    for override in overrides:
        key, sep, value = override.partition("=")
        values = split_top_level(value) if sep else [value]
        if len(values) > 1:
            swept.append([f"{key}={v}" for v in values])
        else:
            fixed.append(override)
    if not swept:
        return [Job(root, fixed)]
    return [Job(root / ",".join(o.lstrip("+~") for o in combo).replace("/", "_"), [*fixed, *combo])
            for combo in itertools.product(*swept)]


def run(jobs: list[Job], pack: int = 1, quiet: bool = False) -> list[Job]:
    """Run ``jobs``, at most ``pack`` at once; each logs to ``<run_dir>/train.log`` and gets its ``wall_s``.

    A failed run does not stop the others (what they compute is kept); after all have ended, a ``RuntimeError``
    names every failed one and its log.
    """
    if pack < 1:
        raise ValueError(f"pack={pack}: must be >= 1")
    waiting = [job for job in jobs if job.summary() is None]
    for job in jobs:
        if job not in waiting and not quiet:
            print(f"[sweep] skip {job.run_dir} (finished)", flush=True)
    running: dict[subprocess.Popen, tuple[Job, float]] = {}
    failed = []
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    while waiting or running:
        while waiting and len(running) < pack:
            job = waiting.pop(0)
            job.run_dir.mkdir(parents=True, exist_ok=True)
            if not quiet:
                print(f"[sweep] start {job.run_dir}: {' '.join(job.command()[3:])}", flush=True)
            start = time.time()
            with open(job.run_dir / "train.log", "a") as log:
                # one run at a time also shows its progress here; side by side, each only in its log
                process = subprocess.Popen(job.command(), stdout=subprocess.PIPE if pack == 1 else log,
                                           stderr=subprocess.STDOUT, env=env, text=True)
                if pack == 1:
                    for line in process.stdout:
                        log.write(line)
                        if not quiet:
                            print(line, end="", flush=True)
            running[process] = (job, start)
        time.sleep(0.2)
        for process in [p for p in running if p.poll() is not None]:
            job, start = running.pop(process)
            job.wall_s = time.time() - start
            if process.returncode != 0 or job.summary() is None:
                failed.append(job)
            if not quiet:
                state = "done" if job not in failed else f"FAILED (exit {process.returncode})"
                print(f"[sweep] {state} {job.run_dir} in {job.wall_s:.0f} s", flush=True)
    if failed:
        raise RuntimeError("sweep: failed runs (see their train.log):\n  " +
                           "\n  ".join(str(job.run_dir / "train.log") for job in failed))
    return jobs


def checkpoint_path(job: Job) -> Path:
    """The checkpoint of the job's last stage."""
    return job.run_dir / LAST_STAGE.get(job.stage, "torque") / "checkpoint.pt"


def max_param_diff(a: Job, b: Job) -> float:
    """Largest absolute difference between the actor and critic parameters of two finished jobs."""
    import torch

    left, right = (torch.load(checkpoint_path(j), map_location="cpu", weights_only=False) for j in (a, b))
    diffs = [float((left[net][name] - right[net][name]).abs().max())
             for net in ("actor_state_dict", "critic_state_dict") for name in left[net]
             if left[net][name].is_floating_point()]
    return max(diffs)


def packed_benchmark(root: Path, runs: int, overrides: list[str]) -> dict:
    """Wall-clock of one run alone (seed 0) and of ``runs`` runs packed (seeds 0..runs-1), one after the other on
    this machine, and how far the packed seed-0 run ends from the run alone."""
    alone = Job(root / "alone", [*overrides, "train.seed=0"])
    packed = [Job(root / f"packed_s{seed}", [*overrides, f"train.seed={seed}"]) for seed in range(runs)]
    for job in (alone, *packed):
        if job.run_dir.exists():
            raise FileExistsError(f"{job.run_dir} exists: a benchmark times fresh runs only (pick another root)")
    start = time.time()
    run([alone])
    single_s = time.time() - start
    start = time.time()
    run(packed, pack=runs)
    packed_s = time.time() - start
    return {"packed_runs": runs, "single_s": single_s, "packed_s": packed_s,
            "packed_over_single": packed_s / single_s, "throughput_gain": runs * single_s / packed_s,
            "max_param_diff_alone_vs_packed": max_param_diff(alone, packed[0]), "overrides": overrides}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m decap_diff.sweep", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True, help="folder of the sweep's runs")
    parser.add_argument("--pack", type=int, default=1, help="runs at once (1: one after another)")
    parser.add_argument("overrides", nargs="+", help="Hydra overrides of decap_diff.train; a,b,c sweeps")
    args = parser.parse_args(argv)
    if args.pack < 1:
        parser.error(f"--pack {args.pack}: must be >= 1")
    bad = [o for o in args.overrides if o.startswith("hydra.run.dir=")]
    if bad:
        parser.error(f"{bad[0]}: the sweep names each run's folder under --root")
    jobs = expand(args.overrides, Path(args.root))
    start = time.time()
    try:
        run(jobs, args.pack)
    except RuntimeError as error:
        print(error, file=sys.stderr)
        return 1
    print(f"[sweep] {len(jobs)} runs in {time.time() - start:.0f} s, {args.pack} at once")
    return 0


if __name__ == "__main__":
    sys.exit(main())
