"""Build the C test FMUs of this folder with gcc (Linux, 64 bit).

    build_stopper(out_dir) -> out_dir / "Stopper.fmu"

or from the command line: python tests/fmu_sources/c/build_c_fmus.py OUT_DIR

The FMI 2.0 headers come from the installed fmpy (fmpy/c-code). The GUID written to
modelDescription.xml is read from the STOPPER_GUID define of Stopper.c, so the two
cannot drift apart.
"""
from __future__ import annotations

import platform
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
STOPPER_C = HERE / "Stopper.c"
CFLAGS = ["-shared", "-fPIC", "-O2", "-Wall", "-Wextra", "-Werror", "-std=c99", "-pedantic",
          "-fvisibility=hidden"]   # fmi2Functions.h marks the fmi2* functions visible, nothing else is exported

STOPPER_MODEL_DESCRIPTION = """\
<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="Stopper"
  guid="{guid}"
  description="Test FMU: steps its own clock y until t_stop, then ends the simulation (terminate = true: fmi2Discard with fmi2Terminated) or fails to step (terminate = false: a plain fmi2Discard)"
  generationTool="exocosim tests/fmu_sources/c/build_c_fmus.py"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">

  <CoSimulation
    modelIdentifier="Stopper"
    needsExecutionTool="false"
    canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="false"
    maxOutputDerivativeOrder="0"
    canRunAsynchronuously="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="true"
    canGetAndSetFMUstate="false"
    canSerializeFMUstate="false"
    providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="Stopper.c"/>
    </SourceFiles>
  </CoSimulation>

  <UnitDefinitions>
    <Unit name="s">
      <BaseUnit s="1"/>
    </Unit>
  </UnitDefinitions>

  <LogCategories>
    <Category name="logEvents" description="Life-cycle messages (with loggingOn)"/>
    <Category name="logStatusDiscard" description="Why a call returned fmi2Discard (always on unless switched off)"/>
    <Category name="logStatusError" description="Why a call returned fmi2Error (always on unless switched off)"/>
    <Category name="logAll" description="All of the above"/>
  </LogCategories>

  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.1"/>

  <ModelVariables>
    <!-- 1 --> <ScalarVariable name="t_stop" valueReference="0" causality="parameter" variability="fixed" initial="exact"
      description="Time at which the FMU stops: a step passing it ends at t_stop (terminate = true) or is refused (terminate = false)">
      <Real unit="s" start="{t_stop}"/>
    </ScalarVariable>
    <!-- 2 --> <ScalarVariable name="terminate" valueReference="1" causality="parameter" variability="fixed" initial="exact"
      description="true: at t_stop ask the master to end the simulation (fmi2Discard, fmi2Terminated = true); false: refuse the step with a plain fmi2Discard">
      <Boolean start="{terminate}"/>
    </ScalarVariable>
    <!-- 3 --> <ScalarVariable name="u" valueReference="2" causality="input" variability="continuous"
      description="An input; the FMU only reports it back as u_seen">
      <Real unit="s" start="{u}"/>
    </ScalarVariable>
    <!-- 4 --> <ScalarVariable name="y" valueReference="3" causality="output" variability="continuous" initial="calculated"
      description="The FMU's own clock: the time it has stepped to (the start time in Initialization Mode)">
      <Real unit="s"/>
    </ScalarVariable>
    <!-- 5 --> <ScalarVariable name="u_seen" valueReference="4" causality="output" variability="discrete" initial="exact"
      description="The value of u at the start of the last step that advanced the clock (start value before the first)">
      <Real unit="s" start="{u_seen}"/>
    </ScalarVariable>
    <!-- 6 --> <ScalarVariable name="n_steps" valueReference="5" causality="output" variability="discrete" initial="exact"
      description="Number of fmi2DoStep calls that advanced the clock (fmi2OK steps and a final partial step to t_stop)">
      <Integer start="{n_steps}"/>
    </ScalarVariable>
    <!-- 7 --> <ScalarVariable name="label" valueReference="6" causality="output" variability="discrete" initial="exact"
      description="A fixed string, for testing the recording of String outputs">
      <String start="{label}"/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="4" dependencies=""/>
      <Unknown index="5" dependencies=""/>
      <Unknown index="6" dependencies=""/>
      <Unknown index="7" dependencies=""/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="4" dependencies=""/>
    </InitialUnknowns>
  </ModelStructure>

</fmiModelDescription>
"""


def _define(source: str, name: str) -> str:
    m = re.search(rf"^#define\s+{name}\s+(.+?)\s*$", source, re.MULTILINE)
    if not m:
        raise RuntimeError(f"{STOPPER_C}: no #define {name}")
    return m.group(1)


def _c_string(value: str) -> str:
    if not (value.startswith('"') and value.endswith('"')):
        raise RuntimeError(f"{STOPPER_C}: expected a string literal, got {value}")
    return value[1:-1]


def stopper_model_description(source: str | None = None) -> str:
    """modelDescription.xml of Stopper, with the GUID and start values of Stopper.c."""
    src = STOPPER_C.read_text() if source is None else source
    return STOPPER_MODEL_DESCRIPTION.format(
        guid=_c_string(_define(src, "STOPPER_GUID")),
        label=_c_string(_define(src, "LABEL")),
        t_stop=_define(src, "T_STOP_START"),
        terminate=_define(src, "TERMINATE_START"),
        u=_define(src, "U_START"),
        u_seen=_define(src, "U_SEEN_START"),
        n_steps=_define(src, "N_STEPS_START"))


def _fmpy_headers() -> Path:
    import fmpy
    inc = Path(fmpy.__file__).parent / "c-code"
    if not (inc / "fmi2Functions.h").is_file():
        raise RuntimeError(f"fmi2Functions.h not found in {inc}")
    return inc


def _compile(source: Path, library: Path, cc: str = "gcc") -> None:
    if platform.system() != "Linux" or sys.maxsize <= 2**32:
        raise RuntimeError(f"the C test FMUs build for linux64 only (this is {platform.system()} "
                           f"{platform.machine()})")
    if shutil.which(cc) is None:
        raise RuntimeError(f"{cc} not found")
    cmd = [cc, *CFLAGS, "-I", str(_fmpy_headers()), str(source), "-o", str(library), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling {source.name} failed:\n{' '.join(cmd)}\n{proc.stderr}")


def build_stopper(out_dir: Path) -> Path:
    """Compile Stopper.c and package it as out_dir/Stopper.fmu (returned): modelDescription.xml,
    binaries/linux64/Stopper.so and sources/Stopper.c."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu = out_dir / "Stopper.fmu"
    with tempfile.TemporaryDirectory(prefix="Stopper_") as tmp:
        root = Path(tmp)
        (root / "binaries" / "linux64").mkdir(parents=True)
        (root / "sources").mkdir()
        _compile(STOPPER_C, root / "binaries" / "linux64" / "Stopper.so")
        shutil.copyfile(STOPPER_C, root / "sources" / "Stopper.c")
        (root / "modelDescription.xml").write_text(stopper_model_description(), encoding="utf-8")
        tmp_fmu = out_dir / "Stopper.fmu.part"
        with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as zf:
            for rel in ("modelDescription.xml", "binaries/linux64/Stopper.so", "sources/Stopper.c"):
                zf.write(root / rel, rel)
        tmp_fmu.replace(fmu)
    return fmu


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: build_c_fmus.py OUT_DIR", file=sys.stderr)
        return 2
    print(build_stopper(Path(args[0])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
