"""Packed sweeps (decap_diff.sweep): the override grid, and a run packed beside another computes what it computes
alone (CPU, subprocesses)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from decap_diff.sweep import Job, expand, max_param_diff, run, split_top_level

TINY = ["sim.device=cpu", "sim.world_count=2", "train.ppo.num_steps_per_env=4", "stage=position",
        "train.iterations=2", "train.quality=false", "train.exports=[]"]


def test_commas_inside_brackets_or_quotes_do_not_split():
    assert split_top_level("0,1,2") == ["0", "1", "2"]
    assert split_top_level("[position,torque],[torque]") == ["[position,torque]", "[torque]"]
    assert split_top_level("'a,b',c") == ["'a,b'", "c"]
    assert split_top_level("0.5") == ["0.5"]


def test_swept_overrides_give_their_product_each_in_its_own_folder(tmp_path):
    jobs = expand(["robot=go1", "train.seed=0,1", "prior=exponential,none", "env.randomization.stages=[torque]"],
                  tmp_path)
    assert [j.run_dir.name for j in jobs] == [
        "train.seed=0,prior=exponential", "train.seed=0,prior=none",
        "train.seed=1,prior=exponential", "train.seed=1,prior=none"]
    assert jobs[3].overrides == ["robot=go1", "env.randomization.stages=[torque]", "train.seed=1", "prior=none"]
    assert expand(["robot=go1"], tmp_path) == [Job(tmp_path, ["robot=go1"])]


def test_a_packed_run_computes_what_it_computes_alone_and_a_finished_one_is_skipped(tmp_path, capsys):
    alone = Job(tmp_path / "alone", [*TINY, "train.seed=0"])
    packed = [Job(tmp_path / f"packed{s}", [*TINY, f"train.seed={s}"]) for s in (0, 1)]
    run([alone])
    run(packed, pack=2)
    assert max_param_diff(alone, packed[0]) == 0.0  # bit for bit
    assert max_param_diff(alone, packed[1]) > 0.0  # another seed: another policy (the check can fail)
    for job in (alone, *packed):
        summary = json.loads((job.run_dir / "summary.json").read_text())
        assert summary["stages"]["position"]["iterations"] == 2, job.run_dir
        assert "[position] it 2/2" in (job.run_dir / "train.log").read_text()
    before = (alone.run_dir / "position" / "checkpoint.pt").stat().st_mtime_ns
    run([alone])  # finished: skipped, nothing rewritten
    assert "skip" in capsys.readouterr().out
    assert (alone.run_dir / "position" / "checkpoint.pt").stat().st_mtime_ns == before


def test_a_failed_run_is_named_and_the_others_finish(tmp_path):
    good = Job(tmp_path / "good", [*TINY, "train.seed=0"])
    bad = Job(tmp_path / "bad", [*TINY, "train.iteratons=2"])
    with pytest.raises(RuntimeError, match=str(Path("bad") / "train.log")):
        run([bad, good], pack=2)
    assert good.summary() is not None
    assert "iteratons" in (bad.run_dir / "train.log").read_text()


def test_the_command_line_refuses_what_it_cannot_run(tmp_path, capsys):
    from decap_diff.sweep import main

    for argv, message in ((["--root", str(tmp_path), "--pack", "0", "train.seed=0,1"], "--pack 0: must be >= 1"),
                          (["--root", str(tmp_path), "hydra.run.dir=x"], "names each run's folder under --root")):
        with pytest.raises(SystemExit):
            main(argv)
        assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing started
