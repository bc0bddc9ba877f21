"""The README stays true to the code: every parameter and preset is documented."""
from __future__ import annotations

from pathlib import Path

import pytest

from backhoe_dob.core.config import PARAMS, preset_names

README = (Path(__file__).resolve().parents[1] / 'README.md').read_text()


@pytest.mark.parametrize('name', [p.name for p in PARAMS])
def test_readme_documents_every_parameter(name):
    assert f'`{name}`' in README


@pytest.mark.parametrize('preset', preset_names())
def test_readme_documents_every_preset(preset):
    assert f'`{preset}`' in README


def test_readme_gives_the_two_setup_commands():
    assert 'make demo' in README and 'make test' in README
