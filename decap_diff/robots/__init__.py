"""Robot figure specs and the generator of ``assets/``.

``get_spec(name)`` returns a validated :class:`RobotSpec`; ``asset_path(name, "usd"|"sdf")`` its generated model.

Robots come from two places: the hand-written specs of this package (``go1.py``, ``cassie.py``, ``daisy.py``) and
spec files written by ``python -m decap_diff.robots.import`` (YAML, :mod:`decap_diff.robots.spec_file`). Spec files
are read from the package's ``robots/imported/`` folder, whose robots' models live in ``assets/`` like the others,
and from every folder named in the environment variable ``DECAP_DIFF_ROBOTS`` (``os.pathsep``-separated), whose
robots' models live beside their spec, in ``<folder>/usd/`` and ``<folder>/sdf/``.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from decap_diff.paths import ASSET_ROOT
from decap_diff.robots.spec import RobotSpec, SpecError

IMPORTED_ROOT = Path(__file__).resolve().parent / "imported"
"""The package's folder of imported spec files (their models go to :data:`ASSET_ROOT` with the built-in ones)."""

ROBOT_PATH_ENV = "DECAP_DIFF_ROBOTS"
"""Environment variable naming more folders of spec files, ``os.pathsep``-separated."""

_ASSET_SUFFIX = {"usd": "usda", "sdf": "sdf"}


@dataclass(frozen=True)
class _Entry:
    build: Callable[[], RobotSpec]
    asset_root: Path
    source: str


def robot_folders() -> list[Path]:
    """Folders whose ``<name>.yaml`` spec files are robots: ``robots/imported/``, then those of ``DECAP_DIFF_ROBOTS``.

    Raises:
        ValueError: when ``DECAP_DIFF_ROBOTS`` names a folder that does not exist.
    """
    folders = [IMPORTED_ROOT]
    for item in os.environ.get(ROBOT_PATH_ENV, "").split(os.pathsep):
        if not item:
            continue
        folder = Path(item).expanduser().resolve()
        if not folder.is_dir():
            raise ValueError(f"{ROBOT_PATH_ENV} names '{item}', which is not a folder")
        if folder not in folders:
            folders.append(folder)
    return folders


def _registry() -> dict[str, _Entry]:
    from decap_diff.robots import cassie, daisy, go1
    from decap_diff.robots.spec_file import read_spec

    built_in = {"go1": go1.go1, "go1_decap": go1.go1_decap, "cassie_decap": cassie.cassie_decap,
                "daisy": daisy.daisy, "daisy_decap": daisy.daisy_decap}
    entries = {name: _Entry(build, ASSET_ROOT, build.__module__) for name, build in built_in.items()}
    for folder in robot_folders():
        for path in sorted(folder.glob("*.yaml")):
            if path.stem in entries:
                raise ValueError(f"robot '{path.stem}' is defined twice: by {entries[path.stem].source} and {path}")
            asset_root = ASSET_ROOT if folder == IMPORTED_ROOT else folder
            entries[path.stem] = _Entry(functools.partial(read_spec, path), asset_root, str(path))
    return entries


def robot_names() -> list[str]:
    """Names of every robot variant."""
    return sorted(_registry())


def get_spec(name: str) -> RobotSpec:
    """The validated spec of robot variant ``name``; unknown names raise ``ValueError`` listing the valid ones."""
    registry = _registry()
    if name not in registry:
        raise ValueError(f"unknown robot '{name}'; valid robots: {', '.join(sorted(registry))}")
    return registry[name].build().validate()


def asset_path(name: str, kind: str) -> Path:
    """Path of the ``usd`` (``<root>/usd/<name>.usda``) or ``sdf`` (``<root>/sdf/<name>.sdf``) model of ``name``.

    The root is :data:`ASSET_ROOT` for the package's robots and the spec file's folder for a robot of
    ``DECAP_DIFF_ROBOTS``.
    """
    if kind not in _ASSET_SUFFIX:
        raise ValueError(f"asset kind must be 'usd' or 'sdf', got '{kind}'")
    entry = _registry().get(name)
    root = entry.asset_root if entry is not None else ASSET_ROOT
    return root / kind / f"{name}.{_ASSET_SUFFIX[kind]}"


__all__ = ["ASSET_ROOT", "IMPORTED_ROOT", "ROBOT_PATH_ENV", "RobotSpec", "SpecError", "asset_path", "get_spec",
           "robot_folders", "robot_names"]
