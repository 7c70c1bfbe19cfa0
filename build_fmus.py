#!/usr/bin/env python3
"""Build every FMU of the project into build/fmus/ and validate each with fmpy.

Each pythonfmu FMU carries, in its resources/, the adapter script, a copy of
the `models` package and of `fmus/fmu_base.py`, and the requirements.txt that
`pythonfmu deploy` installs into the host interpreter. A build fails if fmpy's
validation finds any problem.

    python build_fmus.py [--out build/fmus] [NAME ...]
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))

# FMU name -> adapter script
PYTHON_FMUS = {
    "Arm": ROOT / "fmus" / "arm_fmu.py",
    "Muscles": ROOT / "fmus" / "muscles_fmu.py",
    "Cobot": ROOT / "fmus" / "cobot_fmu.py",
    "Task": ROOT / "fmus" / "task_fmu.py",
}


def _stage(tmp: Path) -> list[Path]:
    """The project files every FMU carries, as packages under their own names."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "models", tmp / "models", ignore=ignore)
    (tmp / "fmus").mkdir()
    shutil.copy2(ROOT / "fmus" / "fmu_base.py", tmp / "fmus")
    (tmp / "fmus" / "__init__.py").write_text('"""FMU adapter support."""\n')
    shutil.copy2(ROOT / "fmus" / "fmu_requirements.txt", tmp / "requirements.txt")
    return [tmp / "models", tmp / "fmus", tmp / "requirements.txt"]


def build_python_fmu(script: Path, out: Path, project_files: list[Path]) -> Path:
    from pythonfmu.builder import FmuBuilder
    return FmuBuilder.build_FMU(script, dest=out, project_files=project_files)


def validate(fmu: Path) -> list[str]:
    from fmpy.validation import validate_fmu
    return validate_fmu(str(fmu))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "build" / "fmus", help="output folder")
    ap.add_argument("names", nargs="*", help=f"FMUs to build (default all: {', '.join(PYTHON_FMUS)})")
    args = ap.parse_args(argv)
    unknown = sorted(set(args.names) - set(PYTHON_FMUS))
    if unknown:
        print(f"build_fmus: unknown FMU {', '.join(unknown)}; known: {', '.join(PYTHON_FMUS)}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    failed = False
    with tempfile.TemporaryDirectory(prefix="exocosim_stage_") as tmp:
        project_files = _stage(Path(tmp))
        for name in args.names or PYTHON_FMUS:
            fmu = build_python_fmu(PYTHON_FMUS[name], args.out, project_files)
            problems = validate(fmu)
            if problems:
                failed = True
                print(f"{fmu}: fmpy validate found {len(problems)} problem(s):", file=sys.stderr)
                for p in problems:
                    print(f"  {p}", file=sys.stderr)
            else:
                print(f"built {fmu.relative_to(ROOT) if fmu.is_relative_to(ROOT) else fmu} (fmpy validate: ok)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
