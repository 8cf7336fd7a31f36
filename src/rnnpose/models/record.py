"""A network's constructor settings as plain values: what a checkpoint stores to rebuild it.

A class marked `@recorded` keeps the arguments it was constructed with (its defaults included).
`network_record(net)` writes them as plain values beside the class's import path, and
`build_network(record)` constructs the same network again by its classes, with no configuration
framework:

    {"version": 1, "class": "rnnpose.models.loop.RefinementLoop",
     "settings": {"num_cycles": 3, ..., "field": {"class": "rnnpose.models.recurrent_field.RecurrentField",
                                                   "settings": {"corr_levels": 4, ...}}}}

A setting is a number, string, bool, None, list or str-keyed dict of those, an enum (its value),
or a nested record: a `@recorded` module or a dataclass (e.g. `Damping`). Only `@recorded` classes
and dataclasses of `rnnpose` are built from a record: a checkpoint names no other callable.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import importlib
import inspect
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

RECORD_VERSION = 1
_SETTINGS = "_recorded_settings"  # where a @recorded module keeps its constructor arguments
_PLAIN = (bool, int, float, str, type(None))

T = TypeVar("T", bound=type)


def recorded(cls: T) -> T:
    """Mark a module class whose instances keep their constructor arguments (`network_record`).
    A subclass records only where it is marked itself."""
    init = cls.__init__
    signature = inspect.signature(init)
    self_name = next(iter(signature.parameters))

    @functools.wraps(init)
    def __init__(self, *args, **kwargs) -> None:
        init(self, *args, **kwargs)
        if type(self) is not cls:  # a subclass's own constructor records it
            return
        given = signature.bind(self, *args, **kwargs).arguments
        del given[self_name]
        for name, param in signature.parameters.items():
            if param.kind is param.VAR_KEYWORD:
                given.update(given.pop(name, {}))
            elif param.kind is param.VAR_POSITIONAL and given.pop(name, ()):
                raise TypeError(f"{cls.__name__}: positional *{name} cannot be recorded")
        object.__setattr__(self, _SETTINGS, {**_defaults(cls), **given})

    cls.__init__ = __init__
    cls._recorded = cls
    return cls


def network_record(net: Any) -> dict[str, Any]:
    """The versioned record of a `@recorded` network: its class and its settings as plain values.
    Raises TypeError naming the setting that is not one (a module class that is not `@recorded`)."""
    return {"version": RECORD_VERSION, **_record(net, type(net).__name__)}


def build_network(record: dict[str, Any]) -> Any:
    """The network a `network_record` describes (freshly initialised: load its weights next).
    Raises ValueError for a record of another version or one naming a class that is not built
    from records, TypeError (from the constructor) for settings it does not take."""
    if not isinstance(record, dict) or record.get("version") != RECORD_VERSION:
        version = record.get("version") if isinstance(record, dict) else None
        raise ValueError(f"a network record of version {version!r}; this version reads version {RECORD_VERSION}")
    return _build(record, "network")


def is_record(value: Any) -> bool:
    return isinstance(value, dict) and set(value) >= {"class", "settings"}


def _record(obj: Any, where: str) -> dict[str, Any]:
    cls = type(obj)
    if dataclasses.is_dataclass(obj):
        settings = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.init}
    elif getattr(cls, "_recorded", None) is cls and hasattr(obj, _SETTINGS):
        settings = getattr(obj, _SETTINGS)
    else:
        raise TypeError(f"{where}: a {cls.__module__}.{cls.__qualname__} cannot be recorded (not @recorded)")
    return {"class": f"{cls.__module__}.{cls.__qualname__}",
            "settings": {name: _plain(value, f"{where}.{name}") for name, value in settings.items()}}


def _plain(value: Any, where: str) -> Any:
    if isinstance(value, enum.Enum):
        return _plain(value.value, where)
    if isinstance(value, _PLAIN):
        return value
    if isinstance(value, Sequence):  # a list, tuple or config list (as Hydra passes lists)
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, Mapping) and all(isinstance(k, str) for k in value):
        if is_record(value):
            raise TypeError(f"{where}: a dict with the keys of a record would be read back as one")
        return {k: _plain(v, f"{where}.{k}") for k, v in value.items()}
    return _record(value, where)


def _build(record: dict[str, Any], where: str) -> Any:
    cls = _class(record["class"], where)
    settings = {name: _value(value, f"{where}.{name}") for name, value in record["settings"].items()}
    return cls(**settings)


def _value(value: Any, where: str) -> Any:
    if is_record(value):
        return _build(value, where)
    if isinstance(value, list):
        return [_value(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        return {k: _value(v, f"{where}.{k}") for k, v in value.items()}
    return value


def _class(path: str, where: str) -> type:
    module, _, name = str(path).rpartition(".")
    if module.split(".")[0] != "rnnpose":
        raise ValueError(f"{where}: {path} is not an rnnpose class")
    cls = getattr(importlib.import_module(module), name, None)
    if not isinstance(cls, type) or not (getattr(cls, "_recorded", None) is cls or dataclasses.is_dataclass(cls)):
        raise ValueError(f"{where}: {path} is not a class that is built from records")
    return cls


def _defaults(cls: type) -> dict[str, Any]:
    """The constructor's defaults, and those of the base constructors it passes `**kwargs` to."""
    defaults: dict[str, Any] = {}
    for klass in cls.__mro__:
        if "__init__" not in vars(klass):
            continue
        params = inspect.signature(vars(klass)["__init__"]).parameters.values()
        for param in params:
            if param.default is not param.empty and param.kind is not param.VAR_KEYWORD:
                defaults.setdefault(param.name, param.default)
        if not any(param.kind is param.VAR_KEYWORD for param in params):
            break
    return defaults
