"""The virtual PLC: an FMU (cosim/plc/host.py) stepped at a fixed cycle, its inputs and outputs
OPC UA variables of an asyncua server, with the node ids fmus/plclink/namespace.py declares.

What holds:
* The endpoint is opc.tcp://<host>:<port>; a host other than loopback needs `security`
  (cosim/plc/security.py: Basic256Sha256 SignAndEncrypt only, trusted client certificates, a
  user and password); `check_endpoint` refuses it without, and a malformed endpoint
  (PlcInputError). On loopback the server is secured if given `security`, else security None.
* One asyncio loop serves the clients and runs the cycles: a client's Write or Read never
  interleaves with a cycle, so a Read sees the outputs (and done) of whole cycles.
* Lock-step: a Write that sets plc.request to a value other than plc.done runs one cycle after
  the whole Write is applied (so with the inputs of that Write) and before its response is
  sent: the FMU steps, the outputs are published, then done = request. Writing done's value
  again runs nothing, so a client may repeat a request safely.
* Free-running: nothing runs before the first Write of an input (state "waiting"): the FMU
  starts from the inputs a client gives it, as a PLC program the stand enables. From then
  on cycle k is due at w0 + k * cycle on the wall clock, w0 half a cycle after that first
  Write (a client writing once per cycle then writes midway between two cycles), whatever
  the clients do; each reads the inputs at its start and publishes the outputs after its step.
  The wait for a cycle is a thread's sleep (the "plc-timer" thread), not the event loop's timer:
  the loop's timeout is in whole milliseconds (epoll), which would start every cycle up to 1 ms
  late; the loop serves the clients meanwhile and starts the cycle when the thread returns.
  A late cycle is not skipped: the following ones run at once until on schedule, so the FMU's
  time stays k * cycle. An overrun is a cycle starting more than half a cycle after its due time.
* `serve` freezes the objects that exist once the server is up out of the garbage collector
  (gc.freeze): asyncua's address space is about half a million objects, and a full
  collection of them would stall the cycles and the clients' requests for about 0.15 s.
* A failing FMU step puts the PLC in state "fault: <reason>": it cycles no more (a bridge then
  times out and goes to its safe state) and the server stays up to say why.
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import gc
import logging
import math
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
from asyncua import Server, ua
from asyncua.common.callback import CallbackType

from fmus.plclink import namespace
from fmus.plclink.namespace import CONTROL, DEFAULT_ENDPOINT, MODES, NAMESPACE_URI, OPCUA_TYPES

from ..components import FMUError
from .host import FmuHost, PlcInputError
from .security import Security, new_server, secure

__all__ = ["DEFAULT_ENDPOINT", "MODES", "VirtualPlc", "check_endpoint", "serve"]


def check_endpoint(endpoint: str, secured: bool = False) -> str:
    """The endpoint if it is opc.tcp://<host>:<port>, loopback unless `secured` (namespace.check_endpoint);
    PlcInputError otherwise."""
    try:
        return namespace.check_endpoint(endpoint, secured)
    except ValueError as e:
        raise PlcInputError(f"--endpoint {e}") from None


@dataclass
class CycleStats:
    cycles: int = 0
    overruns: int = 0
    lateness: list[float] = field(default_factory=list)    # s, free-running: each cycle's
    exec_time: list[float] = field(default_factory=list)   # s, each cycle's
    worst_lateness: float = 0.0
    worst_exec_time: float = 0.0

    def summary(self) -> dict:
        out: dict = {"cycles": self.cycles, "overruns": self.overruns}
        for name, xs in (("lateness", self.lateness), ("exec_time", self.exec_time)):
            if xs:
                a = np.asarray(xs)
                out.update({f"{name}_p50_s": float(np.percentile(a, 50)), f"{name}_p99_s": float(np.percentile(a, 99)),
                            f"worst_{name}_s": float(a.max())})
        return out


class VirtualPlc:
    def __init__(self, host: FmuHost, endpoint: str, mode: str, security: Security | None = None):
        if mode not in MODES:
            raise PlcInputError(f"--mode {mode!r}: expected one of {', '.join(MODES)}")
        self.host, self.endpoint, self.mode = host, check_endpoint(endpoint, security is not None), mode
        self.security = security
        self.cycle = host.cycle
        self.stats = CycleStats()
        self.state = "running" if mode == "lockstep" else "waiting"
        self.done = 0
        self._enabled = asyncio.Event()        # free-running: the first input was written
        self._server: Server | None = None
        self._timer: concurrent.futures.ThreadPoolExecutor | None = None   # free-running: the cycles' clock
        self.report: Callable[[str], None] = lambda text: None   # told of a fault when it happens

    # -- set-up ------------------------------------------------------------------------
    async def start(self) -> None:
        server = new_server(self.security)
        await server.init()
        server.set_endpoint(self.endpoint)
        server.set_server_name("exocosim virtual PLC")
        await secure(server, self.security)
        idx = await server.register_namespace(NAMESPACE_URI)
        plc = await server.nodes.objects.add_object(ua.NodeId(ua.String("plc"), ua.Int16(idx)), ua.QualifiedName("PLC", idx))
        self._inputs = [await self._variable(plc, idx, v.name, OPCUA_TYPES[v.type], v.start,
                                             self.host.descriptions[v.name], True)
                        for v in self.host.inputs]
        self._outputs = [await self._variable(plc, idx, v.name, OPCUA_TYPES[v.type], 0,
                                              self.host.descriptions[v.name], False)
                         for v in self.host.outputs]
        initial = {"mode": self.mode, "cycle": self.cycle, "state": self.state, "fmu": self.host.model_name,
                   "time": self.host.time}
        self._control = {}
        for c in CONTROL.values():
            zero = "" if c.type == "String" else (0.0 if c.type == "Double" else 0)
            self._control[c.key] = await self._variable(plc, idx, c.identifier, c.type, initial.get(c.key, zero),
                                                        c.description, c.writable)
        self._server = server
        await self._publish(self.host.output_values())
        server.subscribe_server_callback(CallbackType.PostWrite, self._on_write)
        quiet = logging.getLogger("asyncua")
        level = quiet.level
        quiet.setLevel(logging.CRITICAL)       # a failure to listen is reported below, in one line
        try:
            await server.start()
        except OSError as e:
            raise PlcInputError(f"--endpoint {self.endpoint}: cannot listen there: {e.strerror or e}") from None
        finally:
            quiet.setLevel(level)

    async def _variable(self, parent, idx: int, name: str, vtype: str, start, description: str | None,
                        writable: bool) -> tuple[ua.NodeId, ua.VariantType]:
        variant = ua.VariantType[vtype]
        value = _typed(variant, 0 if start is None else start)
        node = await parent.add_variable(ua.NodeId(ua.String(name), ua.Int16(idx)), ua.QualifiedName(name, idx), value, varianttype=variant)
        if description:
            await node.write_attribute(ua.AttributeIds.Description, ua.DataValue(ua.Variant(ua.LocalizedText(description))))
        if writable:
            await node.set_writable()
        return node.nodeid, variant

    async def stop(self) -> None:
        if self._timer is not None:
            self._timer.shutdown(wait=False, cancel_futures=True)
            self._timer = None
        if self._server is not None:
            await self._server.stop()
            self._server = None
        self.host.close()

    # -- cycles -------------------------------------------------------------------------
    async def _on_write(self, event, _dispatcher) -> None:
        """After every client Write (before its response): lock-step requests, the free-running start."""
        written = list(zip(event.request_params.NodesToWrite, event.response_params, strict=True))
        if self.mode == "free":
            if not self._enabled.is_set() and any(w.NodeId == n for w, s in written if s.is_good()
                                                  for n, _ in self._inputs):
                self._enabled.set()
            return
        request_id = self._control["request"][0]
        for w, status in written:
            if w.NodeId == request_id and status.is_good():
                request = int(w.Value.Value.Value)
                if request != self.done and not self.state.startswith("fault"):
                    if await self._run_cycle():
                        self.done = request
                        await self._set("done", request)

    async def run_free(self) -> None:
        """The free-running cycles (until cancelled)."""
        if self._timer is None:
            self._timer = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="plc-timer")
        await self._enabled.wait()
        self.state = "running"
        await self._set("state", self.state)
        w0, k, tolerance = time.perf_counter() + self.cycle / 2, 0, self.cycle / 2
        while not self.state.startswith("fault"):
            due = w0 + k * self.cycle
            now = time.perf_counter()
            if now < due:
                await asyncio.get_running_loop().run_in_executor(self._timer, _sleep_until, due)
                now = time.perf_counter()
            late = now - due
            self.stats.lateness.append(late)
            self.stats.worst_lateness = max(self.stats.worst_lateness, late)
            if late > tolerance:
                self.stats.overruns += 1
            await self._run_cycle()
            k += 1

    async def _run_cycle(self) -> bool:
        t0 = time.perf_counter()
        server = self._server
        assert server is not None
        inputs = [_fmi(self.host.inputs[i].type, _value(server.read_attribute_value(node)))
                  for i, (node, _) in enumerate(self._inputs)]
        try:
            outputs = self.host.step(inputs)
        except FMUError as e:
            said = [line for line in e.log if line.startswith(("[error]", "[fatal]"))]
            self.state = f"fault: {e}" + (f" ({said[-1].splitlines()[0]})" if said else "")
            await self._set("state", self.state)
            self.report(self.state)
            return False
        await self._publish(outputs)
        s = self.stats
        s.cycles += 1
        s.exec_time.append(time.perf_counter() - t0)
        s.worst_exec_time = max(s.worst_exec_time, s.exec_time[-1])
        await self._set("cycle_count", s.cycles)
        await self._set("time", self.host.time)
        await self._set("exec_time", s.exec_time[-1])
        await self._set("worst_exec_time", s.worst_exec_time)
        if s.lateness:
            await self._set("overruns", s.overruns)
            await self._set("worst_lateness", s.worst_lateness)
        return True

    async def _publish(self, outputs: list) -> None:
        server = self._server
        assert server is not None
        for (node, variant), x in zip(self._outputs, outputs, strict=True):
            await server.write_attribute_value(node, ua.DataValue(_typed(variant, x)))

    async def _set(self, key: str, value) -> None:
        server = self._server
        assert server is not None
        node, variant = self._control[key]
        await server.write_attribute_value(node, ua.DataValue(_typed(variant, value)))


def _sleep_until(due: float) -> None:
    """On the timer thread: return at perf_counter() >= due (the OS's sleep)."""
    while (left := due - time.perf_counter()) > 0:
        time.sleep(left)


def _value(data: ua.DataValue):
    """The value a DataValue holds (a variable the server created always holds one)."""
    if data.Value is None:
        raise ValueError("a PLC variable without a value")
    return data.Value.Value


def _typed(variant: ua.VariantType, x) -> ua.Variant:
    if variant in (ua.VariantType.Double, ua.VariantType.Float):
        return ua.Variant(float(x), variant)
    if variant == ua.VariantType.Boolean:
        return ua.Variant(bool(x), variant)
    if variant == ua.VariantType.String:
        return ua.Variant(str(x), variant)
    return ua.Variant(int(x), variant)


def _fmi(fmi_type: str, x):
    """An input node's value as the FMU variable's type (a NaN stays a NaN: the FMU judges it)."""
    if fmi_type == "Real":
        return float(x) if x is not None else math.nan
    if fmi_type == "Boolean":
        return bool(x)
    return int(x)


def _say(text: str) -> None:
    print(text, flush=True)


def serve(fmu: Path, cycle: float, endpoint: str, mode: str, params: dict[str, str],
          security: Security | None = None, say: Callable[[str], None] = _say) -> int:
    """Run a virtual PLC until SIGINT or SIGTERM. Bad input raises PlcInputError before anything
    is served; `say` gets the line saying it serves (the sign for a starter that it is ready)
    and the cycle statistics at the end. 0 once stopped, 1 if the FMU had failed a step."""
    check_endpoint(endpoint, security is not None)
    if mode not in MODES:
        raise PlcInputError(f"--mode {mode!r}: expected one of {', '.join(MODES)}")
    if not (math.isfinite(cycle) and cycle > 0):
        raise PlcInputError(f"--cycle {cycle!r}: expected a number of seconds > 0")
    _check_free(endpoint)
    return asyncio.run(_serve(VirtualPlc(FmuHost(Path(fmu), cycle, params), endpoint, mode, security), say))


def _check_free(endpoint: str) -> None:
    """Refuse a port in use before the seconds asyncua takes to build its address space (the
    server's own bind, later, is still checked: something may take the port in between)."""
    url = urlsplit(endpoint)
    family = socket.AF_INET6 if ":" in (url.hostname or "") else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((url.hostname, url.port))
        except OSError as e:
            raise PlcInputError(f"--endpoint {endpoint}: cannot listen there: {e.strerror or e}") from None


class _MessageOnly(logging.Formatter):
    """asyncua's errors as one line each, without the traceback."""

    def format(self, record: logging.LogRecord) -> str:
        return f"cosim plc: asyncua: {record.getMessage()}"


def _quiet_asyncua() -> None:
    """asyncua warns about every session and the plain (None) security the loopback link uses:
    only its errors are shown, one line each (its certificate checks log as "asyncuagds")."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_MessageOnly())
    for name in ("asyncua", "asyncuagds"):
        log = logging.getLogger(name)
        log.addHandler(handler)
        log.setLevel(logging.ERROR)
        log.propagate = False


async def _serve(plc: VirtualPlc, say: Callable[[str], None]) -> int:
    _quiet_asyncua()
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    stopped_by: list[str] = []

    def on_signal(signum: int) -> None:
        stopped_by.append(signal.Signals(signum).name)
        stop.set()
    for s in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(s, on_signal, s)
    plc.report = lambda text: print(f"cosim plc: {text}", file=sys.stderr, flush=True)
    try:
        await plc.start()
    except BaseException:
        await plc.stop()
        raise
    gc.freeze()     # the address space and the FMU, built once: out of the collector (module docstring)
    how = "Basic256Sha256 SignAndEncrypt, user " + plc.security.user if plc.security else "security None"
    say(f"cosim plc: serving {plc.host.model_name} ({plc.host.path.name}) at {plc.endpoint}, namespace "
        f"{NAMESPACE_URI}, {plc.mode}, cycle {plc.cycle:g} s, {how}")
    cycles = asyncio.create_task(plc.run_free()) if plc.mode == "free" else None
    await stop.wait()
    if cycles is not None:
        cycles.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await cycles
    await plc.stop()
    st = plc.stats.summary()
    timing = ", ".join(f"{k} {v * 1e3:.3g} ms" for k, v in st.items() if k.endswith("_s"))
    say(f"cosim plc: stopped by {stopped_by[0] if stopped_by else 'request'} after {st['cycles']} cycles, "
        f"{st['overruns']} overruns" + (f"; {timing}" if timing else ""))
    return 1 if plc.state.startswith("fault") else 0
