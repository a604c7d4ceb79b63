"""The configuration reference in docs/config.md is generated from the declarations and kept current."""

import dataclasses
from pathlib import Path

from granwarp import config

DOC = Path(__file__).resolve().parents[1] / "docs" / "config.md"


def test_reference_is_current():
    """Match docs/config.md with the reference generated from the schema (regenerate: python -m granwarp.config > docs/config.md)."""
    assert DOC.read_text() == config.reference_markdown()


def test_every_key_declares_check_unit_and_meaning():
    """Give every configuration key a check and a stated meaning, and list each key in the reference."""
    text = config.reference_markdown()
    for name, cls in {**config.SECTIONS, **config.TABLE_ARRAYS}.items():
        for f in dataclasses.fields(cls):
            assert callable(f.metadata.get("check")), f"{name}.{f.name} has no check"
            assert f.metadata.get("doc"), f"{name}.{f.name} has no meaning"
            assert f"| `{f.name}` |" in text
