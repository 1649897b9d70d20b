"""Robot figure specs and the generator of ``assets/``.

``get_spec(name)`` returns a validated :class:`RobotSpec`; ``asset_path(name, "usd"|"sdf")`` the committed model.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from decap_diff.robots.spec import RobotSpec, SpecError

ASSET_ROOT = Path(__file__).resolve().parents[2] / "assets"


def _registry() -> dict[str, Callable[[], RobotSpec]]:
    from decap_diff.robots import cassie, daisy, go1

    return {"go1": go1.go1, "go1_decap": go1.go1_decap, "cassie_decap": cassie.cassie_decap,
            "daisy": daisy.daisy, "daisy_decap": daisy.daisy_decap}


def robot_names() -> list[str]:
    """Names of every robot variant."""
    return sorted(_registry())


def get_spec(name: str) -> RobotSpec:
    """The validated spec of robot variant ``name``; unknown names raise ``ValueError`` listing the valid ones."""
    registry = _registry()
    if name not in registry:
        raise ValueError(f"unknown robot '{name}'; valid robots: {', '.join(sorted(registry))}")
    return registry[name]().validate()


def asset_path(name: str, kind: str) -> Path:
    """Path of the committed ``usd`` (``assets/usd/<name>.usda``) or ``sdf`` (``assets/sdf/<name>.sdf``) model."""
    suffix = {"usd": "usda", "sdf": "sdf"}
    if kind not in suffix:
        raise ValueError(f"asset kind must be 'usd' or 'sdf', got '{kind}'")
    return ASSET_ROOT / kind / f"{name}.{suffix[kind]}"


__all__ = ["ASSET_ROOT", "RobotSpec", "SpecError", "asset_path", "get_spec", "robot_names"]
