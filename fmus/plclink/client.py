"""The bridge's side of the OPC UA link to a (virtual) PLC.

What holds (PlcLink):

* The link runs its own asyncio loop in a daemon thread ("plc-link"): the caller (an FMU's
  doStep, on whatever thread the master calls it from) never runs asyncio itself; each call
  hands one coroutine to that loop and waits for it, at most `timeout` s of wall time.
* connect(): one attempt, at most `connect_timeout`; True once linked. Connecting resolves the
  mapping's node ids (a "nsu=" id through the server's NamespaceArray) and reads every mapped
  node once: a node the server does not know fails the attempt, naming the node, and the type
  of each input node's value is the type its writes use (a PLC's LREAL is a Double, an INT an
  Int16: the bridge converts, the server never sees a type mismatch).
* exchange(inputs) -> outputs | None: one cycle. One Write of every mapped input, in the
  mapping's order, and one Read of the outputs, sent together (the server answers them in
  order). Lock-step: the Write ends with request = (the last done) + 1; the virtual PLC
  applies a Write's values in order and runs the cycle after the whole Write
  (cosim/plc/server.py); the Read includes done, and is repeated until done equals the
  request, so the outputs returned are that cycle's. Free-running: the outputs are what the
  PLC's last finished cycle published. Returns the outputs in mapping order;
  None if the link is down or this cycle failed (an error, a bad status code, no answer
  within `timeout`).
* refresh(inputs) -> outputs | None: free-running, without waiting (a PLC's I/O refreshed
  faster than its cycle, a step never blocked by the link): the outputs of the last exchange
  that has come back (at first those read at connection), and a new exchange with these
  inputs sent unless one is still under way (then these inputs are dropped: the next call
  sends fresher ones). An exchange under way for longer than `timeout`, or one that failed,
  = the link lost (None). round_trip is then the last finished exchange's.
* peek() -> outputs | None: one Read of the outputs, no Write, no cycle (the outputs at
  initialisation).
* A failure marks the link down and starts reconnecting in the background, on the link's
  thread, with a new session: the first attempt at once, the next RETRY_FIRST s later, the
  wait doubling up to RETRY_MAX s (wall time), each attempt bounded by `connect_timeout`.
  While the link is down, exchange() returns None at once: a step never waits for a
  reconnection.
* messages() returns, and forgets, what happened on the link, as (up, text): (False, why it
  was lost) once per loss, (True, ...) when it is back; for the caller to log from its own thread.
* close() disconnects and stops the thread; it may be called more than once.
* With `credentials` the link is Basic256Sha256 with SignAndEncrypt: the bridge's certificate
  and key, the server's certificate (pinned: no other server is accepted), a user name and a
  password; without, security mode None (loopback only: namespace.check_endpoint).
* One lock-step client per PLC: the request counter is the client's (done + 1 of what it last
  read); a second client cycling the same PLC would consume its requests.
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import threading
import time
from collections.abc import Coroutine, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from asyncua import Client, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

from .namespace import CLIENT_URI, LOCKSTEP_CONTROL, Mapping, check_node_id

RETRY_FIRST = 0.1   # s: the wait before the second reconnection attempt
RETRY_MAX = 1.0     # s: the longest wait between attempts

# asyncua logs every lost connection; a host without logging set up would print each one
# (Python's last-resort handler): the link reports through messages() instead.
for _name in ("asyncua", "asyncuagds"):
    logging.getLogger(_name).addHandler(logging.NullHandler())


@dataclass(frozen=True)
class Credentials:
    certificate: Path          # the bridge's certificate (DER or PEM), application URI CLIENT_URI
    private_key: Path          # its private key (PEM)
    server_certificate: Path   # the server's certificate: the only server the link accepts
    user: str
    password: str


class LinkError(Exception):
    """The server answered, but not as the link needs (an unknown node, a bad status)."""


def _status_error(what: str, status: ua.StatusCode) -> LinkError:
    return LinkError(f"{what}: {status.name}")


class PlcLink:
    def __init__(self, endpoint: str, mapping: Mapping, lockstep: bool, timeout: float, connect_timeout: float,
                 credentials: Credentials | None = None):
        missing = [k for k in LOCKSTEP_CONTROL if lockstep and k not in mapping.control]
        if missing:
            raise ValueError(f"lock-step needs the control node {missing[0]!r} in the mapping ({mapping.source})")
        self.endpoint, self.mapping, self.lockstep = endpoint, mapping, lockstep
        self.timeout, self.connect_timeout = timeout, connect_timeout
        self.credentials = credentials
        self.up = False
        self.cycle: float | None = None      # the PLC's cycle node, if mapped, read at connection
        self.round_trip = 0.0                # s: wall time of the last exchange
        self.attempts = 0                    # failed reconnection attempts so far
        self.last_failure = ""               # why the last one failed
        self._client: Client | None = None
        self._variants: list[ua.VariantType] = []
        self._write_ids: list[ua.NodeId] = []
        self._read: ua.ReadParameters | None = None
        self._request = 0
        self._latest: list | None = None     # refresh(): the outputs of the last exchange back
        self._pending: tuple[concurrent.futures.Future, float] | None = None  # refresh(): under way, sent at
        self._messages: list[tuple[bool, str]] = []
        self._lock = threading.Lock()
        self._closed = False
        self._reconnecting: concurrent.futures.Future | None = None
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="plc-link", daemon=True)
        self._thread.start()

    # -- the caller's side ---------------------------------------------------------------
    def connect(self) -> bool:
        try:
            self._run(self._attempt(), self.connect_timeout + 1.0)
        except Exception as e:
            self._lost(f"cannot connect to {self.endpoint}: {_reason(e)}")
            return False
        self.up = True
        return True

    def exchange(self, inputs: Sequence[float | int | bool]) -> list | None:
        if not self.up:
            return None
        t0 = time.perf_counter()
        try:
            out = self._run(self._cycle(inputs), self.timeout)
        except Exception as e:
            self._lost(f"link to {self.endpoint} lost: {_reason(e)}")
            return None
        self.round_trip = time.perf_counter() - t0
        return out

    def refresh(self, inputs: Sequence[float | int | bool]) -> list | None:
        if not self.up:
            return None
        if self._pending is not None:
            future, sent = self._pending
            if not future.done():
                if time.perf_counter() - sent <= self.timeout:
                    return self._latest
                future.cancel()
                self._lost(f"link to {self.endpoint} lost: no answer within {self.timeout:g} s")
                return None
            try:
                self._latest, back = future.result()
            except Exception as e:
                self._lost(f"link to {self.endpoint} lost: {_reason(e)}")
                return None
            self.round_trip = back - sent
        self._pending = (asyncio.run_coroutine_threadsafe(self._timed_cycle(inputs), self._loop),
                         time.perf_counter())
        return self._latest

    def peek(self) -> list | None:
        if not self.up:
            return None
        try:
            return self._run(self._read_outputs(), self.timeout)
        except Exception as e:
            self._lost(f"link to {self.endpoint} lost: {_reason(e)}")
            return None

    def messages(self) -> list[tuple[bool, str]]:
        with self._lock:
            out, self._messages = self._messages, []
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed, self.up = True, False
        try:
            self._run(self._shutdown(), 2.0)
        except Exception:
            pass
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(2.0)
        if not self._thread.is_alive():
            self._loop.close()

    def _run(self, coro: Coroutine[Any, Any, Any], timeout: float):
        future = asyncio.run_coroutine_threadsafe(coro, self._loop)
        try:
            return future.result(timeout)
        except concurrent.futures.TimeoutError:
            future.cancel()
            raise TimeoutError(f"no answer within {timeout:g} s") from None

    def _say(self, up: bool, text: str) -> None:
        with self._lock:
            self._messages.append((up, text))

    def _lost(self, reason: str) -> None:
        """Down: report why once, reconnect in the background (unless already trying)."""
        self.up = False
        self._pending = None                 # an exchange of the lost session is not waited for
        self._say(False, reason)
        if not self._closed and (self._reconnecting is None or self._reconnecting.done()):
            self._reconnecting = asyncio.run_coroutine_threadsafe(self._reconnect(), self._loop)

    # -- the link's thread ------------------------------------------------------------------
    async def _attempt(self) -> None:
        """One connection: session, node ids, the input types, the PLC's done and cycle."""
        await self._drop()
        client = Client(self.endpoint, timeout=max(self.timeout, self.connect_timeout))
        client.application_uri = CLIENT_URI
        try:
            await asyncio.wait_for(self._secure(client), self.connect_timeout)
            await asyncio.wait_for(self._open(client), self.connect_timeout)
        except BaseException:
            await _discard(client)
            raise
        self._client = client

    async def _secure(self, client: Client) -> None:
        c = self.credentials
        if c is None:
            return
        await client.set_security(SecurityPolicyBasic256Sha256, certificate=str(c.certificate),
                                  private_key=str(c.private_key), server_certificate=str(c.server_certificate),
                                  mode=ua.MessageSecurityMode.SignAndEncrypt)
        client.set_user(c.user)
        client.set_password(c.password)

    async def _open(self, client: Client) -> None:
        await client.connect()
        namespaces = await client.get_namespace_array()
        m = self.mapping
        ids = {text: _node_id(text, namespaces) for text in (*m.inputs.values(), *m.outputs.values(),
                                                              *m.control.values())}
        texts = list(ids)
        values = await client.uaclient.read_attributes([ids[t] for t in texts], ua.AttributeIds.Value)
        found = {}
        for text, dv in zip(texts, values, strict=True):
            if dv.StatusCode is not None and not dv.StatusCode.is_good():
                raise _status_error(f"node {text} ({m.source})", dv.StatusCode)
            found[text] = dv.Value
        self._variants = [found[t].VariantType for t in m.inputs.values()]
        self._write_ids = [ids[t] for t in m.inputs.values()]
        reads = list(m.outputs.values())
        if self.lockstep:
            self._write_ids.append(ids[m.control["request"]])
            self._variants.append(found[m.control["request"]].VariantType)
            self._request = int(found[m.control["done"]].Value)
            reads.insert(0, m.control["done"])
        if "cycle" in m.control:
            self.cycle = float(found[m.control["cycle"]].Value)
        self._latest = [found[t].Value for t in m.outputs.values()]
        self._read = ua.ReadParameters(NodesToRead=[ua.ReadValueId(NodeId=ids[t], AttributeId=ua.AttributeIds.Value)
                                                    for t in reads])

    async def _cycle(self, inputs: Sequence[float | int | bool]) -> list:
        client = self._client
        if client is None:
            raise ConnectionError("not connected")
        values = list(inputs)
        if self.lockstep:
            self._request += 1
            values.append(self._request)
        writes = [ua.WriteValue(NodeId=node, AttributeId=ua.AttributeIds.Value,
                                Value=ua.DataValue(ua.Variant(v, vt)))
                  for node, v, vt in zip(self._write_ids, values, self._variants, strict=True)]
        # the Write and the first Read go out together: a server answers one connection's requests
        # in order (asyncua's does), so the Read comes after the Write, and in lock-step after the
        # cycle it ran; `done` tells if not, and the Read is repeated
        statuses, result = await asyncio.gather(client.uaclient.write(ua.WriteParameters(writes)), self._read_all())
        for node, status in zip(self._write_ids, statuses, strict=True):
            if not status.is_good():
                raise _status_error(f"writing {node.to_string()}", status)
        if not self.lockstep:
            return result
        while result[0] != self._request:
            result = await self._read_all()
        return result[1:]

    async def _timed_cycle(self, inputs: Sequence[float | int | bool]) -> tuple[list, float]:
        return await self._cycle(inputs), time.perf_counter()

    async def _read_outputs(self) -> list:
        result = await self._read_all()
        return result[1:] if self.lockstep else result

    async def _read_all(self) -> list:
        client, read = self._client, self._read
        if client is None or read is None:
            raise ConnectionError("not connected")
        result = await client.uaclient.read(read)
        for r, dv in zip(read.NodesToRead, result, strict=True):
            if dv.StatusCode is not None and not dv.StatusCode.is_good():
                raise _status_error(f"reading {r.NodeId.to_string()}", dv.StatusCode)
        return [dv.Value.Value for dv in result]

    async def _reconnect(self) -> None:
        wait = 0.0
        while not self._closed:
            try:
                await self._attempt()
            except Exception as e:
                self.attempts += 1
                self.last_failure = _reason(e)
                await asyncio.sleep(wait)
                wait = RETRY_FIRST if wait == 0.0 else min(2.0 * wait, RETRY_MAX)
                continue
            self.up = True
            self._say(True, f"link to {self.endpoint} back")
            return

    async def _drop(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            await _discard(client)

    async def _shutdown(self) -> None:
        if self._reconnecting is not None:
            self._reconnecting.cancel()
        await self._drop()
        for task in asyncio.all_tasks():
            if task is not asyncio.current_task():
                task.cancel()


async def _discard(client: Client) -> None:
    """Close a session if the server still answers (briefly), else just the socket."""
    closing = client.disconnect()
    try:
        await asyncio.wait_for(closing, 0.2)
    except BaseException:
        try:
            closing.close()            # not started (a cancelled wait): no "never awaited" warning
        except RuntimeError:
            pass
        client.disconnect_socket()


def _node_id(text: str, namespaces: list[str]) -> ua.NodeId:
    m = check_node_id(text)
    if m["nsu"] is not None:
        if m["nsu"] not in namespaces:
            raise LinkError(f"node {text}: the server has no namespace {m['nsu']!r}")
        return ua.NodeId.from_string(f"ns={namespaces.index(m['nsu'])};{m['id']}")
    return ua.NodeId.from_string(text)


def _reason(e: BaseException) -> str:
    text = str(e)
    return f"{type(e).__name__}: {text}" if text else type(e).__name__
