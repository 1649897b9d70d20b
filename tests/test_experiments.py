"""Experiment runners end to end on a tiny CPU budget (they write their files; their figures follow from the runs).
The gait figures they share with the training run's quality card are tested in ``test_quality.py``.

One tiny learning-curves experiment trains the shared position stage; the other runners reuse it (``--shared``).
Each runner trains its runs two at a time (``--pack 2``, the test machine's two cores).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, str(EXPERIMENTS / script / "run.py"), *args], capture_output=True,
                            text=True, cwd=ROOT, timeout=900)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def curves(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("learning_curves")
    _run("learning_curves", "--tiny", "--pack", "2", "--seeds", "1", "--eval-at", "1", "--out", str(out))
    return out


def test_learning_curves(curves):
    finals = _rows(curves / "results" / "go1_final.csv")
    assert sorted((r["method"], r["seed"]) for r in finals) == [("decap", "0"), ("imitation_only", "0")]
    weights = {r["method"]: float(r["final_prior_weight"]) for r in finals}
    assert weights["imitation_only"] == 0.0 and 0.0 < weights["decap"] <= 1.0
    curve = _rows(curves / "results" / "go1_curves.csv")
    assert {r["method"] for r in curve} == {"decap", "imitation_only"}
    assert (curves / "results" / "go1_curves.png").stat().st_size > 0
    results = json.loads((curves / "results" / "cpu" / "results.json").read_text())
    assert results["device"] == "cpu" and results["commit"]
    by_prior = {run["prior"]: run for run in results["runs"]}
    assert sorted(by_prior) == ["exponential", "none"]
    for method, prior in (("decap", "exponential"), ("imitation_only", "none")):
        final = next(r for r in finals if r["method"] == method)
        run = by_prior[prior]
        assert (run["seed"], run["imitation_scale"], run["world_count"], run["iterations"]) == (0, 1.0, 2, 2)
        assert run["joint_rmse_final"] == pytest.approx(float(final["joint_rmse"]))
        assert run["prior_free_falls_per_world"] == pytest.approx(float(final["eval_falls_per_world"]))
        assert set(run["prior_free_at"]) == {"1"}  # --eval-at 1


def test_schedules_and_reward_scales_reuse_the_shared_stage(curves, tmp_path):
    shared = str(curves / "runs" / "go1_shared")
    _run("schedules", "--tiny", "--pack", "2", "--seeds", "1", "--schedules", "linear,learnable_gains",
         "--shared", shared, "--out", str(tmp_path / "schedules"))
    rows = _rows(tmp_path / "schedules" / "results" / "schedules.csv")
    assert [r["schedule"] for r in rows] == ["linear", "learnable_gains"]
    runs = json.loads(next((tmp_path / "schedules" / "results").glob("*/results.json")).read_text())["runs"]
    assert [(r["prior"], r["learned_gains"]) for r in runs] == [("linear", False), ("learnable", True)]
    assert not (tmp_path / "schedules" / "runs" / "shared").exists()  # reused, not retrained
    _run("reward_scales", "--tiny", "--pack", "2", "--seeds", "1", "--scales", "0.1", "--shared", shared,
         "--out", str(tmp_path / "scales"))
    rows = _rows(tmp_path / "scales" / "results" / "reward_scales.csv")
    assert sorted((r["prior"], float(r["imitation_scale"])) for r in rows) == [("exponential", 0.1), ("none", 0.1)]


def test_shared_stage_must_exist(tmp_path):
    result = subprocess.run([sys.executable, str(EXPERIMENTS / "schedules" / "run.py"), "--tiny", "--shared",
                             str(tmp_path), "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode != 0 and "imitation.npz" in result.stderr


def test_speed_tabulates_a_finished_run(curves, tmp_path):
    summary_path = curves / "runs" / "go1_shared" / "summary.json"
    _run("speed", "--summary", str(summary_path), "--tag", "tiny", "--out", str(tmp_path))
    summary = json.loads(summary_path.read_text())
    rows = {r["stage"]: r for r in _rows(tmp_path / "results" / "tiny_speed.csv")}
    assert list(rows) == ["position", "collect", "torque", "pipeline"]
    torque_s = summary["stages"]["torque"]["wall_s"]
    assert float(rows["torque"]["speedup_vs_paper"]) == pytest.approx(1500 / torque_s, rel=0.01)
    assert float(rows["torque"]["speedup_vs_measured"]) == pytest.approx(702 / torque_s, rel=0.01)
    assert float(rows["pipeline"]["paper_s"]) == 3000  # two timed stages of 25 min
    assert rows["collect"]["paper_s"] == ""


def test_gait_quality_runs_every_controller(curves, tmp_path):
    policy = curves / "runs" / "go1_shared" / "policy.pt"
    _run("gait_quality", f"tiny={policy}", "--seconds", "3.2", "--device", "cpu", "--out", str(tmp_path))
    rows = _rows(tmp_path / "results" / "gait_quality.csv")
    assert {(r["controller"], r["command"]) for r in rows} == {
        (c, m) for c in ("position", "torque", "assisted") for m in ("stand", "forward", "turn")}
    for r in rows:  # a world either fell (with a time) or has its figures
        assert r["fell"] in ("True", "False")
        assert r["fall_time_s"] != "" if r["fell"] == "True" else r["duty_factor"] != ""
    assert (tmp_path / "results" / "gait_tiny.png").stat().st_size > 0


def test_diff_stage_record(tmp_path):
    # benchmarks/diff_stages.py on two hand-made torque runs and a bench record: 220 s / 200 s = 1.1 meets the
    # 1.15x target; the graph path's 0.25 s update is the one reported since the learnable run used graphs
    import importlib.util

    import yaml

    path = Path(__file__).parents[1] / "benchmarks" / "diff_stages.py"
    spec = importlib.util.spec_from_file_location("diff_stages", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for name, wall_s, graph in (("exponential", 200.0, False), ("learnable", 220.0, True)):
        run = tmp_path / name
        run.mkdir()
        (run / "summary.json").write_text(json.dumps({"device": "NVIDIA H100", "git_commit": "abc", "world_count": 4096,
                                                      "stages": {"torque": {"iterations": 1000, "wall_s": wall_s}}}))
        (run / "config.yaml").write_text(yaml.safe_dump({"train": {"learnable": {"graph": graph}}}))
    bench = tmp_path / "bench.json"
    bench.write_text(json.dumps({"device": "NVIDIA H100", "learnable": {"eager": {"update_s": 2.0},
                                                                         "graph": {"update_s": 0.25}}}))
    record = module.diff_record(str(tmp_path / "exponential"), str(tmp_path / "learnable"), str(bench))
    assert record["update_s"] == 0.25 and record["update_path"] == "graph"
    assert record["stage_ratio"] == pytest.approx(1.1) and record["met"] == {"update_s": True, "stage_ratio": True}
    # a learnable run on the tile path reports the tile timing, and a benchmark without one is refused
    (tmp_path / "learnable" / "config.yaml").write_text(yaml.safe_dump({"train": {"learnable": {"tile_gemm": True}}}))
    with pytest.raises(SystemExit, match="no 'tile' timing"):
        module.diff_record(str(tmp_path / "exponential"), str(tmp_path / "learnable"), str(bench))
    bench.write_text(json.dumps({"device": "NVIDIA H100", "learnable": {"eager": {"update_s": 2.0},
                                                                         "tile": {"update_s": 0.4}}}))
    record = module.diff_record(str(tmp_path / "exponential"), str(tmp_path / "learnable"), str(bench))
    assert record["update_s"] == 0.4 and record["update_path"] == "tile" and not record["met"]["update_s"]
    bench.write_text(json.dumps({"device": "NVIDIA H200", "learnable": {}}))
    with pytest.raises(SystemExit, match="different cards"):
        module.diff_record(str(tmp_path / "exponential"), str(tmp_path / "learnable"), str(bench))


def test_pick_variant_takes_the_passing_variant_whose_lowest_foot_lifts_highest(tmp_path):
    # four position-stage variants of a lease: 0 and 2 meet every threshold (lowest foot 0.035 and 0.05 m), 1 drags
    # a foot (0.003 m) and walks 0.15 m/s too slowly, 3 has no summary yet (its run did not finish)
    import importlib.util

    spec = importlib.util.spec_from_file_location("pick_variant", EXPERIMENTS / "gait_acceptance" / "pick_variant.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    card = {"base_height_m": 0.27, "foot_clearance_m": 0.05, "lowest_foot_clearance_m": 0.035, "duty_factor": 0.6,
            "vx_mps": 0.38, "cmd_vx_mps": 0.4, "falls_per_world": 0.0}
    cards = [card, {**card, "lowest_foot_clearance_m": 0.003, "vx_mps": 0.25},
             {**card, "lowest_foot_clearance_m": 0.05}]
    lines = []
    for n, c in enumerate(cards):
        (tmp_path / f"pos_{n}").mkdir()
        (tmp_path / f"pos_{n}" / "summary.json").write_text(json.dumps({"stages": {}, "quality": {"position": c}}))
        lines.append(f"{n} env.position_rewards.x={n}")
    (tmp_path / "position_variants.txt").write_text("\n".join(lines + ["3 +env.position_rewards.y=1"]) + "\n")
    rows = module.table(tmp_path)
    assert [row["failed"] for row in rows] == [[], ["lowest_foot_clearance_m", "vx_error_mps"], [],
                                               list(module.THRESHOLDS)]
    assert rows[3]["overrides"] == "+env.position_rewards.y=1" and rows[3]["card"] is None
    assert module.pick(rows) == 2 and module.pick(rows[:2]) == 0 and module.pick(rows[1:2]) is None
    # a card of a policy that stands still (no swing: clearance None) misses the clearances and the velocity
    assert module.failed_thresholds({**card, "foot_clearance_m": None, "lowest_foot_clearance_m": 0.0,
                                     "vx_mps": 0.0}) == ["foot_clearance_m", "lowest_foot_clearance_m", "vx_error_mps"]
    assert module.main([str(tmp_path)]) == 0
    assert json.loads((tmp_path / "position_ab.json").read_text())["picked"] == 2


def test_warp_cache_records_the_block_sizes_launches_ask_for():
    # warp_cache.py compiles each module once per block size its launches ask for: a launch with block_dim=8 loads
    # another build (another hash) on a GPU. Recorded per module; launches without one, or of no kernel, add nothing.
    import importlib.util
    from types import SimpleNamespace

    spec = importlib.util.spec_from_file_location("warp_cache", EXPERIMENTS / "gait_acceptance" / "warp_cache.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    calls = []
    wp = SimpleNamespace(launch=lambda *a, **k: calls.append(("launch", a, k)) or "ran",
                         launch_tiled=lambda *a, **k: calls.append(("tiled", a, k)))
    fk, tiled = (SimpleNamespace(module=SimpleNamespace(name=name)) for name in ("articulation", "cholesky"))
    block_dims = {}
    module.record_block_dims(wp, block_dims)
    assert wp.launch(fk, dim=4, block_dim=8) == "ran"  # the launch itself still runs, with its arguments
    wp.launch(kernel=fk, dim=4, block_dim=16)
    wp.launch(fk, dim=4)
    wp.launch_tiled(tiled, dim=4, block_dim=32)
    wp.launch("not a kernel", block_dim=64)
    wp.launch(tiled, dim=4, block_dim=1)  # a CPU's pick of a device-dependent size: the GPU's (Newton: 128)
    assert block_dims == {"articulation": {8, 16}, "cholesky": {32, 128}}
    assert [c[0] for c in calls] == ["launch"] * 3 + ["tiled"] + ["launch"] * 2
    assert calls[0][2] == {"dim": 4, "block_dim": 8}
