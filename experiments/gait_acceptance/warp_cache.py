"""Compile, on this CPU machine, the sm_90 (H100/H200) binaries of every Warp module a GPU lease will load.

A fresh lent machine compiles each Warp module on first use, minutes of scarce device time. This runs a CPU workload
(pytest on the given tests: what they load is what the lease's tests and training stages load), then compiles each
module it loaded for sm_90 as a CUBIN into a Warp kernel cache, and packs it as OUT (a tar of `warpcache/`) with a
`sitecustomize.py` that makes Warp load CUBINs. On the GPU machine:

    tar xf warpcache.tar -C /tmp && cp /tmp/warpcache/sitecustomize.py /tmp/site/
    export WARP_CACHE_PATH=/tmp/warpcache DECAP_WARP_CUBIN=1

A module whose source differs on the GPU (device-dependent kernels) misses the cache and compiles there as usual.
After an edit to one of the project's kernels, `--update MODULE` recompiles that module alone into the existing OUT
(e.g. `--update decap_diff.sim.diff`: 5 s here).

    python experiments/gait_acceptance/warp_cache.py [--out .whl/warpcache.tar] [PYTEST_ARGS ...]
    python experiments/gait_acceptance/warp_cache.py --update decap_diff.sim.diff
"""

from __future__ import annotations

import argparse
import shutil
import tarfile
import tempfile
from pathlib import Path

SITECUSTOMIZE = '''import os

if os.environ.get("DECAP_WARP_CUBIN"):  # load the sm_90 CUBINs of the prebuilt cache, not driver-JIT PTX
    import warp

    warp.config.cuda_output = "cubin"
'''
DEFAULT_TESTS = ["tests/test_rollout.py", "tests/test_diff.py", "tests/test_train.py", "tests/test_learnable.py"]


CPU_CHOICE_ON_GPU = {1: 128}
"""Block sizes that a launch picks by device, as this CPU workload sees them -> what a GPU launch picks: Newton's
narrow phase launches with ``1 if device.is_cpu else 128`` (2026-12-24: its GJK and primitive builds at 128 have the
hashes ``97800d8`` and ``f9a8d5f`` that a GPU lease compiled for 37 s despite the cache)."""


def record_block_dims(wp, block_dims: dict[str, set[int]]) -> None:
    """Record, per Warp module, the block sizes that ``wp.launch``/``wp.launch_tiled`` calls ask for.

    A CPU launch runs with a block of 1 whatever it asks, so the workload here only shows what a GPU would load: e.g.
    Newton's forward kinematics launches with ``block_dim=8`` (Go1), which on a GPU is a build of
    ``newton._src.sim.articulation`` with its own hash (2026-12-24: compiled there for 20 s despite the cache).
    """
    for name in ("launch", "launch_tiled"):
        launch = getattr(wp, name)

        def recording(*args, _launch=launch, **kwargs):
            kernel, block_dim = kwargs.get("kernel", args[0] if args else None), kwargs.get("block_dim")
            if block_dim is not None and getattr(kernel, "module", None) is not None:
                size = CPU_CHOICE_ON_GPU.get(int(block_dim), int(block_dim))
                block_dims.setdefault(kernel.module.name, set()).add(size)
            return _launch(*args, **kwargs)

        setattr(wp, name, recording)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path(".whl/warpcache.tar"))
    parser.add_argument("--arch", type=int, default=90)
    parser.add_argument("--update", nargs="+", metavar="MODULE", help="recompile these Python modules' Warp modules "
                        "into the existing OUT instead of running the workload (at their default block size only: "
                        "without a workload no launch tells the others)")
    parser.add_argument("pytest_args", nargs="*", default=DEFAULT_TESTS)
    args = parser.parse_args()

    import warp as wp

    wp.init()  # before kernel_cache_dir is set below, which init would otherwise nest under a version folder
    block_dims: dict[str, set[int]] = {}  # module name -> block sizes its kernels were launched with
    if args.update:
        import importlib

        for name in args.update:
            importlib.import_module(name)  # defines its kernels in the Warp module of the same name
        loaded = [wp.get_module(name) for name in args.update]
    else:
        import pytest

        # in this process (no xdist workers: the modules to compile are the ones this process loads)
        record_block_dims(wp, block_dims)
        rc = pytest.main(["-q", "-x", "-p", "no:cacheprovider", "-o", "addopts=", *args.pytest_args])
        if rc not in (0, 5):
            raise SystemExit(f"warp_cache: the workload failed (pytest rc {rc}); no cache written")
        from warp._src.context import user_modules

        loaded = [m for m in user_modules.values() if m.execs]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "warpcache"
        if args.update:
            with tarfile.open(args.out) as tar:  # plain or gzip (tarfile detects which)
                tar.extractall(tmp, filter="data")
            for module in loaded:  # the stale builds of an updated module
                for stale in (root / wp.config.version).glob(f"wp_{module.name}_*"):
                    shutil.rmtree(stale)
        wp.config.kernel_cache_dir = str(root / wp.config.version)
        failed = []
        for n, module in enumerate(loaded):
            default = module.options["block_dim"]
            for block_dim in [default, *sorted(block_dims.get(module.name, set()) - {default})]:
                # a launch with its own block_dim loads another build of the module (another hash) on the GPU
                module.options["block_dim"] = block_dim
                try:
                    wp.compile_aot_module(module, arch=args.arch, use_ptx=False)
                except Exception as error:  # a module that cannot compile for the GPU here compiles there instead
                    failed.append(f"{module.name} (block_dim {block_dim}): {error}")
                finally:
                    module.options["block_dim"] = default
            variants = f" (block_dim {sorted(block_dims[module.name])})" if module.name in block_dims else ""
            print(f"warp_cache: {n + 1}/{len(loaded)} {module.name}{variants}", flush=True)
        for path in root.rglob("*"):
            if path.suffix in (".cu", ".cpp", ".o"):
                path.unlink()
        # the tile modules' link-time inputs (30 MB on 2026-12-24): needed to build a CUBIN, not to load one
        shutil.rmtree(root / wp.config.version / "lto", ignore_errors=True)
        (root / "sitecustomize.py").write_text(SITECUSTOMIZE)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        # gzip: 20 MB of CUBINs pack into 3.4 MB, room beside the last wheelhouse part in one call's carry
        with tarfile.open(args.out, "w:gz") as tar:
            tar.add(root, arcname="warpcache")
        size = args.out.stat().st_size / 1e6
        print(f"warp_cache: {len(loaded) - len(failed)} modules for sm_{args.arch}, {size:.1f} MB in {args.out}")
        for line in failed:
            print(f"warp_cache: not compiled: {line}")


if __name__ == "__main__":
    main()
