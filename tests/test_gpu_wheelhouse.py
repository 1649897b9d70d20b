"""The GPU lease's tools (experiments/gait_acceptance/): a slimmed wheel of the wheelhouse (gpu_wheelhouse.py) drops
its CPU-only files and their RECORD lines, is LZMA-compressed, and pip still installs it; the lease's checks
(gpu_lease.sh, CHECKS_ONLY=1) run on the CPU as its dry run, so that their command lines cannot drift unseen."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _module():
    path = ROOT / "experiments/gait_acceptance/gpu_wheelhouse.py"
    spec = importlib.util.spec_from_file_location("gpu_wheelhouse", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_slim_wheel_drops_cpu_files_and_still_installs(tmp_path):
    files = {"warp/__init__.py": "VALUE = 7\n", "warp/bin/warp-clang.so": "x" * 1000, "warp/tests/test_a.py": "",
             "warp/examples/a.py": "", "warp/bin/warp.so": "y" * 1000}
    info = "warp_lang-0.0.1.dist-info"
    meta = {f"{info}/METADATA": "Metadata-Version: 2.1\nName: warp-lang\nVersion: 0.0.1\n",
            f"{info}/WHEEL": "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n"}
    record = "".join(f"{name},,\n" for name in [*files, *meta]) + f"{info}/RECORD,,\n"
    wheel = tmp_path / "warp_lang-0.0.1-py3-none-any.whl"
    with zipfile.ZipFile(wheel, "w") as zf:
        for name, text in {**files, **meta, f"{info}/RECORD": record}.items():
            zf.writestr(name, text)
    slimmed = tmp_path / "out" / wheel.name
    slimmed.parent.mkdir()
    _module().slim(wheel, slimmed)

    with zipfile.ZipFile(slimmed) as zf:
        names = set(zf.namelist())
        assert {i.compress_type for i in zf.infolist()} == {zipfile.ZIP_LZMA}
        kept_record = zf.read(f"{info}/RECORD").decode()
    assert names == {"warp/__init__.py", "warp/bin/warp.so", *meta, f"{info}/RECORD"}
    assert "warp-clang" not in kept_record and "warp/tests" not in kept_record and "warp/__init__.py" in kept_record

    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--target", str(target),
                    str(slimmed)], check=True, capture_output=True)
    assert (target / "warp/__init__.py").read_text() == "VALUE = 7\n"
    assert not (target / "warp/bin/warp-clang.so").exists() and not (target / "warp/tests").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="the dry run is the CPU machine's (here the GPU tests would run)")
def test_the_lease_checks_dry_run_on_the_cpu(tmp_path):
    """``CHECKS_ONLY=1 LEASE_TINY=... gpu_lease.sh``: each GPU-only test it names exists (collected, then skipped
    here: not counted as passed), and each benchmark runs at CPU size and writes its JSON."""
    root = tmp_path / "lease"
    env = dict(os.environ, CHECKS_ONLY="1", LEASE_TINY="sim.device=cpu sim.world_count=2", PYTHONUNBUFFERED="1",
               PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))  # its `python`
    subprocess.run(["bash", "experiments/gait_acceptance/gpu_lease.sh", str(root)], cwd=ROOT, env=env, check=True,
                   timeout=600)
    log = (root / "lease.log").read_text()
    assert "lease: done (checks only)" in log, log
    for name in ("rollout", "learnable"):
        tests = (root / f"{name}_test.log").read_text()
        assert re.search(r"\b[1-9]\d* skipped", tests) and "passed" not in tests, tests  # they exist, need a GPU
        assert f"lease: {name} graph test not passed" in log and not (root / f"{name}_ok").exists()
    for name in ("rollout", "learnable", "env"):
        assert json.loads((root / f"bench_{name}.json").read_text()), name
    assert log.count("rc=0") == 3, log
