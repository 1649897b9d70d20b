"""Reading small YAML or JSON documents that come from elsewhere (sidecars of foreign networks, command schedules).

Such a file is data written by someone else, so reading it must not blow up: YAML anchors and aliases are refused
(a kilobyte of nested aliases expands to gigabytes, a "billion laughs"), so are JSON's ``Infinity`` and ``NaN`` and
files over a size limit; every failure is one line naming the file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

MAX_BYTES = 1 << 20
"""Largest document read [bytes]: a sidecar or a command schedule is a few hundred bytes."""


class DocumentError(ValueError):
    """A document is missing, too large or not valid YAML/JSON (one line naming the file)."""


def read_document(path: str | Path, what: str, max_bytes: int = MAX_BYTES) -> Any:
    """The content of a YAML or JSON file (JSON for a ``.json`` suffix, YAML otherwise).

    Args:
        path: The file.
        what: What the file is (``sidecar``, ``command schedule``), for messages.
        max_bytes: Largest file size read.

    Raises:
        DocumentError: The file is missing or larger than ``max_bytes``, uses YAML aliases or JSON's non-finite
            constants, or does not parse.
    """
    import yaml

    class NoAliasLoader(yaml.SafeLoader):
        """YAML without anchors and aliases."""

        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                event = self.peek_event()
                raise yaml.composer.ComposerError(None, None, f"aliases (*name) are not accepted in a {what}",
                                                  event.start_mark)
            return super().compose_node(parent, index)

    def no_constant(name: str):
        raise ValueError(f"non-finite number {name} is not a valid {what} value")

    path = Path(path)
    if not path.is_file():
        raise DocumentError(f"{path}: no such file ({what})")
    size = path.stat().st_size
    if size > max_bytes:
        raise DocumentError(f"{path}: {size} bytes; a {what} is at most {max_bytes}")
    text = path.read_text()
    is_json = path.suffix.lower() == ".json"
    try:
        return json.loads(text, parse_constant=no_constant) if is_json else yaml.load(text, Loader=NoAliasLoader)  # noqa: S506 (a SafeLoader subclass)
    except (json.JSONDecodeError, yaml.YAMLError, ValueError) as err:
        raise DocumentError(f"{path}: not valid {'JSON' if is_json else 'YAML'} "
                            f"({' '.join(str(err).split())[:300]})") from None
