"""YAML configs loaded into frozen dataclasses.

Every error names the file and the key path (``paper_quad.yaml: motor.k_f_N_s2: must be > 0``)
so that a CLI can print it as one line and exit 2.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import yaml


class ConfigError(ValueError):
    """A config file is unreadable or has a bad value. ``str(err)`` is one line."""

    def __init__(self, source: str, key: str, message: str):
        self.source, self.key, self.message = source, key, message
        where = f"{source}: {key}: " if key else f"{source}: "
        super().__init__(where + message)

    def __reduce__(self):  # picklable (worker processes of a campaign raise it to the parent)
        return type(self), (self.source, self.key, self.message)


CONFIGS_ENV = "QUATMPC_CONFIGS"


def config_root() -> Path:
    """The configs/ folder, the first of:

    1. ``$QUATMPC_CONFIGS`` (a user's own set, and the tests' pin on the checkout);
    2. the checkout's top-level ``configs/`` beside ``simbridge/`` (a clone or an editable
       install: the files a developer edits);
    3. the copy shipped in the wheel as package data, ``simbridge/configs/`` (setup.py's
       build hook puts it there), found through ``importlib.resources``.
    """
    env = os.environ.get(CONFIGS_ENV)
    if env:
        return Path(env)
    checkout = Path(__file__).resolve().parent.parent.parent
    if (checkout / "configs").is_dir() and (checkout / "pyproject.toml").is_file():
        return checkout / "configs"
    shipped = resources.files("simbridge") / "configs"
    # pip installs wheels unpacked, so the traversable is a real directory; a zipped install
    # (no Path) falls through to the checkout path, which then reports "unknown ... (none)".
    if isinstance(shipped, Path) and shipped.is_dir():
        return shipped
    return checkout / "configs"


def available(kind: str) -> list[str]:
    folder = config_root() / kind
    return sorted(p.stem for p in folder.glob("*.yaml"))


def resolve(kind: str, name_or_path: str) -> Path:
    """A config by name (``helix``) from configs/<kind>/, or a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") and p.exists():
        return p
    candidate = config_root() / kind / f"{name_or_path}.yaml"
    if candidate.exists():
        return candidate
    names = ", ".join(available(kind)) or "(none)"
    singular = kind[:-1] if kind.endswith("s") else kind
    raise ConfigError(str(name_or_path), "", f"unknown {singular}; valid names: {names}")


def load_yaml(path: Path) -> dict:
    src = path.name
    try:
        with open(path, encoding="utf-8") as f:
            data = yaml.safe_load(f)
    except OSError as e:
        raise ConfigError(src, "", f"cannot read: {e.strerror}") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(src, "", f"invalid YAML{where}") from None
    if not isinstance(data, dict):
        raise ConfigError(src, "", "top level must be a mapping")
    return data


@dataclass
class Reader:
    """Typed access into a YAML mapping that reports file and key path on error."""

    data: dict
    source: str
    prefix: str = ""
    used: set = field(default_factory=set)

    def _key(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def fail(self, key: str, message: str) -> ConfigError:
        return ConfigError(self.source, self._key(key), message)

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ...) -> Any:
        if key not in self.data:
            if default is ...:
                raise self.fail(key, "missing")
            return default
        return self.data[key]

    def number(
        self,
        key: str,
        default: Any = ...,
        *,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
    ) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(key, f"must be a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.fail(key, "must be finite")
        if gt is not None and not v > gt:
            raise self.fail(key, f"must be > {gt:g}")
        if ge is not None and not v >= ge:
            raise self.fail(key, f"must be >= {ge:g}")
        if le is not None and not v <= le:
            raise self.fail(key, f"must be <= {le:g}")
        return v

    def integer(self, key: str, default: Any = ..., *, ge: int | None = None) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(key, f"must be an integer, got {v!r}")
        if ge is not None and v < ge:
            raise self.fail(key, f"must be >= {ge}")
        return v

    def string(self, key: str, default: Any = ..., choices: tuple[str, ...] | None = None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise self.fail(key, f"must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}, got {v!r}")
        return v

    def vector(
        self,
        key: str,
        n: int,
        default: Any = ...,
        check: Callable[[float], bool] | None = None,
        what: str = "",
    ) -> tuple[float, ...]:
        v = self.raw(key, default)
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.fail(key, f"must be a list of {n} numbers")
        out = []
        for i, e in enumerate(v):
            if isinstance(e, bool) or not isinstance(e, (int, float)) or not math.isfinite(e):
                raise self.fail(f"{key}[{i}]", f"must be a finite number, got {e!r}")
            if check is not None and not check(float(e)):
                raise self.fail(f"{key}[{i}]", what or "out of range")
            out.append(float(e))
        return tuple(out)

    def sub(self, key: str, default: Any = ...) -> "Reader":
        v = self.raw(key, default)
        if not isinstance(v, dict):
            raise self.fail(key, "must be a mapping")
        return Reader(v, self.source, f"{self._key(key)}.")

    def items(self, key: str) -> list["Reader"]:
        v = self.raw(key)
        if not isinstance(v, list):
            raise self.fail(key, "must be a list")
        out = []
        for i, e in enumerate(v):
            if not isinstance(e, dict):
                raise self.fail(f"{key}[{i}]", "must be a mapping")
            out.append(Reader(e, self.source, f"{self._key(key)}[{i}]."))
        return out


def open_config(kind: str, name_or_path: str) -> Reader:
    path = resolve(kind, name_or_path)
    return Reader(load_yaml(path), path.name)
