"""Reading and writing policy bundles: atomic save after validation, checked load with ``weights_only=True``.

:func:`save_bundle` validates before it writes (an invalid bundle is never written) and replaces the file
atomically (:func:`decap_diff.atomic.atomic_write`); :func:`load_bundle` checks the archive's CRC-32 and refuses
pickled code before the fields are validated.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from decap_diff.atomic import atomic_write
from decap_diff.policies.bundle.format import BundleError, PolicyBundle


def save_bundle(bundle: PolicyBundle, path: str | os.PathLike[str]) -> Path:
    """Validate and write a bundle atomically (temporary file in the same folder, then ``os.replace``).

    Args:
        bundle: The bundle.
        path: Destination, e.g. ``run_dir / "policy.pt"``; parent folders are created.

    Returns:
        The destination path.

    Raises:
        BundleError: If the bundle is invalid or holds non-plain data (nothing is written then).
    """
    path = Path(path)
    raw = bundle.to_dict()
    _check_plain_data(raw, str(path), "")
    PolicyBundle.from_dict(raw, source=str(path))
    with atomic_write(path) as file:
        torch.save(raw, file)
    return path


def load_bundle(path: str | os.PathLike[str], robot: str | None = None) -> PolicyBundle:
    """Load and validate a bundle with ``torch.load(path, weights_only=True)`` on the CPU.

    Args:
        path: The ``policy.pt`` file.
        robot: If given, the robot the bundle must be for.

    Returns:
        The validated bundle.

    Raises:
        BundleError: If the file is missing, not a torch archive, truncated, holds pickled code, is not a bundle, or
            any field is invalid; the message names the file, the field and what was expected.
    """
    source = str(path)
    if not os.path.isfile(path):
        raise BundleError(f"{source}: no such file")
    if not zipfile.is_zipfile(path):
        raise BundleError(
            f"{source}: not a torch.save archive (truncated, corrupt, or not written by torch.save); "
            "expected a policy bundle written by save_bundle"
        )
    # torch.load does not check the members' CRC-32: flipped bytes inside a tensor would load as weights.
    try:
        with zipfile.ZipFile(path) as archive:
            damaged = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as err:
        raise BundleError(f"{source}: unreadable torch archive ({type(err).__name__}: {err})") from err
    if damaged is not None:
        raise BundleError(f"{source}: member {damaged!r} fails its CRC-32 check: the file was changed or damaged "
                          "after it was written; refusing to load its weights")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        # torch's message leads with advice to retry with weights_only=False, i.e. to run the file's code: keep the
        # reason (which global it refused), drop the advice
        reason = [line for line in lines if "unsupported" in line.lower() or "blocked" in line.lower()]
        detail = " ".join(reason or [line for line in lines if "weights_only" not in line])
        raise BundleError(
            f"{source}: holds objects that weights_only loading refuses ({detail}); a bundle is plain dicts, lists, "
            "numbers, strings and tensors, and a file that needs more would run code when loaded: it is not loaded"
        ) from err
    except (RuntimeError, EOFError, KeyError, ValueError, zipfile.BadZipFile, OSError) as err:
        raise BundleError(f"{source}: unreadable torch archive ({type(err).__name__}: {str(err)[:200]})") from err
    return PolicyBundle.from_dict(raw, source=source, robot=robot)


_PLAIN_LEAVES = (str, int, float, bool, type(None))


def _check_plain_data(value: Any, source: str, where: str) -> None:
    """Refuse anything ``torch.load(weights_only=True)`` would not read back as plain data."""
    kind = type(value)
    if kind in _PLAIN_LEAVES or kind is torch.Tensor:
        return
    if kind is dict:
        for key, item in value.items():
            if type(key) is not str:
                raise BundleError(
                    f"{source}: {where or 'bundle'} has key {key!r} of type {type(key).__name__}, expected str keys"
                )
            _check_plain_data(item, source, f"{where}.{key}" if where else key)
        return
    if kind in (list, tuple):
        for i, item in enumerate(value):
            _check_plain_data(item, source, f"{where}[{i}]")
        return
    raise BundleError(
        f"{source}: {where} is {kind.__module__}.{kind.__name__}, expected plain data (dict, list, str, int, float, "
        "bool, None, torch.Tensor); convert configs with OmegaConf.to_container(cfg, resolve=True) and arrays with "
        ".tolist()"
    )
