"""Shared fixtures: the project's FMUs and the small test FMUs, built once per session."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
FMU_SOURCES = Path(__file__).parent / "fmu_sources"


@pytest.fixture(scope="session")
def project_fmus() -> Path:
    """Build every project FMU into build/fmus (where the shipped scenarios look) and validate it."""
    import build_fmus
    out = ROOT / "build" / "fmus"
    assert build_fmus.main(["--out", str(out)]) == 0, "build_fmus.py failed (see stderr)"
    return out


@pytest.fixture(scope="session")
def test_fmus(tmp_path_factory) -> Path:
    """The plain pythonfmu test FMUs of tests/fmu_sources (no units, default model descriptions)."""
    from pythonfmu.builder import FmuBuilder
    out = tmp_path_factory.mktemp("test_fmus")
    for script in sorted(FMU_SOURCES.glob("*.py")):
        FmuBuilder.build_FMU(script, dest=out)
    return out


def write_toml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path
