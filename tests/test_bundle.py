"""Policy bundle: rsl_rl extraction, save/load round trip, validation errors, ONNX export, observation builder."""

from __future__ import annotations

import copy
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules.distribution import BetaDistribution, GaussianDistribution, HeteroscedasticGaussianDistribution
from tensordict import TensorDict

from decap_diff.policies.bundle import (
    FORMAT,
    VERSION,
    ActionType,
    BundleError,
    Gains,
    NetworkSpec,
    ObsTerm,
    PolicyBundle,
    PriorSpec,
    build_observation,
    load_bundle,
    save_bundle,
)
from decap_diff.policies.export import export_onnx
from decap_diff.policies.networks import build_actor
from decap_diff.policies.rsl import extract_actor

JOINTS = [f"{leg}_{part}_joint" for leg in ("FR", "FL", "RR", "RL") for part in ("hip", "thigh", "calf")]
GO1_LAYOUT = [
    ObsTerm("projected_gravity", 3, 1.0, 100.0),
    ObsTerm("commands", 3, [2.0, 2.0, 0.25], 100.0),
    ObsTerm("joint_pos_rel", 12, 1.0, 100.0),
    ObsTerm("joint_vel", 12, 0.05, 100.0),
    ObsTerm("last_action", 12, 1.0, 100.0),
]
OBS_DIM = 42
HIDDEN = [32, 16, 8]  # small stand-in for [512, 256, 128]


def _obs(batch: int, seed: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randn(batch, OBS_DIM, generator=generator)


def _rsl_model(distribution: type | None = GaussianDistribution, normalization: bool = True, seed: int = 0):
    """A small rsl_rl actor whose normalizer has non-trivial statistics (mean about 3, std about 0.5 to 2.5)."""
    torch.manual_seed(seed)
    obs = TensorDict({"policy": torch.zeros(4, OBS_DIM)}, batch_size=[4])
    cfg = None if distribution is None else {"class_name": distribution, "init_std": 1.0}
    if distribution is BetaDistribution:
        cfg = {"class_name": distribution, "action_range": (-2.0, 3.0)}
    model = MLPModel(obs, {"actor": ["policy"]}, "actor", 12, HIDDEN, "elu", normalization, cfg)
    model.train()
    scale = torch.linspace(0.5, 2.5, OBS_DIM)
    for i in range(5):
        batch = TensorDict({"policy": 3.0 + scale * _obs(256, 100 + i)}, batch_size=[256])
        model.update_normalization(batch)
    return model.eval()


def _rsl_output(model: MLPModel, obs: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return model(TensorDict({"policy": obs}, batch_size=[obs.shape[0]]))


def _bundle(seed: int = 0) -> tuple[PolicyBundle, MLPModel]:
    torque_model = _rsl_model(seed=seed)
    position_model = _rsl_model(seed=seed + 1)
    torque_arch, torque_sd = extract_actor(torque_model)
    position_arch, position_sd = extract_actor(position_model)
    bundle = PolicyBundle(
        robot="go1",
        joint_names=list(JOINTS),
        default_joint_pos=[0.1, 0.8, -1.5, -0.1, 0.8, -1.5, 0.1, 1.0, -1.5, -0.1, 1.0, -1.5],
        control_dt=0.02,
        sim_dt=0.005,
        obs_layout=list(GO1_LAYOUT),
        obs_clip=100.0,
        action_clip=100.0,
        torque_limits=[23.7, 23.7, 35.55] * 4,
        networks={
            "torque": NetworkSpec(torque_arch, torque_sd, "torque", 8.0),
            "position": NetworkSpec(
                position_arch, position_sd, ActionType.POSITION, 0.25, Gains([20.0] * 12, [0.5] * 12)
            ),
        },
        deployment_gains=Gains([5.0] * 12, [0.2] * 12),
        prior=PriorSpec("exp", 0.09, [20.0] * 12, [0.5] * 12, step=24_000, schedule_state={"step": 24_000}),
        config={"train": {"iterations": 1000, "seed": 1}, "robot": {"name": "go1"}, "hidden": [512, 256, 128]},
        git_commit="0123456789abcdef0123456789abcdef01234567",
    )
    return bundle, torque_model


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, MLPModel]:
    bundle, torque_model = _bundle()
    path = tmp_path_factory.mktemp("bundle") / "policy.pt"
    save_bundle(bundle, path)
    return path, torque_model


def _tampered(saved_path: Path, tmp_path: Path, edit) -> Path:
    raw = torch.load(saved_path, weights_only=True)
    edit(raw)
    path = tmp_path / "policy.pt"
    torch.save(raw, path)
    return path


@pytest.mark.parametrize(
    "distribution", [GaussianDistribution, HeteroscedasticGaussianDistribution, BetaDistribution, None]
)
@pytest.mark.parametrize("normalization", [True, False])
def test_extracted_actor_matches_rsl_model(distribution: type | None, normalization: bool) -> None:
    model = _rsl_model(distribution, normalization)
    if normalization:
        assert float(model.obs_normalizer.mean.mean()) > 2.0  # the statistics were really updated
    arch, state_dict = extract_actor(model)
    actor = build_actor(arch, state_dict)
    obs = 3.0 + _obs(64, 7)
    with torch.no_grad():
        error = (actor(obs) - _rsl_output(model, obs)).abs().max().item()
    assert actor(obs).shape == (64, 12)
    assert error <= 1e-6


def test_round_trip_matches_rsl_model(saved: tuple[Path, MLPModel]) -> None:
    path, torque_model = saved
    bundle = load_bundle(path, robot="go1")
    assert bundle.joint_names == JOINTS and bundle.decimation == 4 and bundle.obs_dim == OBS_DIM
    assert bundle.obs_layout[1].scale == [2.0, 2.0, 0.25]
    assert bundle.networks["position"].pd_gains.kp == [20.0] * 12
    assert bundle.prior.weight == pytest.approx(0.09)
    actor = bundle.actor("torque")
    assert not actor.training
    obs = 3.0 + _obs(128, 3)
    with torch.no_grad():
        error = (actor(obs) - _rsl_output(torque_model, obs)).abs().max().item()
    assert error <= 1e-6
    with pytest.raises(ValueError, match="available"):
        bundle.actor("legs")


def test_file_is_plain_weights_only_data(saved: tuple[Path, MLPModel]) -> None:
    path, _ = saved
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == FORMAT and raw["version"] == VERSION
    assert isinstance(raw["networks"]["torque"]["state_dict"]["mlp.0.weight"], torch.Tensor)
    assert raw["networks"]["torque"]["action"] == {"type": "torque", "scale": 8.0}
    assert raw["obs_layout"][1] == {"name": "commands", "dim": 3, "scale": [2.0, 2.0, 0.25], "clip": 100.0}
    assert not [name for name in os.listdir(path.parent) if name.endswith(".tmp")]  # atomic write left nothing


def test_onnx_matches_torch(saved: tuple[Path, MLPModel], tmp_path: Path) -> None:
    import onnx
    import onnxruntime

    bundle = load_bundle(saved[0])
    onnx_path = export_onnx(bundle, "torque", tmp_path / "torque.onnx")
    model = onnx.load(onnx_path)
    assert model.opset_import[0].version >= 17
    assert [i.name for i in model.graph.input] == ["obs"] and [o.name for o in model.graph.output] == ["actions"]
    assert {p.key: p.value for p in model.metadata_props}["robot"] == "go1"
    session = onnxruntime.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    actor = bundle.actor("torque")
    for batch in (1, 7):
        obs = 3.0 + _obs(batch, batch)
        (out,) = session.run(["actions"], {"obs": obs.numpy()})
        with torch.no_grad():
            assert np.abs(out - actor(obs).numpy()).max() <= 1e-5


def test_torchscript_and_program_exports_match_the_bundle(saved: tuple[Path, MLPModel], tmp_path: Path) -> None:
    """legged_gym-style TorchScript and torch.export programs: same actions as the bundle, metadata inside."""
    import json

    from decap_diff.policies.export import export_program, export_torchscript

    bundle = load_bundle(saved[0])
    actor = bundle.actor("torque")
    script_path = export_torchscript(bundle, "torque", tmp_path / "policy_torque.jit.pt")
    program_path = export_program(bundle, "torque", tmp_path / "policy_torque.pt2")
    extra = {"metadata.json": ""}
    scripted = torch.jit.load(str(script_path), _extra_files=extra)
    assert json.loads(extra["metadata.json"])["robot"] == "go1"
    program = torch.export.load(str(program_path)).module()
    for batch in (1, 7):  # the program's batch axis is dynamic
        obs = 3.0 + _obs(batch, batch)
        with torch.no_grad():
            expected = actor(obs)
            assert torch.allclose(scripted(obs), expected, atol=1e-6)
            assert torch.allclose(program(obs), expected, atol=1e-6)
    with pytest.raises(Exception):  # noqa: B017 - torch.load of a bundle is not TorchScript: the names say which is which
        torch.jit.load(str(saved[0]))


def test_export_files_hands_a_failed_export_on_and_writes_the_rest(saved: tuple[Path, MLPModel], tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch,
                                                                   capsys: pytest.CaptureFixture) -> None:
    """A failing exporter raises without ``on_error``; with it, it is reported per network and the others run; the
    CLI exits 1 and names it."""
    from decap_diff.policies import export

    def broken(bundle, name, path):
        raise RuntimeError(f"no {name}")

    monkeypatch.setitem(export.EXPORTS, "onnx", (broken, ".onnx"))
    bundle = load_bundle(saved[0])
    first, second = bundle.networks
    with pytest.raises(RuntimeError, match=f"no {first}"):
        export.export_files(bundle, tmp_path, ["onnx", "torchscript"])
    failed = []
    written = export.export_files(bundle, tmp_path, ["onnx", "torchscript"],
                                  on_error=lambda kind, name, exc: failed.append((kind, name, str(exc))))
    assert failed == [("onnx", first, f"no {first}"), ("onnx", second, f"no {second}")]
    assert [p.name for p in written] == [f"policy_{first}.jit.pt", f"policy_{second}.jit.pt"]
    # the CLI: exit 1 naming each failed export, the other kind still written
    out = tmp_path / "cli"
    assert export.main([str(saved[0]), "--kinds", "onnx,torchscript", "--out", str(out)]) == 1
    assert f"error: onnx export of {first} failed: no {first}" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in written)


def test_export_cli_writes_checked_files_and_refuses_bad_input(saved: tuple[Path, MLPModel], tmp_path: Path,
                                                              capsys: pytest.CaptureFixture) -> None:
    """``python -m decap_diff.policies.export``: the chosen kinds for both networks, matching the bundle; unknown
    kinds, a corrupt file and another robot's bundle exit 2 and write nothing."""
    from decap_diff.policies.export import main

    out = tmp_path / "out"
    assert main([str(saved[0]), "--kinds", "torchscript,program", "--out", str(out), "--robot", "go1"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["policy_position.jit.pt", "policy_position.pt2", "policy_torque.jit.pt", "policy_torque.pt2"]
    bundle = load_bundle(saved[0])
    obs = 3.0 + _obs(3, 9)
    with torch.no_grad():
        for network in ("position", "torque"):
            assert torch.allclose(torch.jit.load(str(out / f"policy_{network}.jit.pt"))(obs),
                                  bundle.actor(network)(obs), atol=1e-6)
    capsys.readouterr()
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(saved[0].read_bytes()[:200])
    empty = tmp_path / "empty"
    for argv, message in [([str(saved[0]), "--kinds", "onnx,tflite"], "unknown export kind(s) ['tflite']"),
                          ([str(saved[0]), "--kinds", ","], "names no export kind"),
                          ([str(corrupt)], "corrupt.pt"),
                          ([str(saved[0]), "--robot", "cassie"], "cassie")]:
        assert main([*argv, "--out", str(empty)]) == 2
        assert message in capsys.readouterr().err
    assert not empty.exists()
    assert main([str(saved[0]), "--out", str(corrupt)]) == 2  # --out names a file
    assert "corrupt.pt" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda raw: raw.update(format="rsl_rl.checkpoint"), "format is 'rsl_rl.checkpoint', expected"),
        (lambda raw: raw.update(version=2), "version is 2 .*expected 1"),
        (lambda raw: raw.pop("joint_names"), "missing key 'joint_names'"),
        (lambda raw: raw["networks"]["torque"]["arch"].update(output_dim=11), r"networks.torque.arch.output_dim is 11"),
        (lambda raw: raw["networks"]["torque"]["arch"].update(input_dim=45), r"networks.torque.arch.input_dim is 45"),
        (
            lambda raw: raw["networks"]["torque"]["state_dict"]["mlp.2.weight"].__setitem__((0, 0), float("nan")),
            r"networks.torque.state_dict\['mlp.2.weight'\] has 1 non-finite",
        ),  # fmt: skip
        (lambda raw: raw["networks"]["position"]["state_dict"].pop("mlp.4.bias"), "networks.position.state_dict"),
        (lambda raw: raw["torque_limits"].pop(), "torque_limits has 11 values, expected 12"),
        (lambda raw: raw["deployment_gains"]["kd"].append(0.1), "deployment_gains.kd has 13 values, expected 12"),
        (lambda raw: raw["obs_layout"][3].update(dim=11), "networks.torque.arch.input_dim is 42, expected 41"),
        (lambda raw: raw["networks"]["torque"]["action"].update(type="velocity"), "networks.torque.action.type"),
        (lambda raw: raw["networks"]["position"].update(pd_gains=None), "networks.position.pd_gains is None"),
        (lambda raw: raw.update(networks={}), "networks is"),
        (lambda raw: raw.update(sim_dt=0.003), "control_dt 0.02 is .* x sim_dt"),
        (lambda raw: raw.update(extra=1), r"unknown keys \['extra'\]"),
    ],
)
def test_tampered_bundle_names_the_field(saved: tuple[Path, MLPModel], tmp_path: Path, edit, message: str) -> None:
    path = _tampered(saved[0], tmp_path, edit)
    with pytest.raises(BundleError, match=message) as info:
        load_bundle(path)
    assert str(info.value).startswith(str(path))


def test_robot_mismatch(saved: tuple[Path, MLPModel]) -> None:
    with pytest.raises(BundleError, match="robot is 'go1', expected 'cassie'"):
        load_bundle(saved[0], robot="cassie")


def test_unreadable_files(saved: tuple[Path, MLPModel], tmp_path: Path) -> None:
    data = saved[0].read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    noise = tmp_path / "noise.pt"
    noise.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(BundleError, match="not a torch.save archive"):
        load_bundle(truncated)
    with pytest.raises(BundleError, match="not a torch.save archive"):
        load_bundle(noise)
    with pytest.raises(BundleError, match="no such file"):
        load_bundle(tmp_path / "missing.pt")


def test_torch_files_that_are_not_bundles(tmp_path: Path) -> None:
    checkpoint = tmp_path / "model_100.pt"
    torch.save({"actor_state_dict": {"w": torch.ones(2)}, "iter": 100}, checkpoint)
    with pytest.raises(BundleError, match="not a policy bundle: no 'format' key"):
        load_bundle(checkpoint)
    tensor = tmp_path / "tensor.pt"
    torch.save(torch.ones(3), tensor)
    with pytest.raises(BundleError, match="top-level object is Tensor, expected a dict"):
        load_bundle(tensor)
    pickled = tmp_path / "pickled.pt"
    torch.save({"format": FORMAT, "obj": Path("x")}, pickled)  # a pickled class: refused by weights_only
    with pytest.raises(BundleError, match="weights_only loading refuses"):
        load_bundle(pickled)


def test_save_refuses_invalid_and_non_plain(tmp_path: Path) -> None:
    bundle, _ = _bundle()
    bad = copy.deepcopy(bundle)
    bad.torque_limits = bad.torque_limits[:-1]
    with pytest.raises(BundleError, match="torque_limits has 11 values"):
        save_bundle(bad, tmp_path / "policy.pt")
    bad = copy.deepcopy(bundle)
    bad.config = {"train": {"lr": np.float64(1e-3)}}
    with pytest.raises(BundleError, match=r"config.train.lr is numpy.float64, expected plain data"):
        save_bundle(bad, tmp_path / "policy.pt")
    assert not list(tmp_path.iterdir())


def test_torque_only_bundle(tmp_path: Path) -> None:
    bundle, _ = _bundle()
    bundle.networks.pop("position")
    bundle.deployment_gains = None
    bundle.prior = None
    loaded = load_bundle(save_bundle(bundle, tmp_path / "policy.pt"))
    assert list(loaded.networks) == ["torque"] and loaded.prior is None


def test_action_command() -> None:
    bundle, _ = _bundle()
    raw = np.full(12, 0.4)
    raw[0] = 500.0  # clipped to action_clip 100
    torques = bundle.action_command("torque", raw)
    assert torques[0] == pytest.approx(800.0) and torques[1] == pytest.approx(3.2)
    targets = bundle.action_command("position", torch.tensor(raw, dtype=torch.float32))
    assert targets[1].item() == pytest.approx(0.8 + 0.25 * 0.4)


def test_build_observation_scales_and_clips() -> None:
    layout = [ObsTerm("commands", 3, [2.0, 2.0, 0.25], None), ObsTerm("joint_vel", 2, 0.05, 1.0)]
    terms = {"commands": np.array([0.5, -0.25, 2.0]), "joint_vel": np.array([10.0, -30.0]), "unused": np.zeros(4)}
    # commands * [2, 2, 0.25] = [1.0, -0.5, 0.5]; joint_vel * 0.05 = [0.5, -1.5] -> clipped to [0.5, -1.0]
    expected = np.array([1.0, -0.5, 0.5, 0.5, -1.0])
    np.testing.assert_allclose(build_observation(layout, terms), expected)
    # the whole-vector clip 0.75 then caps 1.0 -> 0.75 and -1.0 -> -0.75
    np.testing.assert_allclose(build_observation(layout, terms, clip=0.75), [0.75, -0.5, 0.5, 0.5, -0.75])
    batch = {name: torch.tensor(np.stack([value, value]), dtype=torch.float32) for name, value in terms.items()}
    out = build_observation([term.to_dict() for term in layout], batch)
    assert isinstance(out, torch.Tensor) and out.shape == (2, 5) and out.dtype == torch.float32
    torch.testing.assert_close(out[1], torch.tensor(expected, dtype=torch.float32))
    with pytest.raises(ValueError, match="observation term 'joint_vel' missing"):
        build_observation(layout, {"commands": terms["commands"]})
    with pytest.raises(ValueError, match="'joint_vel' has shape \\(3,\\), expected last dim 2"):
        build_observation(layout, {"commands": terms["commands"], "joint_vel": np.zeros(3)})


def test_bundle_observation_uses_go1_layout() -> None:
    bundle, _ = _bundle()
    terms = {term.name: np.ones(term.dim) for term in bundle.obs_layout}
    obs = bundle.observation(terms)
    assert obs.shape == (OBS_DIM,)
    np.testing.assert_allclose(obs[3:6], [2.0, 2.0, 0.25])
    np.testing.assert_allclose(obs[18:30], 0.05)


def test_bundle_whose_label_contradicts_its_training_config_is_refused(saved, tmp_path):
    # The label says go1_decap while the resolved training config says env.robot=go1: which robot is it for?
    def edit(raw):
        raw["robot"] = "go1_decap"
        raw["config"] = {**raw["config"], "env": {"robot": "go1"}}

    with pytest.raises(BundleError, match="robot is 'go1_decap' but its training config says env.robot='go1'"):
        load_bundle(_tampered(saved[0], tmp_path, edit))


def _flip_inside_member(path: Path, out: Path, prefix: str) -> str:
    """Copy ``path`` to ``out`` with 16 bytes flipped in the middle of the largest member under ``prefix``."""
    import zipfile

    with zipfile.ZipFile(path) as archive:
        member = max((i for i in archive.infolist() if prefix in i.filename), key=lambda i: i.compress_size)
    data = bytearray(path.read_bytes())
    local_header = 30 + len(member.filename.encode()) + int.from_bytes(data[member.header_offset + 28:
                                                                            member.header_offset + 30], "little")
    start = member.header_offset + local_header + member.compress_size // 2
    data[start:start + 16] = bytes(b ^ 0xFF for b in data[start:start + 16])
    out.write_bytes(bytes(data))
    return member.filename


def test_flipped_bytes_inside_a_tensor_are_refused(saved, tmp_path):
    # torch.load itself does not check CRCs: these 16 bytes loaded as weights of 2e25 and a normal-looking report.
    member = _flip_inside_member(saved[0], tmp_path / "policy.pt", "/data/")
    with pytest.raises(BundleError, match="fails its CRC-32 check") as info:
        load_bundle(tmp_path / "policy.pt")
    assert member in str(info.value)


def test_a_code_running_pickle_is_refused_with_its_whole_reason(tmp_path):
    import os

    class Payload:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    path = tmp_path / "policy.pt"
    torch.save({"format": "decap_diff.policy_bundle", "payload": Payload()}, path)
    with pytest.raises(BundleError) as info:
        load_bundle(path)
    message = str(info.value)
    assert "unsupported GLOBAL" in message and "system" in message  # what was refused
    assert "weights_only` set to `False`" not in message  # not torch's advice to run the code
    assert "would run code" in message
