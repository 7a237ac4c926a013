"""The one settings mechanism of the three programs (``scout-agent``, ``fusion-server``, ``sim-fleet``).

Each program has one settings class deriving from :class:`ProgramSettings`. Precedence, highest first:
explicit keyword arguments (the program's flags), environment variables ``SCOUTMAP_<FIELD>``, the TOML
file given with ``--config`` (top-level keys named like the fields, or a ``[<TOML_TABLE>]`` table of the
program's own so one file can configure all three), then the defaults. Nothing else reads the
environment.
"""

from __future__ import annotations

import contextvars
import json
import tomllib
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from pydantic import ValidationError
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

S = TypeVar("S", bound="ProgramSettings")

_TOML_FILE: contextvars.ContextVar[Path | None] = contextvars.ContextVar("scoutmap_toml_file", default=None)


class SettingsFileError(ValueError):
    """A settings file or value that cannot be used; the message names the file or the field."""


class _TomlSource(PydanticBaseSettingsSource):
    """The ``--config`` TOML file, chosen per :func:`load_program_settings` call (a context variable,
    so concurrent loads in tests never see each other's file)."""

    def get_field_value(self, field: Any, field_name: str) -> tuple[Any, str, bool]:  # pragma: no cover
        return None, field_name, False

    def __call__(self) -> dict[str, Any]:
        path = _TOML_FILE.get()
        if path is None:
            return {}
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SettingsFileError(f"config file {path} does not exist") from None
        except tomllib.TOMLDecodeError as err:
            raise SettingsFileError(f"config file {path} is not valid TOML: {err}") from None
        table_name = getattr(self.settings_cls, "TOML_TABLE", None)
        own = data.get(table_name) if table_name else None
        table = own if isinstance(own, dict) else data
        unknown = sorted(k for k, v in table.items() if k not in self.settings_cls.model_fields
                         and not isinstance(v, dict))
        if unknown:
            raise SettingsFileError(f"config file {path}: unknown keys {unknown}")
        return {k: v for k, v in table.items() if k in self.settings_cls.model_fields}


def split_list(value: Any) -> Any:
    """List-valued environment variables: JSON (``["a", "b"]``) or comma-separated text."""
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            return json.loads(text)
        return [part.strip() for part in text.split(",") if part.strip()]
    return value


class ProgramSettings(BaseSettings):
    """Base of each program's settings: flags > ``SCOUTMAP_*`` environment > TOML file > defaults."""

    model_config = SettingsConfigDict(env_prefix="SCOUTMAP_", extra="forbid", validate_default=True)
    TOML_TABLE: ClassVar[str | None] = None
    """Name of this program's table in a shared TOML file (top-level keys are used without one)."""

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        """Flags, then environment, then the TOML file; no .env or secret files."""
        return init_settings, env_settings, _TomlSource(settings_cls)


def load_program_settings(cls: type[S], config: Path | str | None = None, **overrides: Any) -> S:
    """``cls`` from ``overrides`` (``None`` values ignored, so a CLI can pass every flag) > environment >
    TOML ``config`` > defaults; raises :class:`SettingsFileError` naming the bad file or field."""
    token = _TOML_FILE.set(Path(config) if config is not None else None)
    try:
        return cls(**{k: v for k, v in overrides.items() if v is not None})
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "settings"
        raise SettingsFileError(f"{where}: {first['msg']}") from None
    except json.JSONDecodeError as err:
        raise SettingsFileError(f"a list-valued setting is neither JSON nor comma-separated: {err}") from None
    finally:
        _TOML_FILE.reset(token)
