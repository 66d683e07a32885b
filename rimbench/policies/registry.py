"""The registry of learned model kinds: `@register_model("rim")` on a model class.

The built-in kinds and the modules that define them are listed once, in `MODEL_MODULES`;
a module is imported on the first use of its kind, so `model_kinds()` costs no torch import
(the CLI lists the kinds at startup). A model defined elsewhere registers when its module
is imported. This module imports no model module at load time: no import circle.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from rimbench.errors import RimbenchError
from rimbench.policies.config import ModelConfig, get_config

if TYPE_CHECKING:
    from torch import nn

MODEL_MODULES = {"rim": "rimbench.policies.rim",
                 "gru": "rimbench.policies.recurrent",
                 "episodic": "rimbench.policies.episodic"}

_MODELS: dict[str, type] = {}


def register_model(kind: str):
    """Class decorator: register a model class under `kind` (also its `kind` attribute)."""
    def decorate(cls: type) -> type:
        old = _MODELS.get(kind)
        if old is not None and old.__qualname__ != cls.__qualname__:
            raise RimbenchError(f"model kind {kind!r} is already registered as "
                                f"{old.__module__}:{old.__qualname__}")
        cls.kind = kind
        _MODELS[kind] = cls
        return cls
    return decorate


def model_kinds() -> tuple[str, ...]:
    """The model kinds: the built-in ones, then any other registered one."""
    return tuple(MODEL_MODULES) + tuple(k for k in _MODELS if k not in MODEL_MODULES)


def model_class(kind: str) -> type:
    if kind not in _MODELS and kind in MODEL_MODULES:
        importlib.import_module(MODEL_MODULES[kind])
    if kind not in _MODELS:
        raise RimbenchError(f"unknown model kind {kind!r}; known: {', '.join(model_kinds())}")
    return _MODELS[kind]


def make_model(kind: str, config: ModelConfig | str) -> nn.Module:
    cls = model_class(kind)
    return cls(get_config(config) if isinstance(config, str) else config)


def kind_of(model) -> str:
    """The registered kind of a model instance (its exact class, not a subclass)."""
    kind = getattr(type(model), "kind", None)
    if kind is None or _MODELS.get(kind) is not type(model):
        raise RimbenchError(f"{type(model).__name__} is not a registered rimbench model")
    return kind
