"""Loading the configuration file: YAML, ``${VAR}`` expansion, and errors that name the key.

``${VAR}`` (or ``${VAR:-default}``) in any string expands from the environment given; an unset
variable without a default is an error naming the key. ``CALWATCH_DATABASE_URL`` in that
environment overrides ``database_url`` (how containers point the daemon at PostgreSQL).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from service.config.models import Settings
from service.errors import InvalidConfig

_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::-([^}]*))?\}")
DATABASE_URL_ENV = "CALWATCH_DATABASE_URL"


def load_settings(path: str | Path, env: Mapping[str, str]) -> Settings:
    """Read, expand and validate one configuration file; raise InvalidConfig on any problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise InvalidConfig(str(p), str(p), f"cannot read the file ({e.strerror})") from None
    return parse_settings(text, env, source=str(p))


def parse_settings(text: str, env: Mapping[str, str], *, source: str = "<config>") -> Settings:
    """Validate configuration text (YAML) against the models of API.md."""
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown position"
        raise InvalidConfig(source, where, f"not valid YAML ({getattr(e, 'problem', e)})") from None
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise InvalidConfig(source, type(raw).__name__, "the top level must be a mapping of keys")
    data = _expand(raw, env, ())
    if env.get(DATABASE_URL_ENV):
        data["database_url"] = env[DATABASE_URL_ENV]
    try:
        return Settings.model_validate(data)
    except ValidationError as e:
        raise _first_error(e, data) from None


def _expand(node: Any, env: Mapping[str, str], loc: tuple[str | int, ...]) -> Any:
    if isinstance(node, dict):
        return {k: _expand(v, env, (*loc, str(k))) for k, v in node.items()}
    if isinstance(node, list):
        return [_expand(v, env, (*loc, i)) for i, v in enumerate(node)]
    if isinstance(node, str):

        def sub(m: re.Match[str]) -> str:
            name, default = m.group(1), m.group(2)
            if name in env:
                return env[name]
            if default is not None:
                return default
            raise InvalidConfig(
                _key(loc, None), m.group(0), f"environment variable {name} is not set"
            )

        return _VAR.sub(sub, node)
    return node


def _key(loc: tuple[str | int, ...], data: Any) -> str:
    """``rigs[arm-1].board.square_length``: list items by their id where they have one."""
    out = ""
    node = data
    for part in loc:
        if isinstance(part, int):
            label: str | int = part
            if isinstance(node, list) and part < len(node) and isinstance(node[part], dict):
                label = node[part].get("id", part)
            out += f"[{label}]"
            node = node[part] if isinstance(node, list) and part < len(node) else None
        else:
            out += f".{part}" if out else part
            node = node.get(part) if isinstance(node, dict) else None
    return out or "<top level>"


def _first_error(e: ValidationError, data: Any) -> InvalidConfig:
    err = e.errors(include_url=False)[0]
    loc = tuple(p for p in err["loc"] if isinstance(p, (str, int)))
    value = err.get("input")
    if isinstance(value, (dict, list)):
        value = "{...}" if isinstance(value, dict) else "[...]"
    why = str(err["msg"])
    if err["type"] == "extra_forbidden":
        why = "unknown key (check its spelling against the documented keys)"
    elif err["type"] == "missing":
        why = "required key is missing"
        value = None
    n = e.error_count()
    if n > 1:
        why += f" (and {n - 1} more problem{'s' if n > 2 else ''})"
    return InvalidConfig(_key(loc, data), value, why)
