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
    ("train__exports", ["onnx", "tflite"], "train.exports=['onnx', 'tflite']: valid: onnx, torchscript, program"),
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


def test_every_exporter_runs_by_default():
    from decap_diff.policies.export import EXPORTS

    assert tuple(Config().train.exports) == tuple(EXPORTS) == ("onnx", "torchscript", "program")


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
    from decap_diff.policies.ppo import CheckpointError, build_ppo, load_checkpoint, save_checkpoint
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
    # a missing or foreign file: one line naming it, without torch's advice to load it unsafely
    with pytest.raises(CheckpointError, match="missing.pt: no such file"):
        load_checkpoint(tmp_path / "missing.pt")
    text = tmp_path / "notes.txt"
    text.write_text("not a checkpoint\n")
    with pytest.raises(CheckpointError, match="notes.txt: not a readable checkpoint") as raised:
        load_checkpoint(text)
    assert "\n" not in str(raised.value) and "weights_only" not in str(raised.value)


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


NEW_ROBOTS = ("cassie_decap", "daisy", "daisy_decap")  # issue 19's robots


@pytest.mark.parametrize("robot", NEW_ROBOTS)
@pytest.mark.parametrize("extra", [(), ("rewards=paper",), ("randomization=none",), ("prior=none",)])
def test_each_new_robots_composed_config_is_valid(robot, extra):
    cfg = _composed(f"robot={robot}", *extra)
    validate(cfg)
    assert cfg.env.robot == robot
    if "rewards=paper" in extra:
        assert cfg.env.position_rewards == {}  # the paper's pure Table I position stage, whatever the robot sets


@pytest.mark.parametrize(("robot", "nominal"), [
    ("go1", 0.28), ("go1_decap", 0.28),  # the authors' Go1 base_height_target
    ("cassie_decap", 0.9205),  # the DecAP pose touching the ground (no public reference height)
    ("daisy", 0.2499),
    ("daisy_decap", 0.2540),  # the authors' Yuna reference settles at 0.255-0.264 m
])
def test_each_robots_base_height_target_is_its_specs_nominal_height(robot, nominal):
    from decap_diff.robots import get_spec
    from decap_diff.robots.spec import nominal_base_height

    cfg = _composed(f"robot={robot}")
    assert cfg.env.shaping.base_height == 0.0  # 0: the env takes the spec's nominal height (LeggedEnv._shaping_targets)
    spec = get_spec(robot)
    assert nominal_base_height(spec) == pytest.approx(nominal, abs=1e-4)
    assert nominal_base_height(spec) < spec.spawn_height  # spawned above it, not into the ground
    # swing apex above the foot's resting centre, and below the base
    assert spec.foot_radius < cfg.env.shaping.swing_height < nominal_base_height(spec)


def test_cassie_shapes_a_bipeds_position_stage_and_observes_its_angular_velocity():
    cfg = _composed("robot=cassie_decap")
    shaping = cfg.env.position_rewards
    # the authors' Cassie: feet air time 2, no_fly 0.25, termination -200, no stand-still term
    assert shaping["feet_air_time"] == 2.0 and shaping["feet_half_contact"] == 0.25
    assert shaping["is_terminated"] == -200.0 and shaping["stand_still_l1"] == 0.0
    assert shaping["base_height_l2"] == -30.0  # the rest of rewards=shaped
    assert cfg.env.shaping.soft_joint_limit == 0.95
    assert cfg.env.policy_obs[0] == "base_ang_vel" and "base_lin_vel" not in cfg.env.policy_obs
    assert cfg.env.imitation_rewards["imitation_base_height_l2"] == -10.0
    assert _composed("robot=go1").env.position_rewards.get("is_terminated") is None  # Go1's shaping is unchanged


@pytest.mark.parametrize("term", ["feet_clearance_l2", "feet_air_time_variance"])
def test_the_dragging_foot_terms_are_listed_off_and_weighted_by_one_override(term):
    assert _composed("robot=go1").env.position_rewards[term] == 0.0  # not in the trained reward
    weighted = _composed("robot=go1", f"env.position_rewards.{term}=-10")
    validate(weighted)
    assert weighted.env.position_rewards[term] == -10.0


@pytest.mark.parametrize(("robot", "mass", "noise"), [
    ("cassie_decap", [0.0, 0.0], {"joint_pos_rel": 0.01, "joint_vel": 1.5, "projected_gravity": 0.05,
                                  "base_ang_vel": 0.2}),
    ("daisy", [-1.0, 3.0], {}),
    ("daisy_decap", [-1.0, 3.0], {}),
])
def test_cassie_and_daisy_train_their_torque_stage_on_the_authors_randomization(robot, mass, noise):
    from decap_diff.sim.randomization import is_identity
    from decap_diff.train import _env_cfg

    cfg = _composed(f"robot={robot}")
    r = cfg.env.randomization
    assert list(r.friction) == [0.5, 1.25] and list(r.added_base_mass) == mass
    assert (r.push_interval_s, r.push_max_vel) == (15.0, 1.0) and r.obs_noise == noise
    assert not is_identity(_env_cfg(cfg, "decap_torque").randomization)
    assert is_identity(_env_cfg(cfg, "position").randomization)  # the teacher: the nominal robot
    assert is_identity(_env_cfg(cfg, "decap_torque", randomized=False).randomization)  # collection, evaluation
    assert is_identity(_env_cfg(_composed(f"robot={robot}", "randomization=none"), "decap_torque").randomization)


def test_a_device_is_checked_against_the_machine():
    import warp as wp

    from decap_diff.sim.model import DeviceError, resolve_device

    gpus = wp.get_cuda_device_count() if wp.is_cuda_available() else 0
    assert resolve_device("cpu") == "cpu"
    assert resolve_device("") == ("cuda:0" if gpus else "cpu")
    for name in ("gpu", "cuda:x", "cpu:0"):
        with pytest.raises(DeviceError, match=f"device '{name}': expected cpu, cuda or cuda:N"):
            resolve_device(name)
    with pytest.raises(DeviceError, match=f"device 'cuda:{gpus}': this machine has {gpus} CUDA device"):
        resolve_device(f"cuda:{gpus}")
    if gpus:
        assert resolve_device("cuda") == "cuda"
    else:
        with pytest.raises(DeviceError, match="has 0 CUDA device"):
            resolve_device("cuda")
    # the command lines' --device (decap_diff.deploy.cli.device): kept as given, or a usage error naming it
    import argparse

    from decap_diff.deploy import cli

    assert cli.device("") == "" and cli.device("cpu") == "cpu"
    with pytest.raises(argparse.ArgumentTypeError, match="device 'gpu': expected cpu, cuda or cuda:N"):
        cli.device("gpu")


def test_resume_refuses_another_robot_and_names_changed_settings(tmp_path, capsys):
    from omegaconf import OmegaConf

    from decap_diff.train import RunDirError, _check_resumed_config

    started = _composed("robot=go1", "sim.world_count=2")
    (tmp_path / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.structured(started), resolve=True))
    _check_resumed_config(_composed("robot=go1", "sim.world_count=2", "resume=true"), tmp_path)
    assert capsys.readouterr().out == ""  # the same settings: nothing to say
    _check_resumed_config(_composed("robot=go1", "sim.world_count=4", "train.iterations=1500", "resume=true"),
                          tmp_path)
    out = capsys.readouterr().out
    assert "2 setting(s) differ" in out and "sim.world_count 2 -> 4" in out and "; train.iterations " in out
    with pytest.raises(RunDirError, match="holds a run of robot 'go1', not 'cassie_decap': resume it with robot=go1"):
        _check_resumed_config(_composed("robot=cassie_decap", "resume=true"), tmp_path)
