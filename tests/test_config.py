"""Range checks of the training configuration (decap_diff.conf.schema.validate), the run-directory lock, the
checkpoints' robot identity and the machine defaults (CPU, in process)."""

from __future__ import annotations

import dataclasses

import pytest

from decap_diff.conf.schema import Config, ConfigError, validate


def _config(**dotted) -> Config:
    cfg = Config()
    for key, value in dotted.items():
        *path, leaf = key.split("__")
        node = cfg
        for part in path:
            node = getattr(node, part)
        setattr(node, leaf, value)
    return cfg


def test_the_default_configuration_is_valid():
    validate(Config())


@pytest.mark.parametrize(("key", "value", "message"), [
    ("sim__dt", -0.005, "sim.dt=-0.005: must be > 0"),
    ("sim__dt", float("nan"), "sim.dt=nan: must be > 0"),
    ("sim__decimation", 0, "sim.decimation=0: must be an even integer >= 2"),
    ("sim__decimation", 3, "sim.decimation=3: must be an even integer >= 2"),
    ("sim__world_count", 0, "sim.world_count=0: must be >= 1 or -1"),
    ("sim__world_count", -3, "sim.world_count=-3: must be >= 1 or -1"),
    ("train__iterations", -5, "train.iterations=-5: must be >= 0 or -1"),
    ("train__save_interval", 0, "train.save_interval=0: must be >= 1 or -1"),
    ("train__log_interval", 0, "train.log_interval=0: must be >= 1"),
    ("train__ppo__num_mini_batches", 0, "train.ppo.num_mini_batches=0: must be >= 1"),
    ("env__episode_length_s", 0.0, "env.episode_length_s=0.0: must be > 0"),
    ("env__episode_length_s", 0.01, "shorter than one control step"),
    ("stage", "bogus", "stage='bogus': valid: position, collect, torque, all"),
])
def test_a_bad_value_is_named_with_its_valid_range(key, value, message):
    with pytest.raises(ConfigError) as info:
        validate(_config(**{key: value}))
    assert message in str(info.value)


def test_every_bad_value_is_listed_at_once():
    with pytest.raises(ConfigError) as info:
        validate(_config(sim__dt=-1.0, train__log_interval=0))
    assert "sim.dt=-1.0" in str(info.value) and "train.log_interval=0" in str(info.value)


def test_the_cpu_default_saves_checkpoints_before_its_end():
    # 50 iterations on a CPU with a checkpoint every 50 left nothing to resume from until the end.
    from decap_diff.train import CPU_ITERATIONS, resolve_scale

    scale = resolve_scale(_config(sim__device="cpu"))
    assert scale.iterations == CPU_ITERATIONS and scale.save_interval == 10
    assert resolve_scale(_config(sim__device="cpu", train__save_interval=7)).save_interval == 7


def test_a_run_directory_is_locked_while_a_run_writes_into_it(tmp_path):
    from decap_diff.train import _lock_run_dir

    lock = _lock_run_dir(tmp_path)
    with pytest.raises(RuntimeError, match="in use by another run"):
        _lock_run_dir(tmp_path)
    lock.close()
    _lock_run_dir(tmp_path).close()  # released with its file


def test_a_checkpoint_names_its_robot_and_refuses_another(position_env, tmp_path):
    from decap_diff.conf.schema import PPOCfg
    from decap_diff.policies.ppo import build_ppo, load_checkpoint, save_checkpoint
    from decap_diff.robots import get_spec

    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, build_ppo(position_env, PPOCfg(), seed=0), 3, position_env)
    go1 = get_spec("go1")
    assert load_checkpoint(path, go1)["robot"] == "go1"
    # cassie_decap also has 12 joints: the networks would load, the robot would be wrong
    with pytest.raises(ValueError, match="a checkpoint of robot 'go1', but this run is for 'cassie_decap'"):
        load_checkpoint(path, get_spec("cassie_decap"))
    with pytest.raises(ValueError, match="had other figures"):
        load_checkpoint(path, dataclasses.replace(go1, friction=0.8))


def test_a_read_only_run_directory_fails_before_training(tmp_path):
    # Root writes through permission bits, so the refusing folder is /proc, which refuses new files even to root.
    from pathlib import Path

    from decap_diff.train import check_writable

    with pytest.raises(PermissionError, match="/proc: cannot write there"):
        check_writable(tmp_path, Path("/proc"))
    check_writable(tmp_path)  # a writable folder passes and keeps no probe file
    assert not list(tmp_path.glob(".write_probe*"))
