"""Where the deploy files live, and the settings tree they must agree with."""

from __future__ import annotations

import types
import typing
from pathlib import Path

from pydantic import BaseModel

from icocal.settings import ENV_NESTED_DELIMITER, ENV_PREFIX, Settings

ROOT = Path(__file__).resolve().parents[2]
DOCKERFILE = ROOT / "Dockerfile"
DEPLOY = ROOT / "deploy"
UNIT = DEPLOY / "systemd" / "icocal.service"
INSTALLER = DEPLOY / "install.sh"
UDEV_RULE = DEPLOY / "udev" / "60-icocal-i2c.rules"
EXAMPLE_CONFIG = DEPLOY / "config" / "icocal.toml"
COMPOSE = DEPLOY / "compose" / "compose.yaml"


def _nested_model(annotation: object) -> type[BaseModel] | None:
    """The model inside `Model`, `list[Model]` or `Model | None`, else None."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if typing.get_origin(annotation) in (list, typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            model = _nested_model(arg)
            if model is not None:
                return model
    return None


def setting_paths(
    model: type[BaseModel] = Settings, *, into_lists: bool = True
) -> set[tuple[str, ...]]:
    """Every leaf key of the settings tree, e.g. ("server", "port").

    With `into_lists`, the keys of list items count too (("auth", "tokens", "name")).
    """
    paths: set[tuple[str, ...]] = set()
    for name, info in model.model_fields.items():
        nested = _nested_model(info.annotation)
        is_list = typing.get_origin(info.annotation) is list
        if nested is None or (is_list and not into_lists):
            paths.add((name,))
        else:
            paths.update((name, *sub) for sub in setting_paths(nested, into_lists=into_lists))
    return paths


def env_variable_paths() -> dict[str, tuple[str, ...]]:
    """ICOCAL_* variable name -> settings path, for every key an env variable can set."""
    names: dict[str, tuple[str, ...]] = {}
    for path in setting_paths(into_lists=False):
        for depth in range(1, len(path) + 1):  # a table can also be set whole, as JSON
            prefix = path[:depth]
            names[ENV_PREFIX + ENV_NESTED_DELIMITER.join(prefix).upper()] = prefix
    return names
