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
    ("train__rollout", "cuda", "train.rollout='cuda': valid: auto, eager, graph"),
    ("env__episode_length_s", 0.0, "env.episode_length_s=0.0: must be > 0"),
    ("env__episode_length_s", 0.01, "shorter than one control step"),
    ("stage", "bogus", "stage='bogus': valid: position, collect, torque, all"),
    ("env__randomization__stages", ["torq"], "env.randomization.stages: ['torq'] are not training stages"),
    ("env__randomization__friction", (1.0, 0.5), "env.randomization.friction=[1.0, 0.5]: low must not exceed"),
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


def _composed(*overrides: str):
    """The configuration ``python -m decap_diff.train OVERRIDES`` trains (Hydra compose, schema-typed)."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from decap_diff.conf.schema import register

    register()
    with initialize_config_module("decap_diff.conf", version_base=None):
        return OmegaConf.to_object(compose("config", overrides=list(overrides)))


def test_go1_trains_its_torque_stage_on_the_randomized_robot_by_default():
    from decap_diff.sim.randomization import is_identity
    from decap_diff.train import _env_cfg

    cfg = _composed("robot=go1")
    r = cfg.env.randomization
    assert list(r.friction) == [0.5, 1.25] and list(r.added_base_mass) == [-1.0, 3.0]  # the authors' set
    assert r.obs_noise == {"joint_pos_rel": 0.01, "joint_vel": 1.5, "projected_gravity": 0.05}  # plus noise
    assert not is_identity(_env_cfg(cfg, "decap_torque").randomization)
    assert not is_identity(_env_cfg(cfg, "torque").randomization)
    assert is_identity(_env_cfg(cfg, "position").randomization)  # the teacher: the nominal robot
    assert is_identity(_env_cfg(cfg, "decap_torque", randomized=False).randomization)  # collection, evaluation
    both = _composed("robot=go1", "env.randomization.stages=[position,torque]")
    assert not is_identity(_env_cfg(both, "position").randomization)
    for plain in (_composed("robot=go1", "randomization=none"), _composed("robot=go1_decap")):
        assert is_identity(_env_cfg(plain, "decap_torque").randomization)
