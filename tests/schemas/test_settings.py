"""The shared settings mechanism: flags > SCOUTMAP_* environment > TOML file > defaults."""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import pytest

from schemas.settings import ProgramSettings, SettingsFileError, load_program_settings


class _Demo(ProgramSettings):
    TOML_TABLE: ClassVar[str | None] = "demo_program"
    mission: str = "default"
    res: float = 0.25
    scouts: int = 1


def test_precedence(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    toml = tmp_path / "c.toml"
    toml.write_text('mission = "from-file"\nres = 0.5\nscouts = 3\n')
    monkeypatch.setenv("SCOUTMAP_RES", "0.75")
    s = load_program_settings(_Demo, toml, scouts=7, mission=None)
    assert (s.mission, s.res, s.scouts) == ("from-file", 0.75, 7)
    assert load_program_settings(_Demo).mission == "default"


def test_program_table_of_a_shared_file_wins(tmp_path: Path) -> None:
    toml = tmp_path / "shared.toml"
    toml.write_text('[demo_program]\nscouts = 4\n\n[other_program]\nsomething = 1\n')
    assert load_program_settings(_Demo, toml).scouts == 4


def test_bad_files_and_values_name_the_problem(tmp_path: Path) -> None:
    unknown = tmp_path / "u.toml"
    unknown.write_text("scouts = 2\ncolour = 'red'\n")
    with pytest.raises(SettingsFileError, match="colour"):
        load_program_settings(_Demo, unknown)
    broken = tmp_path / "b.toml"
    broken.write_text("scouts = = 2")
    with pytest.raises(SettingsFileError, match="not valid TOML"):
        load_program_settings(_Demo, broken)
    with pytest.raises(SettingsFileError, match="does not exist"):
        load_program_settings(_Demo, tmp_path / "missing.toml")
    with pytest.raises(SettingsFileError, match="scouts"):
        load_program_settings(_Demo, None, scouts="many")
