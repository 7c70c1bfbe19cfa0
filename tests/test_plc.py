"""The virtual PLC (`cosim plc`) and the PlcBridge FMU: lock-step commands equal to ControllerC
in-process, the safe state on a lost link and the recovery, bad input, the mapping file.

Every PLC a test starts is a `cosim plc` child process on 127.0.0.1 and a free port
(cosim.plc.process.PlcProcess), stopped by the test's `with` block whatever happens."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import ROOT, write_toml

from cosim.plc.process import PlcProcess, free_port
from fmus.plclink.client import RETRY_MAX
from fmus.plclink.namespace import NAMESPACE_URI, check_endpoint, default_mapping, load_mapping

SAFE_RATE = 2000.0   # N/s, PlcBridge.safe_rate's default (the cobot's rate limit)
H = 0.01             # s, the PLC's cycle and the bridge's step


def plc_scenario(tmp_path, name: str, endpoint: str, stop: float, base: str = "mpc_plc.toml"):
    return write_toml(tmp_path / f"{name}.toml", f'[scenario]\nbase = "{ROOT}/cosim/scenarios/{base}"\n'
                                                 f'name = "{name}"\nstop = {stop}\nmetrics_from = 0.0\n[parameters]\n'
                                                 f'"Controller.endpoint" = "{endpoint}"\n')


@pytest.mark.slow   # a PLC start-up and two 8 s runs
def test_lockstep_commands_equal_controller_c_in_process(project_fmus, tmp_path):
    """`mpc_plc` (ControllerC in a lock-step PLC, over OPC UA) and `mpc` with ControllerC in the
    Controller slot at the PLC's 10 ms, over 8 s (the MPC commands from 6.5 s on): the same
    force commands within 1e-9 N (measured: equal), the same statuses, link_ok 1 throughout."""
    from cosim.runner import run_scenario
    stop = 8.0
    ref = write_toml(tmp_path / "ref.toml", f'[scenario]\nbase = "{ROOT}/cosim/scenarios/mpc.toml"\nname = "ref"\n'
                                            f'stop = {stop}\nmetrics_from = 0.0\n[components]\n'
                                            f'Controller = {{ fmu = "{project_fmus}/ControllerC.fmu", step = {H} }}\n')
    s_ref, r_ref = run_scenario(ref, None)
    with PlcProcess(project_fmus / "ControllerC.fmu", mode="lockstep") as plc:
        s, r = run_scenario(plc_scenario(tmp_path, "ls", plc.endpoint, stop), None)
    assert s["complete"] and s_ref["complete"] and not s["warnings"], s["warnings"]
    assert np.max(np.abs(r["Controller.F_cmd"] - r_ref["Controller.F_cmd"])) <= 1e-9
    assert np.array_equal(r["Controller.status"], r_ref["Controller.status"])
    assert 0 in r["Controller.status"]
    assert np.all(r["Controller.link_ok"] == 1)


@pytest.mark.slow   # two PLC start-ups (a few s each) and an 8 s run
def test_a_killed_plc_ramps_the_command_to_zero_and_the_link_recovers(project_fmus, tmp_path):
    """`mpc_plc`, the PLC killed (SIGKILL) at 2 s, where the warm-up commands about 130 N, and
    started again at 3 s (the lock-step master waits for it to serve and for the link's back-off,
    up to RETRY_MAX): from the step after the
    kill F_cmd falls by safe_rate * 10 ms per step to 0 and stays at 0 (never below), status 2,
    link_ok 0, the Cobot's force follows it down; the run completes, its warnings say the link
    was lost and came back, and link_ok is 1 again from the recovery to the end, where F_cmd
    rises no faster than safe_rate."""
    from cosim.runner import run_scenario
    with PlcProcess(project_fmus / "ControllerC.fmu", mode="lockstep") as plc:
        ticks = [0]

        def progress(n):
            if n is None:
                return
            ticks[0] += n
            if ticks[0] == 2000:
                plc.kill()
            elif ticks[0] == 3000:
                plc.start()
                # the master waits out the link's back-off too: unthrottled while the link is down, it
                # could otherwise finish the run before the link's next attempt
                time.sleep(2 * RETRY_MAX)

        s, r = run_scenario(plc_scenario(tmp_path, "kill", plc.endpoint, 8.0), None, progress=progress)
    assert s["complete"]
    t, F, ok, status = r["time"], r["Controller.F_cmd"], r["Controller.link_ok"], r["Controller.status"]
    assert np.all(F >= 0.0)
    k = int(np.searchsorted(t, 2.0 - 1e-9))                  # row at 2.0 s: the last command before the kill
    F0 = F[k]
    assert F0 > 100.0 and ok[k] == 1
    down = (t > 2.0 + 1e-9) & (ok == 0)
    first_down = int(np.argmax(down))
    assert t[first_down] == pytest.approx(2.01)               # the first step after the kill
    n_ramp = int(np.ceil(F0 / (SAFE_RATE * H)))
    for j in range(1, n_ramp + 3):                           # on the 10 ms grid of the bridge's steps
        row = k + 10 * j
        assert F[row] == pytest.approx(max(0.0, F0 - SAFE_RATE * H * j), abs=1e-9), j
        assert ok[row] == 0 and status[row] == 2
    assert t[k + 10 * n_ramp] - 2.0 <= 0.1 + 1e-9            # at 0 within 100 ms
    back = (t > 3.0) & (ok == 1)
    assert back.any(), f"the link never came back: {s['warnings']}"
    t_back = t[int(np.argmax(back))]
    assert np.all(ok[t >= t_back] == 1)
    after = F[t >= t_back][::10]
    assert np.all(np.diff(after[:50]) <= SAFE_RATE * H * (1 + 1e-9))
    text = " ".join(s["warnings"])
    assert "lost" in text and "back" in text and "t = 2.000 s" in text


def test_the_bridge_without_a_plc_starts_safe_and_connects_once_it_serves(project_fmus):
    """PlcBridge in free-running mode stepped directly (no master), its PLC not started yet: at
    initialisation and every step F_cmd 0, status 2, link_ok 0, a warning logged; once the PLC
    serves, link_ok becomes 1 within the back-off (at most 1 s of wall time after it serves)
    and the PLC's outputs come through. In free-running mode the PLC starts cycling at the
    bridge's first write. SIGINT stops the PLC cleanly (exit 0, its statistics line)."""
    from harness import FmuHarness
    plc = PlcProcess(project_fmus / "ControllerC.fmu", mode="free", port=free_port())
    dut = None
    try:
        dut = FmuHarness(project_fmus / "PlcBridge.fmu", ["M1_meas", "M1_ref", "phase"],
                         ["F_cmd", "status", "link_ok"],
                         {"endpoint": plc.endpoint, "mode": "free", "connect_timeout": 0.5, "timeout": 0.5})
        if True:
            assert dut.out() == {"F_cmd": 0.0, "status": 2, "link_ok": 0}
            y = dut.step(H, M1_meas=-4.0, M1_ref=-4.859, phase=0.0)
            assert y == {"F_cmd": 0.0, "status": 2, "link_ok": 0}
            assert any("cannot connect" in line for line in dut.c.log)
            plc.start()
            t0 = time.monotonic()
            while y["link_ok"] == 0 and time.monotonic() - t0 < 5.0:
                time.sleep(H)
                y = dut.step(H, M1_meas=-4.0, M1_ref=-4.859, phase=0.0)
            assert y["link_ok"] == 1, "no link 5 s after the PLC served"
            assert time.monotonic() - t0 <= 1.5
            for _ in range(30):                  # the warm-up feedback pushes: M1_meas above M1_ref
                time.sleep(H)
                y = dut.step(H, M1_meas=-4.0, M1_ref=-4.859, phase=0.0)
            assert y["link_ok"] == 1 and y["status"] == 1 and y["F_cmd"] > 0.0
        plc.proc.send_signal(signal.SIGINT)             # Ctrl-C: a clean stop, with the statistics
        assert plc.proc.wait(30) == 0 and "stopped by SIGINT after" in plc.output()
    finally:
        if dut is not None:
            dut.close()
        plc.stop()


def test_a_free_running_bridge_never_waits_and_a_frozen_plc_is_a_lost_link(project_fmus):
    """PlcBridge free-running at 1 ms steps (as in `mpc_plc_free`) against a free-running PLC:
    the PLC's commands come through; the PLC frozen (SIGSTOP, a PLC that stops answering, its
    socket open) for 1.5 s: no step waits for it (each returns in well under the 0.5 s timeout:
    a step hands the exchange to the link's thread and takes what has come back), the link is
    declared lost once an exchange is 0.5 s old (the warning says "no answer within 0.5 s"),
    F_cmd then falls by safe_rate * 1 ms per step to 0; the PLC resumed (SIGCONT): link_ok is 1
    again and the PLC's commands come through."""
    from harness import FmuHarness
    h, timeout = 0.001, 0.5
    with PlcProcess(project_fmus / "ControllerC.fmu", mode="free") as plc:
        dut = FmuHarness(project_fmus / "PlcBridge.fmu", ["M1_meas", "M1_ref", "phase"],
                         ["F_cmd", "status", "link_ok"], {"endpoint": plc.endpoint, "mode": "free", "timeout": timeout})
        frozen = False
        try:
            def run(seconds: float) -> tuple[list[dict], float]:
                ys, longest, t_end = [], 0.0, time.monotonic() + seconds
                while time.monotonic() < t_end:
                    time.sleep(h)
                    t0 = time.monotonic()
                    ys.append(dut.step(h, M1_meas=-4.0, M1_ref=-4.859, phase=0.0))
                    longest = max(longest, time.monotonic() - t0)
                return ys, longest
            ys, _ = run(0.5)
            assert ys[-1]["link_ok"] == 1 and ys[-1]["F_cmd"] > 0.0   # the warm-up feedback pushes
            plc.proc.send_signal(signal.SIGSTOP)
            frozen = True
            ys, longest = run(1.5)
            assert longest < timeout / 2, longest
            ok = np.array([y["link_ok"] for y in ys])
            assert ok[-1] == 0
            lost = int(np.argmax(ok == 0))
            F = np.array([y["F_cmd"] for y in ys])
            assert np.all(np.diff(F[lost:]) >= -SAFE_RATE * h * (1 + 1e-9)) and F[-1] == 0.0
            assert np.all(np.array([y["status"] for y in ys[lost:]]) == 2)
            assert any(f"no answer within {timeout:g} s" in line for line in dut.c.log)
            plc.proc.send_signal(signal.SIGCONT)
            frozen = False
            ys, _ = run(3.0)
            assert ys[-1]["link_ok"] == 1 and ys[-1]["F_cmd"] > 0.0
            assert any("back after" in line for line in dut.c.log)
        finally:
            if frozen:
                plc.proc.send_signal(signal.SIGCONT)
            dut.close()


def test_the_bridge_writes_phase_valid_to_the_plc(project_fmus):
    """The bridge's phase_valid input (Lidar.phase_valid in `exo`) reaches the PLC's node of the
    same name at each lock-step step, 0 and back to 1 (ControllerC's own input there)."""
    import asyncio

    from asyncua import Client, ua
    from harness import FmuHarness

    async def read(endpoint: str) -> int:
        async with Client(endpoint) as c:
            ns = (await c.get_namespace_array()).index(NAMESPACE_URI)
            return await c.get_node(ua.NodeId("phase_valid", ns)).read_value()

    with PlcProcess(project_fmus / "ControllerC.fmu") as plc:
        dut = FmuHarness(project_fmus / "PlcBridge.fmu", ["M1_meas", "M1_ref", "phase", "phase_valid"],
                         ["F_cmd", "status", "link_ok"], {"endpoint": plc.endpoint, "mode": "lockstep"})
        try:
            seen = []
            for valid in (0, 1):
                y = dut.step(H, M1_meas=-4.0, M1_ref=-4.859, phase=0.25, phase_valid=valid)
                assert y["link_ok"] == 1
                seen.append(asyncio.run(read(plc.endpoint)))
        finally:
            dut.close()
    assert seen == [0, 1]


@pytest.mark.parametrize("args, says", [
    (["--endpoint", "opc.tcp://192.168.0.10:4840"], "needs security"),
    (["--endpoint", "opc.tcp://0.0.0.0:4840"], "needs security"),
    (["--endpoint", "http://127.0.0.1:4840"], "expected opc.tcp://<host>:<port>"),
    (["--param", "no_such=1"], "--param no_such: no such variable"),
    (["--param", "F_cap=lots"], "--param F_cap: expected a finite number"),
    (["--param", "F_cap=1000"], "refused at initialisation"),
    (["--param", "F_cmd=1"], "--param F_cmd: causality output"),
    (["--cycle", "0"], "--cycle"),
    (["--mode", "sometimes"], "--mode"),
    (["--param", "novalue"], "expected NAME=VALUE"),
    ([str(ROOT / "no" / "such.fmu")], "FMU file not found"),
])
def test_bad_input_is_refused_with_one_line_and_exit_status_2(project_fmus, args, says):
    fmu = [] if args and args[0].endswith(".fmu") else [str(project_fmus / "ControllerC.fmu")]
    p = subprocess.run([sys.executable, "-m", "cosim", "plc", *fmu, *args], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and "Traceback" not in p.stderr, p.stderr


def test_the_namespace_the_lockstep_request_and_a_port_in_use(project_fmus):
    """A lock-step PLC with ControllerC: the namespace holds a node per input and output and the
    plc.* nodes; a request runs one cycle (done = request, cycle_count + 1), writing done's value
    again runs none; the inputs of the request's Write are the ones stepped with. A second PLC
    on the same port is refused (exit 2, one line)."""
    import asyncio

    from asyncua import Client, ua

    async def probe(endpoint: str) -> dict:
        async with Client(endpoint) as c:
            ns = (await c.get_namespace_array()).index(NAMESPACE_URI)

            def node(name):
                return c.get_node(ua.NodeId(name, ns))

            async def write(**values):
                await c.write_values([node(k) for k in values],
                                     [ua.Variant(v, ua.VariantType.Int64 if k == "plc.request" else ua.VariantType.Double)
                                      for k, v in values.items()])

            names = ["M1_meas", "M1_ref", "phase", "F_cmd", "status", "solve_time", "settled", "plc.request",
                     "plc.done", "plc.cycle", "plc.mode", "plc.state", "plc.cycle_count", "plc.time"]
            first = dict(zip(names, await c.read_values([node(n) for n in names]), strict=True))
            counts = []
            for request in (1, 1, 2):
                await write(**{"M1_meas": -4.0, "M1_ref": -4.859, "plc.request": request})
                counts.append(await c.read_values([node("plc.done"), node("plc.cycle_count"), node("F_cmd")]))
            return {"first": first, "counts": counts}

    with PlcProcess(project_fmus / "ControllerC.fmu") as plc:
        seen = asyncio.run(probe(plc.endpoint))
        p = subprocess.run([sys.executable, "-m", "cosim", "plc", str(project_fmus / "ControllerC.fmu"),
                            "--endpoint", plc.endpoint], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert plc.proc.returncode == 0 and "stopped by SIGTERM after 2 cycles" in plc.output(), plc.errors()
    first = seen["first"]
    assert first["plc.mode"] == "lockstep" and first["plc.cycle"] == H and first["plc.state"] == "running"
    assert first["plc.done"] == 0 and first["plc.cycle_count"] == 0 and first["M1_ref"] == -3.0
    (d1, n1, F1), (d2, n2, _), (d3, n3, F3) = seen["counts"]
    assert (d1, n1) == (1, 1) and (d2, n2) == (1, 1) and (d3, n3) == (2, 2)
    assert 0.0 < F1 < F3               # the warm-up integral of M1_meas - M1_ref = 0.859 N*m, twice
    assert p.returncode == 2 and "cannot listen" in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_mapping_files(tmp_path):
    """The mapping file names node ids per port; a port, a table or a node id it does not know
    is refused naming the file and key; the default is the virtual PLC's namespace."""
    ports = (("M1_meas", "M1_ref", "phase"), ("F_cmd", "status"))
    m = default_mapping(*ports)
    assert m.inputs["M1_meas"] == f"nsu={NAMESPACE_URI};s=M1_meas"
    assert m.control["request"] == f"nsu={NAMESPACE_URI};s=plc.request"
    good = write_toml(tmp_path / "good.toml", '[inputs]\nM1_meas = "ns=4;s=MAIN.fM1"\nphase = ""\n'
                                              '[outputs]\nF_cmd = "nsu=urn:x;s=MAIN.fF"\n')
    m = load_mapping(good, *ports)
    assert m.inputs == {"M1_meas": "ns=4;s=MAIN.fM1"} and m.outputs == {"F_cmd": "nsu=urn:x;s=MAIN.fF"}
    assert m.control == {}
    for body, says in (('[inputs]\nM1 = "s=x"\n', "inputs.M1: not one of"),
                       ('[outputs]\nF_cmd = "MAIN.fF"\n', "outputs.F_cmd: 'MAIN.fF' is not a node id"),
                       ('[nodes]\nF_cmd = "s=x"\n', "nodes: unknown table"),
                       ('[outputs]\nF_cmd = 3\n', "expected a node id string"),
                       ('[outputs\n', "not TOML")):
        with pytest.raises(ValueError, match="bad.toml: .*" + says.replace("(", r"\(")):
            load_mapping(write_toml(tmp_path / "bad.toml", body), *ports)


def test_endpoints_other_than_loopback_are_refused():
    for ok in ("opc.tcp://127.0.0.1:4840", "opc.tcp://localhost:4840", "opc.tcp://[::1]:4840"):
        assert check_endpoint(ok) == ok
    for bad in ("opc.tcp://10.1.2.3:4840", "opc.tcp://plc.local:4840", "opc.tcp://127.0.0.1", "tcp://127.0.0.1:1"):
        with pytest.raises(ValueError):
            check_endpoint(bad)
