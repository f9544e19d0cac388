"""A small TOML writer for the generator's session.toml (tables, arrays of tables, scalars, lists)."""

from __future__ import annotations

import json
import math


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"TOML cannot hold {v}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _table(lines: list, name: str, data: dict, array: bool = False) -> None:
    scalars = {k: v for k, v in data.items() if not _is_table(v)}
    if name:
        lines.append(f"\n[[{name}]]" if array else f"\n[{name}]")
    lines += [f"{k} = {_value(v)}" for k, v in scalars.items()]
    for k, v in data.items():
        sub = f"{name}.{k}" if name else k
        if isinstance(v, dict):
            _table(lines, sub, v)
        elif _is_table(v):
            for item in v:
                _table(lines, sub, item, array=True)


def _is_table(v) -> bool:
    return isinstance(v, dict) or (isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v))


def dumps(data: dict, header: str = "") -> str:
    """TOML text of a nested dict of str/int/float/bool/lists (no dates)."""
    lines = [f"# {line}" for line in header.splitlines()]
    _table(lines, "", data)
    return "\n".join(lines).lstrip("\n") + "\n"
