"""A small parameter study from Python through the sweep API (cosim.sweep, docs/sweep.md):
the unsupported stand carrying payloads of 0, 0.5 and 1 kg at its hand, each variant a run of
the `unsupported` scenario on a local Dask cluster of two worker processes. The sweep file is
written by the script into the study's folder, so the study can be rerun (it resumes) and each
variant run alone with `cosim run OUT/variants/<id>.toml`.

    python examples/parameter_study.py [OUT]     (default results/example_study)
"""
import sys
from pathlib import Path

from cosim.cli import exit_process
from cosim.sweep import run_sweep


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "results/example_study")
    out.mkdir(parents=True, exist_ok=True)
    sweep = out.parent / f"{out.name}.sweep.toml"
    sweep.write_text("""\
[sweep]
name = "payload"
scenario = "unsupported"                  # a shipped scenario, by name
[grid]
"Arm.m_payload" = [0.0, 0.5, 1.0]         # kg at the hand
stop = [12.0]                             # s: two task cycles (the scenario runs 30 s)
[[plot]]
metric = "M1_std_Nm"
x = "Arm.m_payload"
""")
    table = run_sweep(sweep, out, workers=2, progress=False)
    rows = sorted(table.to_pylist(), key=lambda r: r["Arm.m_payload"])
    for r in rows:
        print(f"payload {r['Arm.m_payload']:.1f} kg: {r['status']}, M1 std = {r['M1_std_Nm']:.6f} N·m")
    growth = rows[-1]["M1_std_Nm"] - rows[0]["M1_std_Nm"]
    print(f"M1 std growth = {growth:.6f} N·m from 0 to 1 kg; table {out / 'sweep.csv'}")


# Dask starts its worker processes by importing this script again (multiprocessing's spawn):
# the study runs only in the process that was started, never on import.
if __name__ == "__main__":
    main()
    exit_process(0)   # no interpreter finalisation after Python FMUs (README, known issue)
