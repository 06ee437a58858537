"""What the configuration tests share: an ``arm.toml`` written, and the error
one that does not load raises."""

from __future__ import annotations

from pathlib import Path

import pytest

from halfstep.config import load_config
from halfstep.errors import ConfigError


def write_config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "arm.toml"
    path.write_text(text, encoding="utf-8")
    return path


def config_error(tmp_path: Path, text: str) -> str:
    """The error ``text`` does not load with, without the file's name it starts with."""
    path = write_config(tmp_path, text)
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: "), message  # names the file first
    return message.removeprefix(f"{path}: ")
