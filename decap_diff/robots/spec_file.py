"""A robot figure spec as a YAML file: what ``python -m decap_diff.robots.import`` writes and the registry reads.

The file holds every field of :class:`~decap_diff.robots.spec.RobotSpec` and its links, shapes and joints, under a
format tag and version, so an imported robot is data (no code runs when it loads) that a person can read and edit.
Floats are written in their shortest round-trip form: reading a written spec gives back the same spec.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

from decap_diff.atomic import atomic_write
from decap_diff.robots.spec import Inertial, Joint, Link, RobotSpec, Shape, SpecError

FORMAT = "decap_diff.robot_spec"
VERSION = 1


def spec_to_dict(spec: RobotSpec) -> dict[str, Any]:
    """Plain data of ``spec`` (dicts, lists, strings, floats), under the format tag and version."""
    return {"format": FORMAT, "version": VERSION, **_plain(dataclasses.asdict(spec))}


def spec_from_dict(data: dict[str, Any], where: str = "spec") -> RobotSpec:
    """The spec held by ``data`` (as :func:`spec_to_dict` writes it), not yet validated.

    Raises:
        SpecError: naming ``where`` and the entry, on a wrong format tag or version, an unknown or missing key.
    """
    if not isinstance(data, dict):
        raise SpecError(f"{where}: expected a mapping, got {type(data).__name__}")
    if data.get("format") != FORMAT or data.get("version") != VERSION:
        raise SpecError(f"{where}: not a {FORMAT} version {VERSION} file "
                        f"(format {data.get('format')!r}, version {data.get('version')!r})")
    fields = _fields(RobotSpec, {k: v for k, v in data.items() if k not in ("format", "version")}, where)
    fields["links"] = tuple(_link(item, f"{where}: links[{i}]") for i, item in enumerate(fields["links"]))
    fields["joints"] = tuple(
        Joint(**_tuples(_fields(Joint, item, f"{where}: joints[{i}]"), ("origin", "rpy", "axis")))
        for i, item in enumerate(fields["joints"])
    )
    return RobotSpec(**_tuples(fields, ("feet", "termination_links", "penalised_links", "notes")))


def write_spec(spec: RobotSpec, path: str | os.PathLike[str], header: str = "") -> Path:
    """Write ``spec`` as YAML to ``path`` (atomically), with ``header`` as leading comment lines; returns the path."""
    import yaml

    path = Path(path)
    comment = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines())
    text = comment + yaml.dump(spec_to_dict(spec), Dumper=_dumper(), sort_keys=False, default_flow_style=False,
                               width=120, allow_unicode=True)
    with atomic_write(path) as file:
        file.write(text.encode())
    return path


def read_spec(path: str | os.PathLike[str]) -> RobotSpec:
    """The validated spec in the YAML file ``path``; its ``name`` must be the file's stem.

    Raises:
        SpecError: naming the file, on unreadable YAML, a wrong layout, a name that is not the file's, or a spec that
            does not validate.
    """
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise SpecError(f"{path}: not valid YAML: {error}") from None
    spec = spec_from_dict(data, str(path))
    if spec.name != path.stem:
        raise SpecError(f"{path}: the spec's name '{spec.name}' must be the file's name '{path.stem}'")
    try:
        return spec.validate()
    except SpecError as error:
        raise SpecError(f"{path}: {error}") from None


def _dumper() -> type:
    """A safe YAML dumper that writes lists of numbers or of names on one line, everything else one entry a line."""
    import yaml

    class Dumper(yaml.SafeDumper):
        pass

    def sequence(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
        flat = all(isinstance(item, int | float) or (isinstance(item, str) and " " not in item) for item in data)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)

    Dumper.add_representer(list, sequence)
    return Dumper


def _plain(value: Any) -> Any:
    """Tuples as lists and every number as a Python float or int, recursively (what ``yaml.safe_dump`` writes)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, bool | str) or value is None:
        return value
    if isinstance(value, int):
        return int(value)
    return float(value)


def _fields(cls: type, data: Any, where: str) -> dict[str, Any]:
    """``data`` checked against the fields of dataclass ``cls``: no unknown key, every field without default."""
    if not isinstance(data, dict):
        raise SpecError(f"{where}: expected a mapping, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise SpecError(f"{where}: unknown key(s) {unknown}; valid keys: {sorted(names)}")
    required = [f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    missing = [n for n in required if n not in data]
    if missing:
        raise SpecError(f"{where}: missing key(s) {missing}")
    return dict(data)


def _tuples(fields: dict[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    """``fields`` with the lists under ``names`` turned into tuples (the dataclasses are frozen and hashed)."""
    return {k: tuple(v) if k in names and isinstance(v, list) else v for k, v in fields.items()}


def _link(data: Any, where: str) -> Link:
    fields = _fields(Link, data, where)
    inertial = _tuples(_fields(Inertial, fields["inertial"], f"{where}.inertial"), ("com", "inertia"))
    shapes = tuple(
        Shape(**_tuples(_fields(Shape, item, f"{where}.shapes[{i}]"), ("size", "pos")))
        for i, item in enumerate(fields.get("shapes") or ())
    )
    return Link(name=fields["name"], inertial=Inertial(**inertial), shapes=shapes)
