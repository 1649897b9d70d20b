"""A regular install (``pip install .``, a wheel) ships the assets the code loads and the Drake verification.

A copy of the source tree, with one imported robot added the way ``python -m decap_diff.robots.import`` adds it, is
built into a wheel offline; the wheel's members are checked, then it is installed into a plain folder, and a Python
started elsewhere with only that folder on ``PYTHONPATH`` finds every robot's models, the reference data, and builds
a Drake plant from the installed SDF.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from test_robot_import import quadruped_urdf  # tests/ is on sys.path (pytest's rootdir conftest)

from decap_diff.robots import robot_names
from decap_diff.robots.generate import sdf_text, usd_text
from decap_diff.robots.importer import import_robot, read_robot_file
from decap_diff.robots.spec_file import write_spec

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("decap_diff", "verify", "assets", "setup.py", "pyproject.toml", "README.md")
MAX_WHEEL_BYTES = 3 * 2**20  # today about 0.7 MiB, most of it the authors' reference CSV

PROBE = """
import json, sys
import decap_diff, decap_diff.paths as paths
from decap_diff.imitation import DECAP_GO1_CSV
from decap_diff.robots import asset_path, get_spec, robot_names
from verify.drake_plant import build_twin
spec = get_spec("tinyquad")
twin = build_twin(spec)
print(json.dumps({
    "package": decap_diff.__file__, "source_tree": paths.SOURCE_TREE, "robots": robot_names(),
    "assets": {name: [str(asset_path(name, kind)) for kind in ("usd", "sdf")] for name in robot_names()},
    "missing": [str(asset_path(n, k)) for n in robot_names() for k in ("usd", "sdf") if not asset_path(n, k).is_file()],
    "csv": DECAP_GO1_CSV.is_file(), "drake_mass": twin.plant.CalcTotalMass(twin.plant.CreateDefaultContext()),
}))
"""


def _pip(*args: str, cwd: Path) -> None:
    result = subprocess.run([sys.executable, "-m", "pip", *args], cwd=cwd, capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """(wheel, install folder, source copy): a wheel of a copy of the source tree plus an imported ``tinyquad``."""
    pytest.importorskip("setuptools", minversion="68", reason="the wheel is built with this environment's setuptools")
    root = tmp_path_factory.mktemp("packaging")
    source = root / "source"
    for name in SOURCES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, source / name,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
        else:
            shutil.copy2(REPO / name, source / name)
    (root / "tinyquad.urdf").write_text(quadruped_urdf())
    spec = import_robot(read_robot_file(root / "tinyquad.urdf"), "tinyquad", kp=20, kd=0.5,
                        default_pose={"*_thigh_joint": 0.8, "*_calf_joint": -1.5})
    write_spec(spec, source / "decap_diff/robots/imported/tinyquad.yaml")
    (source / "assets/usd/tinyquad.usda").write_text(usd_text(spec))
    (source / "assets/sdf/tinyquad.sdf").write_text(sdf_text(spec))
    _pip("wheel", "--no-deps", "--no-build-isolation", "-q", str(source), "-w", str(root / "dist"), cwd=root)
    (built,) = (root / "dist").glob("decap_diff-*.whl")
    _pip("install", "--no-deps", "-q", "--target", str(root / "site"), str(built), cwd=root)
    return built, root / "site", source


def test_wheel_holds_assets_and_verify_and_nothing_else(wheel):
    built, _, source = wheel
    members = set(zipfile.ZipFile(built).namelist())
    modules = {p.relative_to(source).as_posix() for top in ("decap_diff", "verify")
               for p in (source / top).rglob("*.py")}
    assert modules - members == set()  # a folder without __init__.py would be left out (setup.py's find_packages)
    for name in [*robot_names(), "tinyquad"]:
        assert {f"decap_diff/assets/usd/{name}.usda", f"decap_diff/assets/sdf/{name}.sdf"} <= members, name
    assert "decap_diff/assets/reference/decap_go1/imitation_data_go1_and_go2.csv" in members
    assert "decap_diff/assets/reference/decap_go1/LICENSE" in members
    assert "decap_diff/robots/imported/tinyquad.yaml" in members
    assert {"decap_diff/conf/config.yaml", "decap_diff/conf/robot/go1.yaml"} <= members
    assert {"verify/drake_rollout.py", "verify/drake_plant.py", "verify/__init__.py"} <= members
    tops = {m.split("/", 1)[0] for m in members} - {"decap_diff", "verify"}
    assert len(tops) == 1 and tops.pop().endswith(".dist-info")  # no experiments/, tests/, benchmarks/, runs/
    assert not [m for m in members if m.endswith((".pt", ".npz", ".onnx", ".rrd", ".pyc"))]
    assert built.stat().st_size < MAX_WHEEL_BYTES


def test_installed_copy_finds_its_assets_from_elsewhere(wheel, tmp_path):
    _, site, _ = wheel
    env = {**os.environ, "PYTHONPATH": str(site)}  # the clone is not on the path: cwd is elsewhere
    result = subprocess.run([sys.executable, "-c", PROBE], cwd=tmp_path, env=env, capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    probe = json.loads(result.stdout.strip().splitlines()[-1])
    assert Path(probe["package"]).is_relative_to(site) and probe["source_tree"] is False
    assert set(probe["robots"]) == {*robot_names(), "tinyquad"}
    assert probe["missing"] == [] and probe["csv"] is True
    for paths in probe["assets"].values():
        assert all(Path(p).is_relative_to(site / "decap_diff" / "assets") for p in paths)
    assert probe["drake_mass"] == pytest.approx(8.0, rel=1e-12)
