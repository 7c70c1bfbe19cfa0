"""Command line (also `python -m cosim`):

    cosim run SCENARIO --out DIR [--fmu-dir DIR] [--record A.x,B.y]
    cosim export-ssp SCENARIO --out FILE.ssp [--force]
    cosim identify RESULTS.csv --input COL --output COL --method delay-dmdc --out MODEL.npz
    cosim validate MODEL.npz RESULTS.csv [--json OUT.json] [--plot OUT.png]
    cosim plc [FMU] [--cycle 0.01] [--endpoint opc.tcp://127.0.0.1:4840] [--mode lockstep|free]
              [--param NAME=VALUE ...] [--cert F --key F --trust DIR --user NAME --password-file F]
    cosim plc-cert --out DIR [--host NAME ...] [--days 365]
    cosim sweep SWEEP.toml --out DIR [--scheduler ADDRESS] [--workers N] [--quiet]


Exit status: 0 complete, 1 the run stopped early (FMU error; the results so far
are written) or the results had to be written to a fallback folder (the message
names it), 2 bad input (scenario file, FMU misfit, output location, a parameter
an FMU refused), with a one-line message and no traceback; 130, 143, 129 the
run was stopped by SIGINT, SIGTERM, SIGHUP (the results so far are written).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import NoReturn

from .config import ScenarioError


def _progress_bar(total_steps: int, quiet: bool):
    """A progress callback for Master.run; the bar appears with the first steps, so that a run
    refused before it steps prints its one error line and nothing else."""
    if quiet:
        return None
    from tqdm import tqdm
    bar = None

    def update(n):
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total_steps, unit="step", unit_scale=True, file=sys.stderr, mininterval=0.5,
                       dynamic_ncols=True)
        if n is None:
            bar.close()
        else:
            bar.update(n)
    return update


def cmd_run(args) -> int:
    from .config import load_scenario
    from .observers import SpooledResult
    from .results_dir import FallbackWritten
    from .runner import run_scenario
    from .signals import StopFlag, exit_status
    stop = StopFlag()
    stop.install()          # Ctrl-C, SIGTERM, SIGHUP: stop at the next step, keep the results
    realtime = args.rtf if args.rtf is not None else (1.0 if args.realtime else None)
    scenario = load_scenario(args.scenario, fmu_dir=args.fmu_dir, record=args.record, realtime=realtime)
    progress = _progress_bar(scenario.n_steps, args.quiet)
    where = args.out
    try:
        summary, result = run_scenario(scenario, args.out, force=args.force, progress=progress,
                                       plots=not args.no_plots, stop=stop)
        if isinstance(result, SpooledResult):
            result.close()       # written: the spooled table goes now, not when collected
    except FallbackWritten as e:
        print(f"cosim: error: {e}", file=sys.stderr)
        return 1
    for w in summary["warnings"]:
        print(f"cosim: warning: {w}", file=sys.stderr)
    if not summary["complete"]:
        err = summary["error"] or {}
        kept = (f"results up to t = {summary['time_reached']:.6g} s kept in {where}"
                if summary.get("rows", 0) else f"nothing was computed; the summary is in {where}")
        print(f"cosim: run INCOMPLETE: {err.get('message', 'stopped early')}; {kept}", file=sys.stderr)
        for line in err.get("fmu_log", [])[-15:]:     # the first line of each (summary.json has all)
            print(f"  {err.get('component', '?')} log: {line.splitlines()[0] if line else ''}", file=sys.stderr)
        return exit_status(stop.signum) if stop else 1
    m = summary["metrics"]
    print(f"{summary['scenario']}: complete, {summary['time_reached']:.6g} s simulated, "
          f"real-time factor {summary['real_time_factor']:.1f}; results in {args.out}")
    if summary.get("terminated"):
        end = summary["terminated"]
        print(f"  ended by {end['component']} at t = {end['time']:.6g} s (the FMU asked to end the simulation)")
    for key in ("M1_std_Nm", "M1_mean_Nm", "F_sup_max_N", "hand_tracking_rms_m"):
        if key in m:
            print(f"  {key} = {m[key]:.4g}")
    return 0


# -- export-ssp (cosim/ssp.py) ---------------------------------------------------------
def cmd_export_ssp(args) -> int:
    from .config import load_scenario
    from .ssp import export_ssp
    out = args.out
    if out.is_dir():
        raise ScenarioError(out, "", "is a directory; --out names the .ssp file to write")
    if out.exists() and not args.force:
        raise ScenarioError(out, "", "file exists; pass --force to replace it")
    scenario = load_scenario(args.scenario)
    path = export_ssp(scenario, out)
    print(f"{scenario.name}: {len(scenario.components)} components, {len(scenario.connections)} connections, "
          f"{len(scenario.parameters)} parameters written to {path}")
    return 0
# -- end export-ssp ------------------------------------------------------------------------


# -- sweep (cosim/sweep/) ------------------------------------------------------------------
def cmd_sweep(args) -> int:
    """0: every variant done; 1: some failed, timed out or were lost (their rows say why);
    2: bad input; 130/143/129: stopped by a signal (the finished variants are kept)."""
    from .signals import StopFlag, exit_status
    from .sweep import run_sweep
    stop = StopFlag()
    stop.install()
    table = run_sweep(args.sweep, args.out, scheduler=args.scheduler, workers=args.workers,
                      progress=not args.quiet, stop=stop)
    status = table.column("status").to_pylist()
    counts = {s: status.count(s) for s in dict.fromkeys(status)}
    print(f"cosim sweep: {len(status)} variants: " + ", ".join(f"{n} {s}" for s, n in counts.items())
          + f"; table {args.out / 'sweep.csv'}")
    if stop:
        print(f"cosim sweep: stopped ({stop.name}); rerun the same command to resume", file=sys.stderr)
        return exit_status(stop.signum)
    return 0 if counts.get("done", 0) == len(status) else 1
# -- end sweep ----------------------------------------------------------------------------


# -- plc (cosim/plc/) ----------------------------------------------------------------------
def cmd_plc(args) -> int:
    """The virtual PLC until SIGINT/SIGTERM: 0 once stopped, 1 if its FMU failed a step, 2 bad input."""
    from .plc.host import PlcInputError
    from .plc.security import Security
    from .plc.server import serve
    try:
        security = Security.from_options(cert=args.cert, key=args.key, trust=args.trust, user=args.user,
                                         password_file=args.password_file)
        return serve(args.fmu, args.cycle, args.endpoint, args.mode, dict(args.param), security)
    except PlcInputError as e:
        print(f"cosim plc: error: {e}", file=sys.stderr)
        return 2


def cmd_plc_cert(args) -> int:
    """Self-signed certificates for the virtual PLC and the bridge, and a password (cosim/plc/security.py)."""
    from .plc.security import BRIDGE_USER, make_certificates
    if args.out.exists() and any(args.out.iterdir()) and not args.force:
        print(f"cosim plc-cert: error: {args.out}: not empty; pass --force to write into it", file=sys.stderr)
        return 2
    f = make_certificates(args.out, args.host, args.days)
    print(f"cosim plc-cert: wrote {args.out}\n"
          f"  the PLC:    cosim plc --cert {f['server_cert']} --key {f['server_key']} --trust {f['trusted']} "
          f"--user {BRIDGE_USER} --password-file {f['password_file']}\n"
          f"  the bridge: certificate_file = {f['client_cert']}, private_key_file = {f['client_key']}, "
          f"server_certificate_file = {f['server_cert']}, user = {BRIDGE_USER}, password_file = {f['password_file']}")
    return 0


def _assignment(text: str) -> tuple[str, str]:
    name, eq, value = text.partition("=")
    if not eq or not name.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return name.strip(), value.strip()


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line, like every other bad input (exit 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"cosim: error: {self.prog}: {message} (see {self.prog} --help)\n")


def _names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",")]


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="cosim", description="exocosim co-simulation master (FMI 2.0, fmpy)")
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scenario and write results.csv, summary.json and plots")
    run.add_argument("scenario", help="scenario TOML file, or the name of one in cosim/scenarios (e.g. free)")
    run.add_argument("--out", required=True, type=Path, help="results directory")
    run.add_argument("--force", action="store_true", help="replace an existing results directory")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    run.add_argument("--fmu-dir", type=Path, help="take every component's FMU from this folder, by its file name")
    run.add_argument("--record", type=_names, help="record only these comma-separated Component.variable names")
    run.add_argument("--realtime", action="store_true",
                     help="pace each base step by the wall clock (real-time factor 1, or --rtf)")
    run.add_argument("--rtf", type=_positive_float, help="real-time factor of the pacing (implies --realtime)")
    run.set_defaults(func=cmd_run)
    ssp = sub.add_parser("export-ssp", help="write a scenario's system as an SSP 1.0 archive (libcosim loads it)")
    ssp.add_argument("scenario", help="scenario TOML file, or the name of one in cosim/scenarios (e.g. free)")
    ssp.add_argument("--out", required=True, type=Path, help="the .ssp file to write")
    ssp.add_argument("--force", action="store_true", help="replace an existing file")
    ssp.set_defaults(func=cmd_export_ssp)
    from fmus.build_config import FMU_DIR
    from fmus.plclink.namespace import DEFAULT_ENDPOINT, MODES
    plc = sub.add_parser("plc", help="a virtual PLC: host an FMU at a fixed cycle, its ports as OPC UA variables "
                                     "(docs/plc.md)")
    plc.add_argument("fmu", nargs="?", type=Path, default=FMU_DIR / "ControllerC.fmu",
                     help="FMI 2.0 co-simulation FMU (default: build/fmus/ControllerC.fmu)")
    plc.add_argument("--cycle", type=_positive_float, default=0.01, help="cycle time in s (default 0.01)")
    plc.add_argument("--endpoint", default=DEFAULT_ENDPOINT,
                     help=f"opc.tcp://HOST:PORT on a loopback address (default {DEFAULT_ENDPOINT})")
    plc.add_argument("--mode", choices=MODES, default="lockstep",
                     help="lockstep: one cycle per client request; free: wall-clock cycles (default lockstep)")
    plc.add_argument("--param", type=_assignment, action="append", default=[], metavar="NAME=VALUE",
                     help="set a parameter (or an input's start value) of the FMU; repeatable")
    secured = plc.add_argument_group("security (all five together; required off loopback)",
                                     "Basic256Sha256 SignAndEncrypt only; `cosim plc-cert` makes the files")
    secured.add_argument("--cert", type=Path, help="the server's certificate (DER or PEM)")
    secured.add_argument("--key", type=Path, help="the server's private key (PEM)")
    secured.add_argument("--trust", type=Path, help="folder of the client certificates to trust")
    secured.add_argument("--user", help="the user name a client must log in with")
    secured.add_argument("--password-file", type=Path, help="file holding that user's password")
    plc.set_defaults(func=cmd_plc)
    cert = sub.add_parser("plc-cert", help="self-signed certificates and a password for cosim plc and PlcBridge")
    cert.add_argument("--out", required=True, type=Path, help="folder to write server/, client/, trusted/ and "
                                                                "password.txt into")
    cert.add_argument("--host", action="append", default=["localhost"],
                      help="host name the server is reached by (repeatable; localhost and this machine's "
                           "name are always in)")
    cert.add_argument("--days", type=int, default=365, help="validity in days (default 365)")
    cert.add_argument("--force", action="store_true", help="write into a folder that is not empty")
    cert.set_defaults(func=cmd_plc_cert)
    sweep = sub.add_parser("sweep", help="a parameter study: every variant of a sweep file as a Dask task "
                                          "(docs/sweep.md)")
    sweep.add_argument("sweep", type=Path, help="sweep TOML file")
    sweep.add_argument("--out", required=True, type=Path, help="the study's directory (rerun into it to resume)")
    sweep.add_argument("--scheduler", help="address of a running Dask scheduler (default: a local cluster)")
    sweep.add_argument("--workers", type=_positive_int, help="worker processes of the local cluster "
                                                              "(default: the CPU count)")
    sweep.add_argument("--quiet", action="store_true", help="no progress line")
    sweep.set_defaults(func=cmd_sweep)
    from .identify import add_parsers
    add_parsers(sub)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as e:
        print(f"cosim: error: {e}", file=sys.stderr)
        return 2


def entry() -> None:
    """Console-script entry."""
    exit_process(main())


def exit_process(code: int) -> NoReturn:
    """End the process without interpreter finalisation, once all results are
    written: pythonfmu's embedded-interpreter bookkeeping can corrupt the heap at
    shutdown (PythonFMU issue #228). Scripts that load Python FMUs end with this."""
    from .components import remove_extracted
    remove_extracted()
    from .ssp import remove_extracted as remove_extracted_ssp  # systems read from .ssp archives
    remove_extracted_ssp()
    from .spool import remove_all as remove_spools  # the recorders' tables on disk
    remove_spools()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
