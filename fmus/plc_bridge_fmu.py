"""PlcBridge FMU: the Controller slot's ports, exchanged with a (virtual) PLC over OPC UA.

Each step writes M1_meas, M1_ref, phase and phase_valid to the PLC and reads F_cmd and status back
(fmus/plclink/client.py). Lock-step: one PLC cycle per step, and the step waits for it.
Free-running: a step never waits for the link; it takes what the PLC published as far as it has
come back, and sends this step's inputs unless an exchange is still under way (PlcLink.refresh):
stepped faster than the PLC's cycle (1 ms in `mpc_plc_free`), the bridge is the stand's I/O,
refreshed between the PLC's cycles, and the PLC's command reaches the plant within about one
exchange of its cycle. The node ids come from mapping_file, or are the virtual PLC's
(fmus/plclink/namespace.py).

What holds for the outputs, whatever the PLC does:
* F_cmd is finite and in [0, F_cap]: the PLC's command is clipped there; the support never pulls.
* While the link is down (no answer within `timeout`, the connection lost, the server gone,
  a node it does not know) or the PLC's command is not finite: F_cmd ramps to 0 at
  safe_rate and stays there, status = SAFE_STATUS, link_ok = 0 (for a command that is not
  finite: link_ok stays 1, the PLC answers), and the FMU logs a warning at the step the link
  is lost. The run goes on.
* The link reconnects in the background (client.py: at once, then with a back-off from 0.1 s
  to 1 s of wall time); a step never waits for it. Once back: link_ok = 1, status is the
  PLC's again, and F_cmd rises to the PLC's command at most at safe_rate, from where the
  ramp had brought it (no jump); the FMU logs that too.
* Security: with certificate_file, private_key_file, server_certificate_file, user and
  password_file (all or none) the link is Basic256Sha256 SignAndEncrypt with that login;
  an endpoint other than loopback needs them (`cosim plc-cert` makes the files).
* Lock-step: a PLC that publishes its cycle (plc.cycle) must be stepped at it: another step
  size is an error of the step (the PLC's time would run at another rate than the master's).
"""
import math
import os
from pathlib import Path

from pythonfmu.enums import Fmi2Status

from fmus.fmu_base import PortSlave, input_port, output, parameter
from fmus.plclink.client import Credentials, PlcLink
from fmus.plclink.namespace import DEFAULT_ENDPOINT, MODES, check_endpoint, default_mapping, load_mapping

INPUTS = ("M1_meas", "M1_ref", "phase", "phase_valid")
OUTPUTS = ("F_cmd", "status")
SAFE_STATUS = 2     # ControllerC's "no usable command: the command ramps to zero"

PORTS = (
    parameter("endpoint", DEFAULT_ENDPOINT, "", "OPC UA endpoint of the PLC's server, opc.tcp://host:port; a host "
                                                "other than loopback needs the security parameters"),
    parameter("mode", "lockstep", "", "lockstep: each step runs one PLC cycle and waits for it (the virtual PLC; "
                                      "deterministic); free: a PLC on its own clock; each step sends the inputs and "
                                      "takes the outputs the PLC last published, without waiting for the link "
                                      "(may be stepped faster than the PLC's cycle)"),
    parameter("mapping_file", "", "", "TOML file naming the node id of each port ([inputs], [outputs], [control]; "
                                      "docs/plc.md); empty = the virtual PLC's namespace"),
    parameter("timeout", 0.1, "s", "longest wall time an exchange with the PLC may take (lock-step: a step waits "
                                   "for it); no answer by then = link lost"),
    parameter("connect_timeout", 2.0, "s", "longest wall time of one connection attempt (the first one at "
                                           "initialisation, the others in the background)"),
    parameter("safe_rate", 2000.0, "N/s", "while the link is down, F_cmd ramps to 0 at this rate; once it is back, "
                                          "F_cmd rises to the PLC's command at most at this rate (default: the "
                                          "cobot's rate limit)"),
    parameter("F_cap", 150.0, "N", "the PLC's F_cmd is clipped to [0, F_cap]: never a pull, never above the cobot's "
                                   "cap"),
    parameter("certificate_file", "", "", "security: the bridge's certificate (DER or PEM); empty with the four "
                                          "below = security None (loopback only)"),
    parameter("private_key_file", "", "", "security: the bridge's private key (PEM)"),
    parameter("server_certificate_file", "", "", "security: the PLC server's certificate, the only server accepted"),
    parameter("user", "", "", "security: the user name to log in with"),
    parameter("password_file", "", "", "security: a file holding the user's password"),
    input_port("M1_meas", 0.0, "N.m", "measured shoulder torque, written to the PLC every step"),
    input_port("M1_ref", -3.0, "N.m", "shoulder torque reference, written to the PLC every step"),
    input_port("phase", 0.0, "1", "task phase (Task.phase), written to the PLC every step"),
    input_port("phase_valid", 1, "", "1: the phase is valid, 0: not (Lidar.phase_valid), written to the PLC every "
                                     "step (a mapping file may leave it out: the PLC keeps its own)"),
    output("F_cmd", "N", "the PLC's support force command, clipped to [0, F_cap]; ramps to 0 at safe_rate while "
                         "the link is down"),
    output("status", "", f"the PLC's status (ControllerC's codes: 0 ok, 1 warming up, ...); {SAFE_STATUS} while "
                         "the link is down or the PLC's command is not finite (no usable command: F_cmd ramps to "
                         "zero)", start=SAFE_STATUS),
    output("link_ok", "", "1 while the PLC answers, 0 while the link is down", start=0),
    output("round_trip", "s", "wall time of the last finished exchange with the PLC (0 while the link is down)"),
)


class PlcBridge(PortSlave):
    description = ("Bridge to a controller on a (virtual) PLC over OPC UA: writes M1_meas, M1_ref, phase, "
                   "phase_valid and reads F_cmd, status every step (lock-step or free-running); on a lost link F_cmd "
                   "ramps to 0 and link_ok drops, and the bridge reconnects")
    ports = PORTS
    default_step = 0.01

    def setup(self):
        v, i = self.values, self.idx
        self.terminate()                      # a parameter changed in Initialization Mode: a new link
        if v[i.mode] not in MODES:
            raise ValueError(f"mode {v[i.mode]!r}: expected one of {', '.join(MODES)}")
        credentials = self._credentials()
        try:
            check_endpoint(v[i.endpoint], credentials is not None)
        except ValueError as e:
            raise ValueError(f"endpoint {e}") from None
        for name in ("timeout", "connect_timeout", "safe_rate", "F_cap"):
            if not (math.isfinite(v[getattr(i, name)]) and v[getattr(i, name)] > 0):
                raise ValueError(f"parameter {name} = {v[getattr(i, name)]}: must be finite and > 0")
        if v[i.F_cap] > 150.0:
            raise ValueError(f"parameter F_cap = {v[i.F_cap]}: at most 150 N (ISO/TS 15066, upper arm), as the cobot's")
        try:
            mapping = (load_mapping(v[i.mapping_file], INPUTS, OUTPUTS) if v[i.mapping_file]
                       else default_mapping(INPUTS, OUTPUTS))
        except ValueError as e:
            raise ValueError(f"mapping_file: {e}") from None
        if "F_cmd" not in mapping.outputs:
            raise ValueError(f"mapping_file: {mapping.source}: outputs.F_cmd: missing; the bridge has nothing to "
                             "command without it")
        self.lockstep = v[i.mode] == "lockstep"
        try:
            self.link = PlcLink(v[i.endpoint], mapping, self.lockstep, v[i.timeout], v[i.connect_timeout],
                                credentials)
        except ValueError as e:
            raise ValueError(f"mapping_file: {e}") from None
        self._inputs = [getattr(i, p) for p in mapping.inputs]
        self._outputs = list(mapping.outputs)
        self.losses, self.down_since, self.down_total = 0, None, 0.0
        self.recovering = self.bad_command = False
        self.link.connect()
        self._log_link()
        out = self.link.peek()
        if out is None:
            self._safe(0.0)
        else:
            self._take(dict(zip(self._outputs, out, strict=True)), 0.0)
            v[i.F_cmd] = min(v[i.F_cmd], 0.0)    # nothing is commanded before the first step
            self.recovering = True

    def _credentials(self) -> Credentials | None:
        v, i = self.values, self.idx
        names = ("certificate_file", "private_key_file", "server_certificate_file", "user", "password_file")
        given = {n: v[getattr(i, n)] for n in names}
        if not any(given.values()):
            return None
        missing = [n for n in names if not given[n]]
        if missing:
            raise ValueError(f"security needs {', '.join(names)} together; {missing[0]} is empty")
        for n in names:
            if n.endswith("_file") and not os.path.isfile(given[n]):
                raise ValueError(f"{n} {given[n]!r}: file not found")
        with open(given["password_file"]) as f:
            password = f.read().strip()
        return Credentials(Path(given["certificate_file"]), Path(given["private_key_file"]),
                           Path(given["server_certificate_file"]), given["user"], password)

    def step(self, t, dt):
        v, i = self.values, self.idx
        cycle = self.link.cycle
        if self.lockstep and cycle is not None and abs(dt - cycle) > 1e-9 * max(1.0, cycle):
            raise ValueError(f"lock-step: stepped with {dt:g} s, but the PLC's cycle is {cycle:g} s; step the bridge "
                             "at the PLC's cycle")
        inputs = [v[k] for k in self._inputs]
        out = self.link.exchange(inputs) if self.lockstep else self.link.refresh(inputs)
        self._log_link()
        if out is None:
            self._safe(dt)
            v[i.round_trip] = 0.0
        else:
            self._take(dict(zip(self._outputs, out, strict=True)), dt)
            v[i.round_trip] = self.link.round_trip

    def _take(self, out: dict, dt: float) -> None:
        """The PLC's outputs, within what holds (module docstring)."""
        v, i = self.values, self.idx
        F = out["F_cmd"]
        F = float(F) if isinstance(F, (int, float)) else math.nan
        if not math.isfinite(F):
            if not self.bad_command:
                self._warn(f"the PLC's F_cmd is {out['F_cmd']!r}, not a finite number: F_cmd ramps to 0, "
                           f"status {SAFE_STATUS}")
            self.bad_command = True
            self._safe(dt)
            v[i.link_ok] = 1
            return
        self.bad_command = False
        F = min(max(F, 0.0), v[i.F_cap])
        if self.recovering:
            F = min(F, v[i.F_cmd] + v[i.safe_rate] * dt)
            self.recovering = F < min(max(float(out["F_cmd"]), 0.0), v[i.F_cap])
        v[i.F_cmd] = F
        status = out.get("status", 0)
        ok = isinstance(status, int) or (isinstance(status, float) and math.isfinite(status))
        v[i.status] = int(status) if ok else SAFE_STATUS
        v[i.link_ok] = 1

    def _safe(self, dt: float) -> None:
        v, i = self.values, self.idx
        v[i.F_cmd] = max(0.0, v[i.F_cmd] - v[i.safe_rate] * dt)
        v[i.status], v[i.link_ok] = SAFE_STATUS, 0
        self.recovering = True

    def _log_link(self) -> None:
        """What the link reports, as warnings at the step it is seen, with the down time."""
        for up, text in self.link.messages():
            if up:
                down = self.time - self.down_since if self.down_since is not None else 0.0
                self.down_total += down
                self.down_since = None
                self._warn(f"{text} after {down:.3f} s of simulated time; F_cmd rises to the PLC's command at "
                           f"most at {self.value('safe_rate'):g} N/s")
            else:
                if self.down_since is None:
                    self.down_since = self.time
                    self.losses += 1
                self._warn(f"{text}; F_cmd ramps to 0 at {self.value('safe_rate'):g} N/s, status {SAFE_STATUS}, "
                           "link_ok 0, reconnecting")

    def _warn(self, text: str) -> None:
        self.log(f"{self.instance_name}: t = {self.time:.3f} s: {text}", Fmi2Status.warning)

    def terminate(self):
        link = getattr(self, "link", None)
        if link is None:
            return
        if self.losses:
            down = self.down_total + (self.time - self.down_since if self.down_since is not None else 0.0)
            still = (f"; still down after {link.attempts} reconnection attempts (the last: {link.last_failure})"
                     if self.down_since is not None else "")
            self._warn(f"the link was lost {self.losses} time(s), down for {down:.3f} s of simulated time in all"
                       + still)
        link.close()
        self.link = None
