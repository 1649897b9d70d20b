"""Hydra configuration: dataclass schemas (``schema.py``) and YAML groups (robot/, prior/, terrain/, train/)."""
