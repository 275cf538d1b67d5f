"""Strict JSON -> dataclass conversion of experiment configs (``configs/experiments/*.json``).

Every key is checked against the dataclass it fills: unknown keys, missing required keys and
values of the wrong type are :class:`ConfigError` naming the file and the key path, e.g.
``x.json: models[1]: steps ...``. An ``env`` object becomes a
:class:`~lerobot_eam.envs.configuration.PandaGraspConfig` (its other fields keep their defaults).
"""

from __future__ import annotations

import dataclasses
import json
import types
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any, Union, get_args, get_origin, get_type_hints

from lerobot_eam.envs.configuration import PandaGraspConfig
from lerobot_eam.experiments.config import ExperimentConfig
from lerobot_eam.experiments.specs import ConfigError, env_config


def _type_name(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if tp is PandaGraspConfig:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected an object of env fields, got {_type_name(value)}")
        return env_config(value, where)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            if type(None) in get_args(tp):
                return None
            raise ConfigError(f"{where}: must not be null")
        return _convert(args[0], value, where)
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {_type_name(value)}")
        (item,) = get_args(tp)
        return [_convert(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected an object, got {_type_name(value)}")
        return dict(value)
    if is_dataclass(tp):
        return _build(tp, value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {where}")


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _build(cls: type, data: Any, where: str) -> Any:
    here = where or "top level"
    if not isinstance(data, dict):
        raise ConfigError(f"{here}: expected an object, got {_type_name(data)}")
    hints = get_type_hints(cls)
    public = [f for f in fields(cls) if not f.metadata.get("internal")]
    allowed = {f.name for f in public}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{here}: unknown key(s) {unknown}; allowed keys are {sorted(allowed)}")
    missing = [
        f.name for f in public
        if f.name not in data and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ConfigError(f"{here}: missing required key(s) {missing}")
    kwargs = {k: _convert(hints[k], v, _join(where, k)) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as e:
        raise ConfigError(f"{here}: {e}") from None


def parse_config(data: dict, source: str = "<config>") -> ExperimentConfig:
    """An :class:`ExperimentConfig` from a JSON object; :class:`ConfigError` names the bad key path."""
    try:
        return _build(ExperimentConfig, data, "")
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None


def load_config(path: str | Path) -> ExperimentConfig:
    """Parse ``path`` (a JSON file); errors name the file and the key path, e.g. ``x.json: models[1]: steps ...``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such experiment config") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path}: not valid JSON ({e})") from None
    return parse_config(data, str(path))


__all__ = ["load_config", "parse_config"]
