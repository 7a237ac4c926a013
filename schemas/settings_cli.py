"""Command-line flags generated from a :class:`~schemas.settings.ProgramSettings` model.

Every settings field becomes one flag, so a program's ``--help`` lists all of them and no default or help
text is written twice: the help is the field's description (its docstring's first sentence), followed by
the default and the environment variable. Flags are the field names in kebab case (``res_m`` ->
``--res-m``; nested fields dotted: ``slip.eps_p_m`` -> ``--slip.eps-p-m``); a renamed field keeps its
old flag (``LEGACY_NAMES``: ``res`` -> ``res_m`` gives ``--res`` too), and a per-program table of
:class:`Flag` adds the other names the programs had before (``--publish-period``) and metavars. Booleans get
``--name/--no-name``, lists are repeatable flags, ``Literal`` types list their choices.

Parsed values stay text (``None`` when a flag is absent) and are validated by the settings model itself,
so a bad value gets the same error, naming the field, whichever source it came from.
"""

from __future__ import annotations

import argparse
import re
import types
from collections.abc import Collection, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin

from pydantic import BaseModel
from pydantic.fields import FieldInfo

from schemas.settings import ProgramSettings, load_program_settings

S = TypeVar("S", bound=ProgramSettings)

_TYPE_METAVARS: dict[Any, str] = {int: "N", float: "X", str: "TEXT", Path: "PATH"}
_UNIT_METAVARS = {"_s": "S", "_m": "M", "_hz": "HZ", "_mps": "M/S", "_mps2": "M/S²"}


@dataclass(frozen=True)
class Flag:
    """What a settings field's flag adds to the generated one: old flag names that keep working (beyond
    the renamed fields' old names, which come from ``LEGACY_NAMES``), a metavar."""

    aliases: tuple[str, ...] = ()
    metavar: str | None = None


def field_paths(cls: type[BaseModel], prefix: str = "") -> Iterator[tuple[str, FieldInfo]]:
    """``(dotted path, field)`` of every leaf field, nested models flattened (``slip.eps_p_m``)."""
    for name, field in cls.model_fields.items():
        nested = _nested_model(field.annotation)
        if nested is not None:
            yield from field_paths(nested, f"{prefix}{name}.")
        else:
            yield f"{prefix}{name}", field


def env_names(cls: type[ProgramSettings], path: str) -> list[str]:
    """The environment variables of a dotted field path, current name first (``slip.eps_p_m`` ->
    ``SCOUTMAP_SLIP__EPS_P_M``; ``res_m`` -> ``SCOUTMAP_RES_M``, ``SCOUTMAP_RES`` where renamed)."""
    prefix = str(cls.model_config.get("env_prefix", ""))
    delimiter = str(cls.model_config.get("env_nested_delimiter") or "__")
    old = [o for o, new in cls.LEGACY_NAMES.items() if new == path]
    return [(prefix + delimiter.join(name.split("."))).upper() for name in (path, *old)]


def flag_name(path: str) -> str:
    """``slip.eps_p_m`` -> ``--slip.eps-p-m``."""
    return "--" + path.replace("_", "-")


def add_settings_arguments(parser: argparse.ArgumentParser, cls: type[ProgramSettings],
                           flags: Mapping[str, Flag] | None = None, exclude: Collection[str] = ()) -> None:
    """Add ``--config`` and one flag per field of ``cls`` (except the dotted paths in ``exclude``) to
    ``parser``; nested models get an argument group each."""
    flags = flags or {}
    unknown = sorted((set(flags) | set(exclude)) - {p for p, _ in field_paths(cls)})
    if unknown:
        raise ValueError(f"flag table or exclusions name no field of {cls.__name__}: {unknown}")
    table = f", or a [{cls.TOML_TABLE}] table" if cls.TOML_TABLE else ""
    parser.add_argument("--config", type=Path, metavar="TOML",
                        help=f"TOML settings file: keys named like the fields{table} "
                             "(flags > SCOUTMAP_* environment > file > defaults)")
    groups: dict[str, Any] = {}
    for path, field in field_paths(cls):
        if path in exclude:
            continue
        target: Any = parser
        if "." in path:
            group = path.rsplit(".", 1)[0]
            if group not in groups:
                groups[group] = parser.add_argument_group(f"{group}: {_group_doc(cls, group)}")
            target = groups[group]
        _add_field(target, cls, path, field, flags.get(path, Flag()))


def overrides_from_args(cls: type[ProgramSettings], args: argparse.Namespace) -> dict[str, Any]:
    """The flags given on the command line as settings keyword arguments (nested fields as dicts)."""
    out: dict[str, Any] = {}
    for path, _ in field_paths(cls):
        value = getattr(args, path, None)
        if value is None:
            continue
        *parents, leaf = path.split(".")
        node = out
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = value
    return out


def settings_from_args(cls: type[S], args: argparse.Namespace) -> S:
    """``cls`` from parsed flags > environment > ``--config`` file > defaults (raises SettingsFileError)."""
    return load_program_settings(cls, getattr(args, "config", None), **overrides_from_args(cls, args))


# ---- one field -------------------------------------------------------------------------------------------

def _add_field(target: Any, cls: type[ProgramSettings], path: str, field: FieldInfo, flag: Flag) -> None:
    renamed = [flag_name(old) for old, new in cls.LEGACY_NAMES.items() if new == path]
    names = list(dict.fromkeys([flag_name(path), *renamed, *flag.aliases]))
    kwargs = _kind(field.annotation)
    if kwargs.get("action") is not argparse.BooleanOptionalAction:
        kwargs["metavar"] = flag.metavar or _metavar(path, kwargs, _without_none(field.annotation))
    target.add_argument(*names, dest=path, default=None, help=_help(cls, path, field), **kwargs)


def _kind(annotation: Any) -> dict[str, Any]:
    """argparse keywords for a field type (values stay text: the model converts and validates them)."""
    inner = _without_none(annotation)
    if inner is bool:
        return {"action": argparse.BooleanOptionalAction}
    if get_origin(inner) is list:
        return {"action": "append"}
    if get_origin(inner) is Literal:
        return {"choices": [str(c) for c in get_args(inner)]}
    if inner in (str, int, float, Path):
        return {}
    if get_origin(inner) in (Union, types.UnionType) and set(get_args(inner)) <= {str, Path}:
        return {}  # a path or a URL (``--db``): text, the model tells them apart
    raise TypeError(f"no command-line form for a settings field of type {annotation!r}")


def _metavar(path: str, kwargs: Mapping[str, Any], inner: Any) -> str | None:
    if "choices" in kwargs:
        return None
    leaf = path.rsplit(".", 1)[-1]
    for suffix, metavar in sorted(_UNIT_METAVARS.items(), key=lambda kv: -len(kv[0])):
        if leaf.endswith(suffix):
            return metavar
    return "ITEM" if kwargs.get("action") == "append" else _TYPE_METAVARS.get(inner, "VALUE")


def _help(cls: type[ProgramSettings], path: str, field: FieldInfo) -> str:
    text = _first_sentence(field.description or "")
    default = field.get_default(call_default_factory=True)
    shown = f"default {_show(default)}; " if default is not None else ""
    return f"{text} ({shown}env {' or '.join(env_names(cls, path))})".replace("%", "%%").strip()


def _show(value: Any) -> str:
    if isinstance(value, list | tuple):
        return ",".join(str(v) for v in value) or "none"
    return str(value)


_SENTENCE_END = re.compile(r"(?<!\beq)(?<!\bal)(?<!e\.g)(?<!i\.e)\.\s+(?=[A-Z`ε])")
"""A full stop that ends a sentence (not ``eq. 2``, ``et al. (``), followed by its next sentence."""


def _first_sentence(text: str) -> str:
    flat = " ".join(text.split())
    return _SENTENCE_END.split(flat, maxsplit=1)[0].rstrip(".") + ("." if flat else "")


def _group_doc(cls: type[BaseModel], group: str) -> str:
    """The description of the field holding a nested model (else the model's docstring)."""
    model: Any = cls
    field: FieldInfo | None = None
    for name in group.split("."):
        field = model.model_fields[name]
        model = _nested_model(field.annotation)
    text = (field.description if field is not None else None) or model.__doc__ or model.__name__
    return _first_sentence(text).rstrip(".")


def _nested_model(annotation: Any) -> type[BaseModel] | None:
    inner = _without_none(annotation)
    return inner if isinstance(inner, type) and issubclass(inner, BaseModel) else None


def _without_none(annotation: Any) -> Any:
    """``X | None`` -> ``X`` (optional fields take the same flag; absent means "not given")."""
    if get_origin(annotation) in (Union, types.UnionType):
        args = [a for a in get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return annotation


__all__ = ["Flag", "add_settings_arguments", "env_names", "field_paths", "flag_name", "overrides_from_args",
           "settings_from_args"]
