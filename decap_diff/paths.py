"""Where the package's data lives, in a clone and in an installed copy alike.

A clone keeps the generated robot models and reference data in ``assets/`` beside the package; a regular install
(``pip install .``, a wheel) ships that folder inside the package as ``decap_diff/assets/`` (see ``setup.py``). Code
that loads an asset asks :data:`ASSET_ROOT`, never the working directory.
"""

from __future__ import annotations

from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent
"""The ``decap_diff`` package folder."""

_INSTALLED_ASSETS = PACKAGE_ROOT / "assets"
_CLONE_ASSETS = PACKAGE_ROOT.parent / "assets"

SOURCE_TREE = not _INSTALLED_ASSETS.is_dir()
"""True when the package runs from a clone (editable install or ``PYTHONPATH``), False in an installed copy."""

ASSET_ROOT = _CLONE_ASSETS if SOURCE_TREE else _INSTALLED_ASSETS
"""The assets folder: ``usd/``, ``sdf/`` (generated robot models) and ``reference/`` (third-party data)."""
