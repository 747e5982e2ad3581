"""Run configurations as YAML files, read into avio's (possibly nested) dataclasses.

A config file is a mapping whose keys are the fields of one dataclass; a nested dataclass is a
nested mapping, and a field left out keeps its default. Every problem — a file that cannot be
read, text that is not YAML, an unknown key, a value of the wrong type, a value the dataclass's
own checks (``__post_init__``, or a ``validate()`` method) reject — is one
:class:`avio.errors.ConfigError` naming the file and the key path::

    configs/run.yaml: tracking.patches_per_frame: expected int, got 'many'
    configs/run.yaml: settings.n_updtes: unknown key; did you mean 'n_updates'?

Types understood: ``int`` (not ``bool``), ``float`` (ints accepted), ``bool``, ``str``,
``Path``, ``None``, ``X | None``, unions, ``Literal[...]``, ``tuple[X, ...]``, ``tuple[X, Y]``,
``list[X]``, ``dict[K, V]``, enums and nested dataclasses. Paths inside a file are used as
written (relative ones relative to the working directory, the repository root in every example
of ``configs/``). :func:`config_to_dict` is the inverse, JSON-safe, with paths made relative
to the repository, so that what is written down never holds one machine's absolute paths.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import os
import re
import types
import typing
from collections.abc import Mapping, Sequence
from functools import cache
from pathlib import Path, PurePath
from typing import Any, Literal, TypeVar

import yaml

from avio.errors import ConfigError
from avio.io_utils import atomic_write_text

T = TypeVar("T")

__all__ = ["config_from_dict", "config_to_dict", "config_yaml", "load_config", "portable_path",
           "repo_root", "write_config_yaml"]

# PyYAML (YAML 1.1) reads ``1e-4`` (no dot) as a string; accept that spelling for floats.
_FLOAT_TEXT = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


class _InvalidError(Exception):
    """One problem at one key path (internal; turned into a ConfigError with the source)."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(problem)
        self.key, self.problem = key, problem


# --------------------------------------------------------------------------- reading


def load_config(path: str | Path | None, cls: type[T],
                overrides: Mapping[str, Any] | None = None) -> T:
    """The ``cls`` described by the YAML file ``path``, with ``overrides`` applied on top.

    ``overrides`` (typically the options given on the command line) are nested mappings or
    dotted keys (``{"settings.n_updates": 5}``); they replace the file's values. A problem with
    an override is reported against ``command line``, one with the file against the file.
    With ``path`` None the config is ``overrides`` alone (the command line without a file).
    """
    if path is None:
        return config_from_dict(_expand_dotted(overrides or {}), cls, "command line")
    path = Path(path)
    source = _display(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{source}: not UTF-8 text") from None
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: not valid YAML: {_yaml_problem(exc)}") from None
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        # PyYAML's constructors raise these on e.g. impossible dates (2020-13-45)
        raise ConfigError(f"{source}: not valid YAML: {exc}") from None
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: expected a mapping of keys at the top, got {_kind(data)}")
    over = _expand_dotted(overrides or {})
    merged = _merge(data, over)
    try:
        return _to_dataclass(merged, cls, "", None)
    except _InvalidError as exc:
        raise ConfigError(_message(_origin(exc.key, over, source), exc)) from None


def config_from_dict(data: Mapping[str, Any], cls: type[T], source: str = "config") -> T:
    """The ``cls`` described by ``data`` (a mapping as read from YAML or JSON), validated.

    ``source`` names where ``data`` came from in the error message (a file, ``command line``).
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: expected a mapping of keys, got {_kind(data)}")
    try:
        return _to_dataclass(data, cls, "", None)
    except _InvalidError as exc:
        raise ConfigError(_message(source, exc)) from None


def _message(source: str, exc: _InvalidError) -> str:
    return f"{source}: {exc.key}: {exc.problem}" if exc.key else f"{source}: {exc.problem}"


@cache
def _hints(cls: type) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except (NameError, TypeError):  # an annotation that cannot be resolved: check nothing
        return {f.name: Any for f in dataclasses.fields(cls)}


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _to_dataclass(data: Mapping[str, Any], cls: type[T], path: str, base: Any) -> T:
    """Build ``cls`` from ``data``; fields not in ``data`` come from ``base`` or the defaults."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = _hints(cls)
    kwargs: dict[str, Any] = {}
    for key in data:
        if not isinstance(key, str):
            raise _InvalidError(path, f"keys must be text, got {_show(key)}")
        if key not in fields:
            close = difflib.get_close_matches(key, list(fields), n=1, cutoff=0.6)
            hint = (f"did you mean '{close[0]}'?" if close
                    else f"known keys: {', '.join(fields)}")
            raise _InvalidError(_join(path, key), f"unknown key; {hint}")
    # a class may name what a nested section given as null by default is merged onto
    section_base = getattr(cls, "config_section_base", None)
    for name, f in fields.items():  # the values given first, then what is missing
        if name in data:
            sub_base = getattr(base, name) if base is not None else _default(f)
            if sub_base is None and callable(section_base):
                sub_base = section_base(name, data)
            kwargs[name] = _convert(data[name], hints.get(name, Any), _join(path, name),
                                    sub_base)
    for name, f in fields.items():
        if name in data:
            continue
        if base is not None:
            kwargs[name] = getattr(base, name)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise _InvalidError(_join(path, name), "missing (this key is required)")
    try:
        obj = cls(**kwargs)
        validate = getattr(obj, "validate", None)
        if callable(validate):
            validate()
    except ConfigError as exc:
        raise _InvalidError(path, str(exc)) from None
    except (ValueError, TypeError, ArithmeticError) as exc:  # a check that is not ConfigError
        raise _InvalidError(path, f"invalid value: {exc}") from None
    return obj


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _convert(value: Any, tp: Any, key: str, base: Any = None) -> Any:
    """``value`` checked against the annotation ``tp`` (and converted: lists to tuples, ...)."""
    if tp is Any or isinstance(tp, (str, typing.ForwardRef, TypeVar)):
        return value
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is type(None):
        if value is None:
            return None
        raise _InvalidError(key, f"expected null, got {_show(value)}")
    if origin is typing.Union or origin is types.UnionType:
        if value is None and type(None) in args:
            return None
        arms = [a for a in args if a is not type(None)]
        if len(arms) == 1:  # Optional[X]: X's own, more precise message
            try:
                return _convert(value, arms[0], key, base)
            except _InvalidError as exc:
                if exc.key != key:
                    raise
                arm = f"expected {_describe(arms[0])}"  # say that null is allowed too
                raise _InvalidError(key, exc.problem.replace(arm, f"{arm} or null", 1)) from None
        for arm in arms:
            try:
                return _convert(value, arm, key, base)
            except _InvalidError:
                continue
        raise _InvalidError(key, f"expected {_describe(tp)}, got {_show(value)}")
    if origin is Literal:
        for allowed in args:
            if type(value) is type(allowed) and value == allowed:
                return value
        raise _InvalidError(key, f"expected {_describe(tp)}, got {_show(value)}")
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise _InvalidError(key, f"expected bool (true or false), got {_show(value)}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise _InvalidError(key, f"expected int, got {_show(value)}")
    if tp is float:
        if isinstance(value, str) and _FLOAT_TEXT.match(value.strip()):
            value = float(value)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            try:
                return float(value)
            except OverflowError:
                raise _InvalidError(key, f"number too large: {_show(value)}") from None
        raise _InvalidError(key, f"expected float, got {_show(value)}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise _InvalidError(key, f"expected text, got {_show(value)}")
    if isinstance(tp, type) and issubclass(tp, PurePath):
        if isinstance(value, (str, PurePath)):
            return tp(value)
        raise _InvalidError(key, f"expected a path (text), got {_show(value)}")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise _InvalidError(key, f"expected {_describe(tp)}, got {_show(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if args and len(value) != len(args):
            raise _InvalidError(key, f"expected {_describe(tp)}, got {_show(value)}")
        if not args:
            return tuple(value)
        return tuple(_convert(v, a, f"{key}[{i}]")
                     for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (list, Sequence) or tp is list:
        if not isinstance(value, (list, tuple)):
            raise _InvalidError(key, f"expected {_describe(tp)}, got {_show(value)}")
        item = args[0] if args else Any
        return [_convert(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise _InvalidError(key, f"expected a mapping, got {_show(value)}")
        kt, vt = args if len(args) == 2 else (Any, Any)
        return {_convert(k, kt, key): _convert(v, vt, _join(key, str(k)))
                for k, v in value.items()}
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        for member in tp:
            if value == member.value or value == member.name:
                return member
        raise _InvalidError(key, f"expected one of {', '.join(repr(m.value) for m in tp)}, "
                            f"got {_show(value)}")
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise _InvalidError(key, f"expected a mapping of {tp.__name__} keys, "
                                     f"got {_show(value)}")
        return _to_dataclass(value, tp, key, base if isinstance(base, tp) else None)
    if isinstance(tp, type):
        if isinstance(value, tp):
            return value
        raise _InvalidError(key, f"expected {tp.__name__}, got {_show(value)}")
    return value  # an annotation this loader does not know: taken as it is


def _describe(tp: Any) -> str:
    """A type annotation in words (``int or null``, ``a list of 2 ints``, ``one of 'a', 'b'``)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is type(None):
        return "null"
    if origin is typing.Union or origin is types.UnionType:
        return " or ".join(_describe(a) for a in args)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_describe(args[0])}"
        return f"a list of {len(args)} values ({', '.join(_describe(a) for a in args)})"
    if origin is list:
        return f"a list of {_describe(args[0])}" if args else "a list"
    if isinstance(tp, type):
        return {str: "text", bool: "bool"}.get(tp, tp.__name__)
    return str(tp)


def _kind(value: Any) -> str:
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return "a list"
    return _show(value)


def _show(value: Any) -> str:
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} value{'' if len(value) == 1 else 's'}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _yaml_problem(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return f"line {mark.line + 1}, column {mark.column + 1}: {problem}" if mark else problem


def _expand_dotted(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1}`` → ``{"a": {"b": 1}}``; nested mappings are kept (and expanded too)."""
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        parts = str(key).split(".")
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"command line: {key}: conflicts with another option")
        if isinstance(value, Mapping):
            value = _merge(node.get(parts[-1], {}), _expand_dotted(value))
        node[parts[-1]] = value
    return out


def _merge(base: Any, over: Mapping[str, Any]) -> Any:
    """``over`` on top of ``base``, mapping by mapping (``over``'s leaves win)."""
    if not isinstance(base, Mapping):
        return dict(over)
    out = dict(base)
    for key, value in over.items():
        out[key] = (_merge(out[key], value)
                    if isinstance(value, Mapping) and isinstance(out.get(key), Mapping) else value)
    return out


def _origin(key: str, over: Mapping[str, Any], source: str) -> str:
    """Who gave the value at the key path ``a.b[2].c``: the command line (``over``), the file
    (``source``), or both (a whole section that the command line changed in part)."""
    node: Any = over
    for part in re.sub(r"\[\d+\]", "", key).split(".") if key else []:
        if not isinstance(node, Mapping) or part not in node:
            return source
        node = node[part]
        if not isinstance(node, Mapping):
            return "command line"
    return f"{source} + command line" if node else source


def _display(path: Path) -> str:
    """``path`` as a user wrote it, or relative to the working directory when inside it."""
    if path.is_absolute():
        try:
            return str(path.relative_to(Path.cwd()))
        except ValueError:
            return str(path)
    return str(path)


# --------------------------------------------------------------------------- writing


def repo_root() -> Path | None:
    """The avio checkout: the one that holds this package, else (the package installed into
    an environment from a checkout) the current folder or its nearest parent with avio's
    ``pyproject.toml``; None outside any checkout."""
    cwd = Path.cwd().resolve()
    for root in (Path(__file__).resolve().parents[1], cwd, *cwd.parents):
        if _is_avio_checkout(root):
            return root
    return None


def _is_avio_checkout(folder: Path) -> bool:
    project = folder / "pyproject.toml"
    try:
        return project.is_file() and 'name = "avio"' in project.read_text()
    except OSError:
        return False


def portable_path(path: str | PurePath, *, outside: Literal["keep", "name"] = "keep",
                  root: Path | None = None) -> str:
    """``path`` as text that holds no machine's absolute path where that can be avoided.

    Relative paths stay as they are; absolute ones inside the repository (``root``, default
    :func:`repo_root`) become relative to it. Absolute paths outside it are kept
    (``outside="keep"``) or reduced to their last component (``outside="name"``, for what is
    shipped, such as the weights' metadata).
    """
    p = Path(path)
    if not p.is_absolute():
        return p.as_posix()
    base = root if root is not None else repo_root()
    if base is not None:
        try:
            return Path(os.path.normpath(p)).relative_to(base.resolve()).as_posix() or "."
        except ValueError:
            pass
    return p.name if outside == "name" else p.as_posix()


def config_to_dict(obj: Any, *, outside: Literal["keep", "name"] = "keep",
                   root: Path | None = None) -> Any:
    """A dataclass (or any value) as plain JSON/YAML values: mappings, lists, text, numbers.

    Tuples become lists, enums their values, paths (``Path`` values and absolute paths given as
    text) text relative to the repository when inside it (see :func:`portable_path`).
    :func:`config_from_dict` reads the result back into an equal object.
    """
    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, enum.Enum):
            return conv(v.value)
        if isinstance(v, PurePath):
            return portable_path(v, outside=outside, root=root)
        if isinstance(v, str):
            return portable_path(v, outside=outside, root=root) if os.path.isabs(v) else v
        if isinstance(v, Mapping):
            return {str(k): conv(x) for k, x in v.items()}
        if isinstance(v, (list, tuple, set, frozenset)):
            return [conv(x) for x in v]
        if v is None or isinstance(v, (bool, int, float)):
            return v
        if hasattr(v, "item"):  # numpy / torch scalars
            return conv(v.item())
        return str(v)

    return conv(obj)


class _Dumper(yaml.SafeDumper):
    """Mappings as blocks, lists of plain values on one line (``crop: [352, 224]``)."""


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flat = all(v is None or isinstance(v, (bool, int, float, str)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flat)


_Dumper.add_representer(list, _represent_list)


def config_yaml(obj: Any, comment: str | None = None) -> str:
    """YAML text of :func:`config_to_dict` (keys in field order), under a ``# comment`` line."""
    text = yaml.dump(config_to_dict(obj), Dumper=_Dumper, sort_keys=False, allow_unicode=True,
                     width=100)
    head = "".join(f"# {line}\n" for line in comment.splitlines()) if comment else ""
    return head + text


def write_config_yaml(obj: Any, path: str | Path, comment: str | None = None) -> None:
    """Write :func:`config_yaml` to ``path`` atomically (never a half-written file)."""
    atomic_write_text(path, config_yaml(obj, comment))
