"""Linear MPC of the shoulder torque through the cobot's support force, on an
identified window model (paper, Sect. 6, Fig. 5 closed-loop branch).

The model's state is the window of measured history (models/sysid), so the
controller needs no observer. At sample k the controller knows the window x_k
and the command u_k it decided one sample earlier (the computation delay); it
decides the commands from k+1 on, as corrections to a baseline plan c: with a
periodic model, the commands one task period earlier (from the window's
periodic memory); without a period, the command applied now, held. Over the
horizon of N samples

    U = c + M dU_b,   y_hat = y_off + Phi (A x_k + B (u_k - u_off)) + Gamma (U - u_off)

with Phi = [C A^j], Gamma the Toeplitz matrix of Markov parameters, M the
blocking matrix and dU_b the n_moves blocked corrections. The QP, in z = [dU_b, s]:

    min  q_track |y_hat - r|^2 + r_move |jumps of U at the block starts|^2 + r_period |M dU_b|^2
         + w_slack s^2 + w_slack_l1 s
    s.t. 0 <= c_i + dU_b[block(i)] <= F_cap                 (the support only pushes)
         |jumps of U at the block starts| <= du_max          (rate limit per sample)
         y_min - s <= y_hat(block ends) <= y_max + s, s >= 0  (soft output bounds)

The jumps are D dU_b + dc, dc the baseline's own jumps there (the first from
u_k); within a block U moves as the baseline does, i.e. as last period's
commands did, which kept the rate limit. The MPC is a repetitive controller
that learns: repeating last period's commands costs no period term, and
r_period sets how fast (and how much measurement noise) the command changes
from one period to the next; r_move penalises sample-to-sample moves (it also
penalises the moves a periodic command needs, a floor: 0.0063 N*m at the default
r_move_settled without sensor noise, docs/models/mpc.md). SampledMPC learns fast
at first and slowly once the error stops falling (LearningSchedule). Deciding
corrections to last period's commands, rather than a plan of blocked absolute
commands, lets the plan follow last period's shape inside the blocks: the
earlier form (U = M U_b, period term |M U_b - u_P|^2) could not, which left a
floor 2-4x higher with a clean sensor. The horizon must not exceed one period.

Offset-free option (disturbance_gain K > 0, as in DMC): the MPC adds an output
disturbance d_k, constant over the horizon, to y_hat; d_k follows the surrogate's
one-step prediction error, d_k = d_{k-1} + K (y_k - y_hat_{k|k-1} - d_{k-1})
(DisturbanceEstimate). What the surrogate did not predict is then corrected within the
period instead of one period later. It also feeds sensor noise back: off by default.

The first jump (from u_k) involves dU_b[0] alone: it narrows that move's bounds
instead of being a row. The QP is built once as a casadi Function around the qrqp
solver (dense active set, code-generated as self-contained C for the PLC FMU),
warm-started from the previous solution (see _build for the active set); if that
fails, the fallback solves of SOLVE_ATTEMPTS, each solution checked against the
constraints. A safety layer clips whatever comes out to the limits and the rate;
if every solve fails, the command computed is not finite, the reference is not
finite or not plausible, or the measurement is lost (SampledMPC), the command
ramps the last safe value to zero at the rate limit and `status` says why. The
applied command is therefore in [0, F_cap] and within the rate limit of the last
one by construction: every parameter must be finite (MpcSettings.check), the
model's arrays too (SurrogateMPC), a non-finite candidate never reaches the clip
(NaN passes through min/max), and the last command, from which the next is
clipped, is always one that passed it. A measurement outside the plausible range
(MpcSettings.y_plausible_min/max) is rejected like a non-finite one: it never
enters the average of a sample period, so it cannot poison the periodic memory
(one 1e300 N*m sample would otherwise stay in the window state for a period).
"""
from __future__ import annotations

import contextlib
import io
import math
import time
from dataclasses import dataclass, fields
from enum import IntEnum
from typing import NamedTuple

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .sysid.model import WindowModel


class MpcStatus(IntEnum):
    OK = 0
    WARMING_UP = 1          # not yet enough history for the model's window: the warm-up feedback commands
    SOLVER_FAILED = 2       # no usable command (every solve attempt failed, or the command computed was not
                            # finite): ramping the last safe command to zero
    INPUT_NOT_FINITE = 3    # a measurement of the sample period or the reference was NaN or infinite
    INPUT_IMPLAUSIBLE = 4   # a measurement of the sample period or the reference was finite but outside
                            # [y_plausible_min, y_plausible_max] (3 wins if both)
    # 3 and 4 (SampledMPC): the rejected measurements are left out of the sample period's mean and the
    # MPC goes on (on the last good sample held, if none is left); the command ramps to zero if the
    # reference was rejected or no good measurement came for more than HOLD_SAMPLES periods


MAX_MEMORY_SMOOTHING = 16   # samples: the C controller's fixed kernel buffer
MAX_HORIZON_SAMPLES = 2000  # the QP's prediction matrices are N x N: a bound on what a horizon can cost to build
HOLD_SAMPLES = 1   # sample periods in a row without a good measurement that the MPC runs on, on the last good
                   # sample held, before the command ramps to zero (SampledMPC): one glitch is bridged, an
                   # outage is not


class SolveAttempt(NamedTuple):
    """One way of starting qrqp on the step's QP (see SOLVE_ATTEMPTS)."""
    warm: bool                  # from the previous solution and its active bounds (else from no correction)
    rate_row_weight: float      # the rate rows and the soft-bound rows scaled by these:
    soft_row_weight: float      # the same QP, other choices of qrqp
    active_bounds: str          # cold starts: the force's bounds in the initial active set,
                                # "lower", "upper" or "" (none)

    @property
    def lam_bounds(self) -> float:
        """qrqp's initial multiplier of the force's bounds: < 0 lower active, > 0 upper active."""
        return {"lower": -1.0, "upper": 1.0, "": 0.0}[self.active_bounds]


# The solves tried in turn until one succeeds. qrqp adds or drops the constraint with the
# largest residual; on degenerate active sets (force bounds and rate rows active on the
# same moves, as when the support saturates at 0) it can cycle or stall with a singular
# KKT system. Rows weighted down let it add the bounds first, and an initial active set
# of the lower (upper) bounds is the solution whenever the reference asks for less than
# no (more than full) support. The warm start weights the soft-bound rows 1/30: unweighted,
# it cycled for its 30 iterations (dropping soft rows "for regularity") on 1.3 % of the
# steps of bench_mpc.py's solve-time run, weighted on 0.3 %; the unweighted warm start
# stays as the last attempt. bench/bench_mpc_solver.py (30 s of the identification
# torque replayed open loop, the default surrogate): with the default tuning 3.3 % of the
# steps need a fallback and none fails; with the clean-sensor tuning of `mpc`, 16.3 % and
# 1.1 % (qpOASES solves those); every solution equals qpOASES's within 4e-12 N. After a step whose whole plan lay on the
# lower (upper) bounds the next one starts with that active set (FIRST_ATTEMPT).
# The C controller tries the same list in the same order (mpc_config.h).
WARM = SolveAttempt(True, 1.0, 1 / 30, "")
LOWER_ACTIVE = SolveAttempt(False, 1 / 150, 1 / 30, "lower")
UPPER_ACTIVE = SolveAttempt(False, 1 / 150, 1 / 30, "upper")
SOLVE_ATTEMPTS = (WARM, LOWER_ACTIVE, UPPER_ACTIVE, SolveAttempt(False, 1.0, 1.0, ""),
                  SolveAttempt(False, 1 / 150, 1 / 30, ""), SolveAttempt(False, 1.0, 1.0, "lower"),
                  SolveAttempt(True, 1 / 1000, 1 / 150, ""),   # solved 57 of 85 steps all the others failed
                  SolveAttempt(True, 1.0, 1.0, ""))            # the warm start before: solved 33 of 49 left
# index of the first attempt, by the previous solution's `saturated` output (-1, 0, +1)
FIRST_ATTEMPT = {-1: SOLVE_ATTEMPTS.index(LOWER_ACTIVE), 0: 0, 1: SOLVE_ATTEMPTS.index(UPPER_ACTIVE)}
QP_MAX_ITER = 30   # per attempt: bounds a failing step's time (nominal solves take 1-3 iterations; on the
                   # 1189 steps above, 30 solve as many as 50, 20 five fewer)
FEASIBILITY_TOL = 1e-5   # N, N*m: a solution may violate its constraints by this much (qrqp's 1e-8 on
                         # rows weighted down to 1/150, and rounding)


def attempt_order(first: int) -> tuple[int, ...]:
    """The attempts' indices in the order tried: `first`, then the others in list order."""
    return (first,) + tuple(i for i in range(len(SOLVE_ATTEMPTS)) if i != first)


class _Discard(io.TextIOBase):
    """A text stream that drops what is written (casadi's report of a failed attempt)."""

    def write(self, text: str) -> int:
        return len(text)


_DISCARD = _Discard()


def binomial_kernel(m: int) -> list[float]:
    """Weights C(2m, i) / 4^m, i = 0..2m: a Gaussian-like low-pass with gain cos(pi f T)^(2m)."""
    return [math.comb(2 * m, i) / 4.0 ** m for i in range(2 * m + 1)]


class SmoothedHistory:
    """A signal's last `keep` samples, raw and centred-smoothed (binomial, half-width m):
    a sample's smoothed value is known once m newer samples are; until then it is raw."""

    def __init__(self, keep: int, m: int):
        self.keep, self.m, self.kernel = keep, m, binomial_kernel(m)
        self.raw: list[float] = []
        self.smooth: list[float] = []

    def push(self, x: float) -> None:
        self.raw.append(x)
        self.smooth.append(x)
        m = self.m
        if m and len(self.raw) >= 2 * m + 1:
            acc = 0.0
            for w, v in zip(self.kernel, self.raw[-2 * m - 1:]):   # fixed order: the C controller sums alike
                acc += w * v
            self.smooth[-m - 1] = acc
        del self.raw[:-self.keep]
        del self.smooth[:-self.keep]

    def __len__(self) -> int:
        return len(self.raw)

    def memory(self, recent: int) -> list[float]:
        """Smoothed samples, except the newest `recent` ones raw."""
        return self.smooth[:-recent] + self.raw[-recent:] if self.m else list(self.raw)


@dataclass
class MpcSettings:
    horizon: float = 0.3         # s, prediction horizon (the clean-sensor tuning of `mpc` is best at 0.3 on the
                                 # default phase-segmented surrogate; this noise tuning gives the same there at
                                 # 0.3 and 0.5: docs/models/mpc.md)
    n_moves: int = 10            # free moves (blocked) over the horizon
    q_track: float = 1.0         # 1/(N*m)^2, torque tracking weight
    r_move: float = 1e-3         # 1/N^2, weight of command changes while learning fast (LearningSchedule).
                                 # These defaults are for a noisy torque reading (0.05 N*m, `mpc_noisy`); with
                                 # a clean sensor (`mpc`) r_move 1e-6, r_period 3e-5, settle_ratio 0,
                                 # disturbance_gain 1
    r_period: float = 3e-4       # 1/N^2, weight of the correction to last period's commands while learning
                                 # fast: a reference step is learnt ~6x per period (periodic window models;
                                 # no effect on a model without a period)
    F_cap: float = 150.0         # N, upper force limit (ISO/TS 15066, upper arm)
    rate_limit: float = 2000.0   # N/s, command rate limit (the cobot's)
    y_min: float = -30.0         # N*m, soft bounds on the predicted torque
    y_max: float = 30.0
    w_slack: float = 1e4         # weights of the bound violation
    w_slack_l1: float = 1e3
    soft_points: int = 3         # horizon points where the soft output bounds are imposed
    blocking: str = "growing"    # "growing" (short moves first, longer towards the end) or "uniform"
    memory_smoothing: int = 0    # half-width m (samples) of the binomial low-pass on the periodic memory; 0 = raw
                                 # (> 0: the baseline is then not what was applied, a floor)
    max_attempts: int = len(SOLVE_ATTEMPTS)   # solve attempts per step at most (attempt_order): bounds a
                                 # step's worst-case time, <= QP_MAX_ITER qrqp iterations per attempt
    warmup_gain: float = 100.0   # N/(N*m*s), integral feedback on the measured torque until the window
                                 # is full (crossover ~ a * gain = 20 rad/s; at 200-250 the loop with the
                                 # cobot's lag and delay oscillates); 0 = command 0 until then
    settle_ratio: float = 0.8    # learning schedule (LearningSchedule, periodic models): settle once a task
                                 # period's rms tracking error exceeds this fraction of the period before
                                 # (no longer falling); 0 = never settle (always r_move, r_period)
    r_move_settled: float = 1e-3     # 1/N^2, r_move once settled (a lower move-penalty floor)
    r_period_settled: float = 3e-2   # 1/N^2, r_period once settled (slower learning: less sensor noise
                                     # learnt into the commands)
    disturbance_gain: float = 0.0    # 0..1, gain of the output disturbance estimate (DisturbanceEstimate);
                                     # 0 = none. With a clean sensor 1 halves the first cycle's error;
                                     # with the 0.05 N*m sensor of `mpc` it feeds the noise back
    # N*m, the range a torque reading (and the reference) can physically take on the stand; a measurement
    # outside it is a sensor or transmission fault and is rejected like a non-finite one (SampledMPC,
    # status INPUT_IMPLAUSIBLE). The arm's own gravity torque at the shoulder is at most
    # (m1 + m2) g l1 + m2 g l2 = 21 N*m (stretched out horizontally, models/arm_parameters.py) and the
    # support adds at most a_contact F_cap = 0.2 m * 150 N = 30 N*m; +-60 N*m leaves 9 N*m for a payload
    # and the task's accelerations (the 600 s identification run `sysid_long` measured -11.3..18.5 N*m)
    y_plausible_min: float = -60.0
    y_plausible_max: float = 60.0

    def check(self, dt: float) -> None:
        for f in fields(self):   # NaN fails every comparison below but one: refuse non-finite numbers first
            value = getattr(self, f.name)
            if isinstance(value, (int, float)) and not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value}")
        if not self.horizon > 0:
            raise ValueError(f"horizon must be > 0 s, got {self.horizon}")
        n = round(self.horizon / dt)
        if n < 1:
            raise ValueError(f"horizon {self.horizon} s is shorter than the model's sample period {dt} s")
        if n > MAX_HORIZON_SAMPLES:
            raise ValueError(f"horizon {self.horizon:g} s is more than {MAX_HORIZON_SAMPLES} samples of {dt:g} s")
        if not 1 <= self.n_moves <= n:
            raise ValueError(f"n_moves must lie in 1..{n} (the horizon in samples), got {self.n_moves}")
        if not self.soft_points >= 1:
            raise ValueError(f"soft_points must be >= 1, got {self.soft_points}")
        for name in ("q_track", "F_cap", "rate_limit"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("r_move", "r_period", "warmup_gain", "r_move_settled", "r_period_settled", "w_slack",
                     "w_slack_l1"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.y_min < self.y_max:
            raise ValueError(f"y_min {self.y_min} must be below y_max {self.y_max}")
        if not self.y_plausible_min < self.y_plausible_max:
            raise ValueError(f"y_plausible_min {self.y_plausible_min} must be below y_plausible_max "
                             f"{self.y_plausible_max}")
        if not 0 <= self.disturbance_gain <= 1:
            raise ValueError(f"disturbance_gain must lie in 0..1, got {self.disturbance_gain}")
        if not 0 <= self.settle_ratio <= 1:
            raise ValueError(f"settle_ratio must lie in 0..1, got {self.settle_ratio}")
        if not 1 <= self.max_attempts <= len(SOLVE_ATTEMPTS):
            raise ValueError(f"max_attempts must lie in 1..{len(SOLVE_ATTEMPTS)} (SOLVE_ATTEMPTS), "
                             f"got {self.max_attempts}")
        if not 0 <= self.memory_smoothing <= MAX_MEMORY_SMOOTHING:
            raise ValueError(f"memory_smoothing must lie in 0..{MAX_MEMORY_SMOOTHING} samples, "
                             f"got {self.memory_smoothing}")


def move_blocks(N: int, n_moves: int, kind: str) -> np.ndarray:
    """Index of the move that holds at each of the N horizon samples."""
    if kind == "uniform":
        return np.minimum(np.arange(N) * n_moves // N, n_moves - 1)
    if kind != "growing":
        raise ValueError(f"blocking must be 'uniform' or 'growing', got {kind!r}")
    # block lengths growing geometrically from 1 sample, summing to N
    g = 1.0
    for _ in range(100):   # solve sum_{i<n} g^i = N for the ratio g by bisection-like refinement
        total = sum(g ** i for i in range(n_moves))
        g *= (N / total) ** (1.0 / max(n_moves - 1, 1))
    edges = np.round(np.cumsum([g ** i for i in range(n_moves)]) * N / sum(g ** i for i in range(n_moves)))
    edges = np.maximum.accumulate(np.maximum(edges.astype(int), np.arange(1, n_moves + 1)))
    edges[-1] = N
    return np.searchsorted(edges, np.arange(N), side="right")


def _casadi_sparse(m: sp.spmatrix) -> ca.DM:
    """A scipy sparse matrix as a sparse casadi DM (the generated C keeps it sparse)."""
    m = sp.csc_matrix(m)
    m.eliminate_zeros()
    m.sort_indices()
    return ca.DM(ca.Sparsity(m.shape[0], m.shape[1], m.indptr.tolist(), m.indices.tolist()), m.data)


def prediction_matrices(model: WindowModel, N: int):
    """Phi (N x nx, sparse rows C A^j, j = 1..N) and Gamma (N x N, Gamma[j, i] = C A^(j-1-i) B)."""
    A = sp.csr_matrix(model.A)
    rows, CA = [], sp.csr_matrix(model.C)
    markov = []
    for j in range(N):
        markov.append(float((CA @ model.B)[0, 0]))
        CA = CA @ A
        CA.eliminate_zeros()
        rows.append(CA)
    Phi = sp.vstack(rows).tocsr()
    Phi.sort_indices()   # casadi wants sorted indices
    Gamma = np.zeros((N, N))
    for j in range(N):
        Gamma[j, :j + 1] = markov[j::-1]
    return Phi, Gamma


def phase_tables(model: WindowModel, N: int):
    """The horizon's prediction of a phase-segmented HAVOKc (docs/models/sysid.md), for
    each phase p = k mod P of the newest sample k, on its reduced state v; like
    prediction_matrices, the horizon is y_{k+2} .. y_{k+N+1} (what u_{k+1}.. can change):
        dy_{k+2+j} = F[p, j] v_{k+1} + sum_{i<=j} G[p, j, i] du_{k+1+i},
        v_{k+1} = Xi_A(s_k) v_k + Xi_B(s_k) du_k.
    With E[q, m] = c Xi_A(s_{q+m}) .. Xi_A(s_{q+1}) = E[q+1, m-1] Xi_A(s_{q+1}) (one matrix
    product per row): F[p, j] = E[p, j+1], G[p, j, i] = E[p+1+i, j-i] Xi_B(s_{p+1+i})."""
    e, P = model.extras, model.window.period
    XA, XB = e["Xi_A_segments"], e["Xi_B_segments"][:, :, 0]
    c = e["lift"][0]
    L = P + N + 1                   # phases past P wrap around: E[q, m] is needed for q + m < L
    seg = model.segment_of(np.arange(L))
    E = np.zeros((L, N + 1, len(c)))
    E[:, 0] = c
    for q in range(L - 2, -1, -1):
        E[q, 1:] = E[q + 1, :-1] @ XA[seg[q + 1]]
    EB = np.einsum("qmr,qr->qm", E, XB[seg])       # E[q, m] Xi_B(s_q)
    G = np.zeros((P, N, N))
    for p in range(P):
        for i in range(N):
            G[p, i:, i] = EB[p + 1 + i, :N - i]
    return E[:P, 1:], G


class SurrogateMPC:
    """MPC on a single-input single-output window model; `step` gives one command."""

    def __init__(self, model: WindowModel, settings: MpcSettings | None = None):
        settings = settings or MpcSettings()
        if model.kind != "window":
            raise ValueError("the MPC needs a window model (HAVOKc, ARX or DMDc): its state is measured history")
        if model.nu != 1 or model.ny != 1:
            raise ValueError(f"the MPC needs one input and one output, the model has {model.nu} and {model.ny}")
        model.check_finite("the MPC's model")
        settings.check(model.dt)
        self.model, self.s = model, settings
        self.dt = model.dt
        self.N = N = round(settings.horizon / model.dt)
        self.n_moves = nm = settings.n_moves
        P = model.window.period
        if P and N > P:   # before the N x N matrices (again in _baseline_terms, with the reason)
            self._baseline_terms(P)
        Phi, Gamma = prediction_matrices(model, N)
        block = move_blocks(N, nm, settings.blocking)
        M = np.zeros((N, nm))
        M[np.arange(N), block] = 1.0
        k = min(settings.soft_points, N)   # spread over the horizon, last point included
        self.soft_rows = np.unique(np.round(np.linspace(N / k, N, k)).astype(int) - 1)
        self.G = Gamma @ M
        self.M = M
        self.Gamma, self.block = Gamma, block
        self._baseline_terms(model.window.period)
        self.phased = bool(model.meta.get("segments"))
        if self.phased:
            self._phase_data()
        self.e_off = float(model.y_offset[0]) - Gamma @ np.full(N, float(model.u_offset[0]))
        # the warm-up feedback pushes against the error as the surrogate says the command acts:
        # minus the sign of its step response at the horizon's end (+1 here: the support lowers M1)
        self.warmup_direction = -float(np.sign(Gamma[-1].sum()))
        self._build(Phi)
        # the cold starts: no correction, and each attempt's initial active set of the force's bounds
        self._cold = np.zeros(self.n_moves + 1)
        self._cold_lam = [np.full(self.n_moves, a.lam_bounds) for a in SOLVE_ATTEMPTS]
        self.reset()

    def _baseline_terms(self, P: int) -> None:
        """The baseline plan c the MPC corrects (U = c + M dU_b), as c = S x + prev u_k + off:
        with a period, the horizon's commands u_{k+1+i} one period earlier, from the memory
        in the state x (lag P-1-i >= 1) or the command applied now (lag 0); without one,
        the command applied now, held."""
        N = self.N
        self.periodic = P > 0
        if not self.periodic:
            self.base_rows, self.base_prev = [], np.ones(N)
            return
        if N > P:
            raise ValueError(f"horizon {self.s.horizon} s ({N} samples) is longer than the model's period of {P} "
                             "samples: the MPC corrects last period's commands and needs them over the whole horizon")
        rows, prev = [], np.zeros(N)
        for i in range(N):
            lag = P - 1 - i
            if lag >= 1:
                rows.append((i, self.model.window.input_index(lag)))
            else:
                prev[i] = 1.0
        self.base_rows, self.base_prev = rows, prev

    def _phase_data(self) -> None:
        """Per phase p, what the QP of a phase-segmented surrogate needs, folded as far as
        the phase allows (fewer multiply-adds per step than the time-invariant QP): with
        v_{k+1} = A0 dw + b0 du_k (A0 = Xi_A(s_p) project, b0 = Xi_B(s_p), dw the state's
        difference window, du_k = u_k - u_{k-P}) and Gs = G_p M (scaled as the QP's variables):
        gs = Gs, gtg = Gs'Gs; Gs'F_p v_{k+1} = wx dw + gb du_k; the soft rows of F_p v_{k+1}
        = wsoft dw + fb du_k; the next sample's dy = wy dw + cb du_k."""
        m = self.model
        if np.any(m.u_offset) or np.any(m.y_offset):
            raise ValueError("a phase-segmented surrogate must have no offsets (periodic HAVOKc has none)")
        if self.N >= m.window.period:
            raise ValueError(f"horizon {self.s.horizon} s ({self.N} samples): with a phase-segmented surrogate it "
                             f"must be shorter than the period ({m.window.period} samples)")
        e = m.extras
        F, G = phase_tables(m, self.N)
        seg = m.segment_of(np.arange(m.window.period))
        A0 = (e["Xi_A_segments"] @ e["project"])[seg]              # per phase, r x nd
        b0 = e["Xi_B_segments"][seg, :, 0]                          # per phase, r
        gs = np.einsum("pjn,nm->pjm", G, self.M) * float(self.s.F_cap)
        gtf = np.einsum("pjm,pjr->pmr", gs, F)
        fsoft = F[:, self.soft_rows]
        c = e["lift"][0]
        self.phase_data = {
            "gs": gs, "gtg": np.einsum("pjm,pjn->pmn", gs, gs),
            "wx": gtf @ A0, "wsoft": fsoft @ A0, "wy": np.einsum("r,prd->pd", c, A0),
            "gb": np.einsum("pmr,pr->pm", gtf, b0), "fb": np.einsum("psr,pr->ps", fsoft, b0), "cb": b0 @ c}
        # each phase's rows as casadi matrices once: converting ~1800 numbers from numpy at
        # every call took ~150 of a step's ~420 us
        self._phase_rows = [tuple(ca.DM(table[p]) for table in self.phase_data.values())
                            for p in range(m.window.period)]

    def phase_inputs(self, phase: int) -> tuple:
        """The step Function's phase-dependent inputs at the phase of the newest sample."""
        return self._phase_rows[phase]

    def _fixed_terms(self, Phi, x, r, u_prev, d, S, c_off):
        """The model's part of the QP for a time-invariant surrogate: numbers folded in
        (S x + c_off + base_prev u_prev is the baseline plan)."""
        nm = self.n_moves
        Gs_full = self.G * self.f_scale
        u_off = float(self.model.u_offset[0])
        # torque over the horizon with dU_b = 0 (one step with the command already decided,
        # then the baseline plan): Phi A x + Phi B (u_prev - u_off) + e_off + Gamma c
        #   = P x + p_u u_prev + p_0.
        # The QP needs only G' (free - r) and the soft points of it: with those rows of P
        # folded in here (K), a step costs ~1/5 of the multiply-adds of the whole horizon
        PhiA = Phi @ sp.csr_matrix(self.model.A)
        PhiB = np.asarray(Phi @ self.model.B).ravel()
        P = (PhiA + sp.csr_matrix(self.Gamma) @ S).tocsr()
        p_u = PhiB + self.Gamma @ self.base_prev
        p_0 = self.e_off - PhiB * u_off + self.Gamma @ c_off
        rows = sp.vstack([sp.csr_matrix(Gs_full.T) @ P, P[self.soft_rows]]).tocsr()
        K = ca.mtimes(_casadi_sparse(rows), x)
        # the disturbance d adds to every predicted torque: to the tracking error as r - d
        Gt_e0 = K[:nm] + ca.DM(Gs_full.T @ p_u) * u_prev + ca.DM(Gs_full.T @ p_0) - ca.DM(Gs_full.sum(0)) * (r - d)
        ys = K[nm:] + ca.DM(p_u[self.soft_rows]) * u_prev + ca.DM(p_0[self.soft_rows]) + d
        # the surrogate's prediction of the next sample's torque (without d), for the
        # disturbance estimate: y_off + C (A x + B (u_prev - u_off))
        CA = sp.csr_matrix(sp.csr_matrix(self.model.C) @ sp.csr_matrix(self.model.A))
        CA.eliminate_zeros()
        CB = float(np.asarray(self.model.C @ self.model.B).ravel()[0])
        # a dot product over CA's nonzeros (~100 of 1300): a sparse 1 x nx matrix would loop
        # over all nx columns in the generated C (~1 us of ControllerC's doStep)
        y_next = (ca.dot(ca.DM(CA.data), x[CA.indices.tolist()]) + CB * (u_prev - u_off)) \
            + float(self.model.y_offset[0])
        return Gt_e0, ys, ca.DM(Gs_full.T @ Gs_full), Gs_full[self.soft_rows], y_next, []

    def _phase_terms(self, Phi, x, r, u_prev, d, S, c_off):
        """The model's part of the QP for a phase-segmented surrogate: the phase's data as
        inputs (_phase_data, phase_inputs). The baseline is last period's commands, so the
        plan's period differences are M dU_b: predicted torque = y one period earlier +
        F_p v_{k+1} + G_p M dU_b + d."""
        N, nm, w = self.N, self.n_moves, self.model.window
        ns, nd = len(self.soft_rows), self.model.extras["project"].shape[1]
        shapes = {"gs": (N, nm), "gtg": (nm, nm), "wx": (nm, nd), "wsoft": (ns, nd), "wy": (nd, 1), "gb": (nm, 1),
                  "fb": (ns, 1), "cb": (1, 1)}
        assert list(shapes) == list(self.phase_data)       # the order phase_inputs passes them in
        sym = {name: ca.MX.sym(name, *shape) for name, shape in shapes.items()}
        dw, du = x[:nd], u_prev - x[w.input_index(w.period)]
        newest_y = w.q * w.ny + w.p * w.nu                 # y_{k-lag} at newest_y + lag
        y_period = x[[newest_y + w.period - 2 - j for j in range(N)]]   # y_{k+2+j-P}
        Gt_e0 = ca.mtimes(sym["gs"].T, y_period - (r - d)) + ca.mtimes(sym["wx"], dw) + sym["gb"] * du
        ys = y_period[self.soft_rows.tolist()] + ca.mtimes(sym["wsoft"], dw) + sym["fb"] * du + d
        y_next = x[newest_y + w.period - 1] + ca.dot(sym["wy"], dw) + sym["cb"] * du      # y_{k+1}
        return Gt_e0, ys, sym["gtg"], sym["gs"][self.soft_rows.tolist(), :], y_next, list(sym.items())

    # -- the QP as one casadi Function (also what is code-generated for the PLC) --------
    def _build(self, Phi):
        N, nm = self.N, self.n_moves
        nz = nm + 1
        # decision variables: the blocked corrections dU_b to the baseline, scaled to O(1):
        # dU_b = f_scale * v (keeps qrqp's KKT well conditioned)
        f = self.f_scale = float(self.s.F_cap)
        D = np.eye(nm) - np.eye(nm, k=-1)
        x = ca.MX.sym("x", self.model.nx)                # window state (deviations)
        r = ca.MX.sym("r")                              # torque reference
        u_prev = ca.MX.sym("u_prev")                    # command applied now
        w = ca.MX.sym("w", 9)   # q_track, r_move, F_cap, du_max, y_min, y_max, w_s, w_l1, r_period
        ns = len(self.soft_rows)
        z0 = ca.MX.sym("z0", nz)                         # warm start: the previous solution
        row_scale = ca.MX.sym("row_scale", 2)            # weights of the rate rows and the soft rows (SolveAttempt)
        lam_bounds = ca.MX.sym("lam_bounds", nm)         # initial multipliers of the moves' bounds: < 0 lower, > 0 upper active
        d = ca.MX.sym("d")                              # output disturbance over the horizon (DisturbanceEstimate)
        q, rm, F_cap, du, y_lo, y_hi, ws, wl, rp = (w[i] for i in range(9))
        u_off = float(self.model.u_offset[0])
        # baseline plan c (physical N): c = S x + base_prev u_prev + c_off
        S = sp.csr_matrix((np.ones(len(self.base_rows)), tuple(zip(*self.base_rows)) or ([], [])),
                          shape=(N, self.model.nx))
        c_off = np.isin(np.arange(N), [i for i, _ in self.base_rows]).astype(float) * u_off
        c = ca.DM(self.base_prev) * u_prev + ca.DM(c_off)
        if self.base_rows:
            c += ca.mtimes(_casadi_sparse(S), x)
        # the model's part: the tracking term's gradient at dU_b = 0 (Gt_e0), the predicted torque
        # at the soft-bound points (ys), G'G, the soft points' rows of G, the next sample's
        # prediction, and the Function's inputs that carry it (none for a time-invariant model)
        terms = self._phase_terms if self.phased else self._fixed_terms
        Gt_e0, ys, GtG, Gsoft, y_next, extra = terms(Phi, x, r, u_prev, d, S, c_off)
        Mp = self.M if self.periodic else np.zeros_like(self.M)   # no period: no period term
        DtD, MtM = ca.DM(f * f * (D.T @ D)), ca.DM(f * f * (Mp.T @ Mp))
        H = ca.blockcat([[2 * (q * GtG + rm * DtD + rp * MtM), ca.DM.zeros(nm, 1)], [ca.DM.zeros(1, nm), 2 * ws]])
        # the plan's jumps at the block starts are dc + D dU_b, dc the baseline's own (the
        # first from u_k); r_move |D dU_b + dc|^2 penalises them, the rate limit bounds them
        first = [int(np.argmax(self.block == j)) for j in range(nm)]
        dc = ca.vertcat(c[0] - u_prev, *[c[i] - c[i - 1] for i in first[1:]])
        g_moves = q * Gt_e0 + rm * f * ca.mtimes(ca.DM(D.T), dc)
        g = ca.vertcat(2 * g_moves, wl)
        # rate rows for the jumps into blocks 1.. (D dU_b + dc); the first jump, from the command
        # applied now, involves dU_0 alone: it narrows dU_0's bounds instead of being a row
        # parallel to them (with both active qrqp's KKT is singular and the solve fails)
        # within a block U moves as the baseline does (last period's commands kept the limit)
        if isinstance(Gsoft, np.ndarray):
            A0 = ca.DM(np.block([[f * D[1:], np.zeros((nm - 1, 1))],
                                 [Gsoft, -np.ones((ns, 1))], [Gsoft, np.ones((ns, 1))]]))
        else:
            A0 = ca.vertcat(ca.DM(np.hstack([f * D[1:], np.zeros((nm - 1, 1))])),
                            ca.horzcat(Gsoft, ca.DM(-np.ones((ns, 1)))), ca.horzcat(Gsoft, ca.DM(np.ones((ns, 1)))))
        lba0 = ca.vertcat(-du - dc[1:, 0], -ca.inf * ca.DM.ones(ns), y_lo - ys)
        uba0 = ca.vertcat(du - dc[1:, 0], y_hi - ys, ca.inf * ca.DM.ones(ns))
        # the rows as qrqp gets them: rate rows and soft rows weighted by row_scale
        weight = ca.diag(ca.vertcat(ca.repmat(row_scale[0], nm - 1, 1), ca.repmat(row_scale[1], 2 * ns, 1)))
        A, lba, uba = ca.mtimes(weight, A0), ca.mtimes(weight, lba0), ca.mtimes(weight, uba0)
        # 0 <= c_i + dU_j <= F_cap at every sample i of block j
        ends = first[1:] + [N]
        lo = [-c[first[j]] for j in range(nm)]
        hi = [F_cap - c[first[j]] for j in range(nm)]
        for j in range(nm):
            for i in range(first[j] + 1, ends[j]):
                lo[j] = ca.fmax(lo[j], -c[i])
                hi[j] = ca.fmin(hi[j], F_cap - c[i])
        lo[0], hi[0] = ca.fmax(lo[0], -du - dc[0]), ca.fmin(hi[0], du - dc[0])
        scale = ca.DM(np.r_[np.full(nm, f), 1.0])           # z (physical) = scale * v (scaled)
        lbx, ubx = ca.vertcat(*lo, 0.0) / scale, ca.vertcat(*hi, ca.inf) / scale
        qp = ca.conic("mpc_qp", "qrqp", {"h": H.sparsity(), "a": A.sparsity()},
                      {"print_iter": False, "print_header": False, "print_info": False, "print_problem": False,
                       "error_on_fail": True, "max_iter": QP_MAX_ITER})
        # initial active set: the slack's bound s >= 0 (multiplier -w_l1: the soft bounds hardly
        # ever bind) and the moves' bounds given by lam_bounds (< 0 lower, > 0 upper active):
        # warm, those active in the previous solution (its multipliers' signs, output
        # `active`); in fallbacks all lower, all upper or none. Warm with the slack's bound
        # only, 20 % of the steps needed a fallback on the replayed identification torque,
        # with the previous bounds 8 % (bench/bench_mpc_solver.py; the rows' multipliers as
        # well made rare solves take 20-70 iterations, before the first rate row became a
        # bound). qrqp takes start point and active set as given, so they must agree (bounds
        # active but the moves elsewhere: it reported success at once, wrongly): the moves
        # start on the bounds made active, the others at z0, the slack at s = 0
        on_lo, on_hi = lam_bounds < 0, lam_bounds > 0
        v0 = on_lo * lbx[:nm] + on_hi * ubx[:nm] + (1 - on_lo - on_hi) * z0[:nm] / f
        sol = qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=ca.vertcat(v0, 0.0),
                 lam_x0=ca.vertcat(lam_bounds, -wl))
        z = sol["x"] * scale
        # qrqp has reported success at points that violate the constraints (by up to 29 N, in
        # ~0.5 % of the fallback solves measured): the step checks its own solution, in N
        # for the bounds and rate rows and N*m for the soft rows, unweighted
        v = sol["x"]
        a_v = ca.mtimes(A0, v)
        violation = ca.mmax(ca.vertcat(lba0 - a_v, a_v - uba0, (lbx - v) * scale, (v - ubx) * scale))
        # -1 (+1): every move on its lower (upper) bound, the support saturated over the horizon
        on_lower = ca.mmax(ca.fabs(v[:nm] - lbx[:nm])) * f <= FEASIBILITY_TOL
        on_upper = ca.mmax(ca.fabs(v[:nm] - ubx[:nm])) * f <= FEASIBILITY_TOL
        saturated = on_upper - on_lower * (1 - on_upper)
        # the QP itself (unweighted rows, scaled variables v = z / scale), for checking a solve
        # against another QP solver (bench/bench_mpc_solver.py); not code-generated
        names = [n for n, _ in extra]
        extra = [v for _, v in extra]
        self.qp_data = ca.Function("mpc_qp_data", [x, r, u_prev, w, d, *extra],
                                   [H, g, A0, lba0, uba0, lbx, ubx],
                                   ["x", "r", "u_prev", "w", "d", *names], ["h", "g", "a", "lba", "uba", "lbx", "ubx"])
        self.function = ca.Function("mpc_step", [x, r, u_prev, w, z0, row_scale, lam_bounds, d, *extra],
                                    [z, c[0] + z[0], violation, saturated, ca.sign(sol["lam_x"][:nm]), y_next],
                                    ["x", "r", "u_prev", "w", "z0", "row_scale", "lam_bounds", "d", *names],
                                    ["z", "u_next", "violation", "saturated", "active", "y_next"])
        s = self.s
        self.du_max = s.rate_limit * self.dt             # N per sample
        self.weights = np.array([s.q_track, s.r_move, s.F_cap, self.du_max, s.y_min, s.y_max, s.w_slack,
                                 s.w_slack_l1, s.r_period])       # the QP's parameter vector w

    def set_settled(self, settled: bool) -> None:
        """The learning speed of the next steps (LearningSchedule): the settled or the fast weights."""
        s = self.s
        self.weights[1], self.weights[8] = (s.r_move_settled, s.r_period_settled) if settled else (s.r_move, s.r_period)

    # -- running -------------------------------------------------------------------
    def reset(self) -> None:
        nm = self.n_moves
        self.u_last = 0.0
        self.z = np.zeros(nm + 1)
        self._first = 0                 # the attempt tried first (FIRST_ATTEMPT)
        self._active = np.zeros(nm)     # the previous solution's active bounds (sign of their multipliers)
        self.status = MpcStatus.WARMING_UP
        self.solve_time = 0.0
        self.y_next = math.nan          # the surrogate's prediction of the next sample's torque (last step)

    def _ramp_down(self, status: MpcStatus) -> float:
        self.status = status
        self.u_last = max(0.0, self.u_last - self.du_max)
        self._forget_solution()
        return self.u_last

    def _forget_solution(self) -> None:
        """A step without a solve: the next solve starts with no correction, no active set
        (and the next disturbance estimate from no prediction)."""
        self.y_next = math.nan
        self.z[:] = 0.0
        self._first = 0
        self._active[:] = 0.0

    def warm_up(self, y: float, r: float) -> float:
        """Command for the next sample while the window is not full (the MPC has no state
        yet): integral feedback on the measured torque y, u += d * warmup_gain * dt * (y - r),
        d = warmup_direction, within the limits and the rate (which also keeps the integrator
        from winding up).
        Starting the support at once instead of after the window's 6.5 s gives the periodic
        memory a supported period to learn from: M1 std over 12-60 s in `mpc` 0.043 ->
        0.028 N*m on the rank-66 surrogate, with a clean sensor 0.020 -> 0.006
        (docs/models/mpc.md)."""
        if not (math.isfinite(y) and math.isfinite(r)):
            return self._ramp_down(MpcStatus.INPUT_NOT_FINITE)
        self.status = MpcStatus.WARMING_UP
        self._forget_solution()
        return self._apply(self.u_last + self.warmup_direction * self.s.warmup_gain * self.dt * (y - r))

    def _apply(self, u: float) -> float:
        """Safety layer: the command u clipped to [0, F_cap] and the rate limit from the last one.
        A non-finite u is no command (min and max let NaN through): the last one ramps down,
        status SOLVER_FAILED. u_last is always a command that passed here or a ramp from one."""
        if not math.isfinite(u):
            return self._ramp_down(MpcStatus.SOLVER_FAILED)
        du = self.du_max
        self.u_last = min(max(u, self.u_last - du, 0.0), self.u_last + du, self.s.F_cap)
        return self.u_last

    def step(self, x: np.ndarray | None, r: float, d: float = 0.0, phase: int | None = None) -> float:
        """Command for the next sample from the window state x_k (None: history too short)
        and the output disturbance d over the horizon; the command of the previous call is
        the one applied now. A phase-segmented surrogate needs the task phase of sample k
        (model.phase_at). Sets y_next, the surrogate's prediction of the next sample's
        torque (NaN after a step without a solution)."""
        if self.phased and phase is None:
            raise ValueError("a phase-segmented surrogate needs the phase of the newest sample")
        if x is None:
            return self._ramp_down(MpcStatus.WARMING_UP)
        if not (math.isfinite(r) and math.isfinite(d) and np.all(np.isfinite(x))):
            return self._ramp_down(MpcStatus.INPUT_NOT_FINITE)
        extra = self.phase_inputs(phase) if self.phased else ()
        t0 = time.perf_counter()
        # casadi prints the whole QP to sys.stderr when a solve fails; a failed attempt is
        # expected (the next one usually solves) and the status says when all failed
        with contextlib.redirect_stderr(_DISCARD):
            for i in attempt_order(self._first)[:self.s.max_attempts]:
                a = SOLVE_ATTEMPTS[i]
                try:
                    z, u_next, violation, saturated, active, y_next = self.function(
                        x, r, self.u_last, self.weights, self.z if a.warm else self._cold,
                        (a.rate_row_weight, a.soft_row_weight), self._active if a.warm else self._cold_lam[i], d,
                        *extra)
                except RuntimeError:
                    continue
                if float(violation) <= FEASIBILITY_TOL:
                    break
            else:
                self.solve_time = time.perf_counter() - t0
                return self._ramp_down(MpcStatus.SOLVER_FAILED)
        self._first = FIRST_ATTEMPT[int(float(saturated))]
        self._active = np.asarray(active).ravel()
        z, u_next = np.asarray(z).ravel(), float(u_next)
        self.solve_time = time.perf_counter() - t0
        if not (np.all(np.isfinite(z)) and math.isfinite(u_next)):
            return self._ramp_down(MpcStatus.SOLVER_FAILED)
        self.z = z
        self.y_next = float(y_next)
        self.status = MpcStatus.OK
        return self._apply(u_next)


class WindowHistory:
    """Measured history at the controller's samples: the outputs y_0 .. y_k (block means
    of the fast samples since the previous controller sample) and the commands
    u_0 .. u_k, u_k being the one decided at the previous sample and applied now.

    Periodic memory: a periodic window model predicts y_{k+j} from y_{k+j-P} plus the
    response to u - u(one period earlier), i.e. the MPC is a repetitive controller.
    With smoothing m > 0, the samples older than the model's recent window, outputs
    and commands alike, are replaced by their centred binomial average over 2m+1
    samples (all in the past): the repetitive controller's Q-filter. It keeps
    last period's measurement noise from being predicted to repeat (and injected
    back); filtering the commands too makes what is not corrected decay from
    period to period instead of accumulating."""

    def __init__(self, model: WindowModel, smoothing: int = 0):
        self.model = model
        self.need = model.window.first + 1
        self.recent = self.recent_samples(model.window)
        if smoothing > self.recent:
            raise ValueError(f"memory_smoothing {smoothing} exceeds the model's recent window of {self.recent} samples")
        self.y = SmoothedHistory(self.need, smoothing)
        self.u = SmoothedHistory(self.need, smoothing)

    @staticmethod
    def recent_samples(window) -> int:
        """Samples (lags 0 .. n-1, outputs and commands) that stay raw: the recent window."""
        return max(window.q, window.p + 1)

    def push_output(self, y: float) -> None:
        self.y.push(y)

    def push_command(self, u: float) -> None:
        self.u.push(u)

    def state(self) -> np.ndarray | None:
        """x_k from y_0..y_k and u_0..u_{k-1} (None until the window is full)."""
        if len(self.y) < self.need or len(self.u) < self.need:
            return None
        return self.model.state_at(np.array(self.y.memory(self.recent)), np.array(self.u.memory(self.recent)[:-1]))


class SampleClock:
    """The controller's sample instants t0 + k T, k = 0, 1, ...: `due(t)` is true once
    per instant, at the first call with t at or past it. The instants are counted,
    not summed: a sum of T's drifts by ~1e-14 s per sample and, after about 9000
    samples, fired one fast step late and then early (blocks of 1 and 9 fast samples
    from 91.69 s on at 10 ms / 1 ms), which destabilised the MPC."""

    TOL = 1e-6   # fraction of T by which a caller's time may fall short of an instant (rounding)

    def __init__(self, T: float, t0: float = 0.0):
        if not T > 0:
            raise ValueError(f"sample period must be > 0, got {T}")
        self.T, self.t0, self.k = T, t0, 0   # k: index of the next instant

    def due(self, t: float) -> bool:
        if t < self.t0 + (self.k - self.TOL) * self.T:
            return False
        self.k = math.floor((t - self.t0) / self.T + self.TOL) + 1   # skips instants a long step passed
        return True


class LearningSchedule:
    """When the repetitive MPC learns fast and when slowly, from the measured tracking error.

    The error e = y - r of every sample the MPC decides (not warm-up) is summed over
    learning periods of P samples (the task period), counted from the MPC's first
    step. Fast (the settings' r_move, r_period) to begin with: a period's error is
    learnt in 2-3 periods, but so is its sensor noise. Settled (r_move_settled,
    r_period_settled) once a period's rms error exceeds settle_ratio times the one
    before: learning no longer gains much, so it slows down and averages the noise
    over more periods, and a lower move penalty lowers the floor. Back to fast, with
    a new period from the next sample, as soon as the current period's squared error
    exceeds UNSETTLE^2 times a whole period's at the lowest settled rms (a reference
    step, a new task, a payload). A sample whose measurement was rejected is not
    accounted (SampledMPC).
    The C controller does the same sums in the same order."""

    UNSETTLE = 2.0   # rms error, relative to the lowest since settling, that restarts fast learning

    def __init__(self, period: int, settle_ratio: float):
        self.P, self.ratio = period, settle_ratio
        self.reset()

    def reset(self) -> None:
        self.settled = False
        self.sum, self.n = 0.0, 0
        self.last_rms = self.settled_rms = math.inf

    def update(self, e: float) -> bool:
        """Account the error of one MPC sample; True while settled."""
        if self.P == 0 or self.ratio == 0:
            return False
        self.sum += e * e
        self.n += 1
        bound = self.UNSETTLE * self.settled_rms
        if self.settled and self.sum > bound * bound * self.P:
            self.reset()
            return False
        if self.n == self.P:
            rms = math.sqrt(self.sum / self.P)
            if self.settled:
                self.settled_rms = min(self.settled_rms, rms)
            elif rms > self.ratio * self.last_rms:
                self.settled, self.settled_rms = True, rms
            self.last_rms, self.sum, self.n = rms, 0.0, 0
        return self.settled


class DisturbanceEstimate:
    """The output disturbance d the MPC adds to its predictions over the horizon
    (offset-free MPC; with gain 1 it is DMC's): the low-passed one-step prediction error
    of the surrogate, d_k = d_{k-1} + K (y_k - y_hat_{k|k-1} - d_{k-1}), y_hat_{k|k-1}
    predicted at the previous sample. The periodic window model takes a deviation from
    last period's torque to fade within its recent window; the learning error after a
    task change persists, so the MPC waits for the next period to correct it. With the
    estimate it corrects within the period: `mpc` with a clean sensor (r_move 1e-6,
    r_period 1e-4), first cycle from 12 s 0.0199 -> 0.0089 N*m (docs/models/mpc.md).
    Without a prediction (warm-up, a step without a solution) d is held. The C
    controller does the same sums in the same order."""

    def __init__(self, gain: float):
        self.gain = gain
        self.reset()

    def reset(self) -> None:
        self.d = 0.0

    def update(self, y: float, y_predicted: float) -> float:
        """d after the measurement y, predicted y_predicted (NaN: none) at the previous sample."""
        if self.gain != 0.0 and math.isfinite(y_predicted):
            self.d = self.d + self.gain * ((y - y_predicted) - self.d)
        return self.d


class SampledMPC:
    """The controller as it runs on the stand: called at any fast rate, it averages the
    measured torque over each sample period, decides a command at each sample instant
    and holds it, learning fast or slowly by the LearningSchedule.

    Rejected measurements: a fast sample that is not finite, or finite but outside
    [y_plausible_min, y_plausible_max], is left out of its period's mean, so it never
    reaches the memory; if none of the period is left, the last good sample is held.
    The MPC goes on with that sample (a mean of good values is a measurement; a held one
    is used for at most HOLD_SAMPLES periods in a row, and the learning schedule and the
    disturbance estimate skip it), and `status` says that values were rejected
    (INPUT_NOT_FINITE, or INPUT_IMPLAUSIBLE if every rejected value was finite; either
    takes precedence over the MPC's own status). The command ramps to zero, with that
    status, once more than HOLD_SAMPLES periods in a row had no good value (a sensor
    outage: the MPC would be blind), or at a sample whose reference is not finite or
    outside the same range; it resumes with what it had learnt at the next good sample.
    Ramping at every rejected value instead, as before, let one 10 ms glitch change the
    commands by up to 40 N (two ramp steps) and the repetitive MPC repeated the dip from
    period to period (and restarting the learning schedule there made the clean run
    settle and the glitched one not: 39 N apart ten seconds later)."""

    def __init__(self, model: WindowModel, settings: MpcSettings = MpcSettings(), t0: float = 0.0):
        self.mpc = SurrogateMPC(model, settings)
        self.history = WindowHistory(model, settings.memory_smoothing)
        self.schedule = LearningSchedule(model.window.period, settings.settle_ratio)
        self.disturbance = DisturbanceEstimate(settings.disturbance_gain)
        self.clock = SampleClock(model.dt, t0)
        self._sum, self._count = 0.0, 0
        self._rejected = MpcStatus.OK   # why a fast sample of this period was rejected (OK: none was)
        self._last_good = 0.0           # the memory's newest sample (the last measured one, or held)
        self._held = HOLD_SAMPLES       # periods in a row without a good value (no good value yet: as many
                                        # as may be held, so that the first such period ramps)
        self._flag = MpcStatus.OK       # the rejection status of the last sample instant
        self._plausible = (settings.y_plausible_min, settings.y_plausible_max)
        self.command = 0.0

    @property
    def status(self) -> MpcStatus:
        return self._flag or self.mpc.status

    @property
    def settled(self) -> bool:
        return self.schedule.settled

    def step(self, t: float, y: float, r: float) -> float:
        """Feed the measurement at time t; returns the command to apply from t on."""
        lo, hi = self._plausible
        if not math.isfinite(y):
            self._rejected = MpcStatus.INPUT_NOT_FINITE
        elif lo <= y <= hi:
            self._sum += y
            self._count += 1
        elif not self._rejected:
            self._rejected = MpcStatus.INPUT_IMPLAUSIBLE
        if not self.clock.due(t):
            return self.command
        if self._count:
            mean, self._held = self._sum / self._count, 0
        else:
            mean, self._held = self._last_good, min(self._held + 1, HOLD_SAMPLES + 1)
        reference = (MpcStatus.INPUT_NOT_FINITE if not math.isfinite(r) else
                     MpcStatus.OK if lo <= r <= hi else MpcStatus.INPUT_IMPLAUSIBLE)
        flag = (MpcStatus.INPUT_NOT_FINITE if MpcStatus.INPUT_NOT_FINITE in (self._rejected, reference)
                else self._rejected or reference)
        self._sum, self._count, self._rejected = 0.0, 0, MpcStatus.OK
        self._last_good, self._flag = mean, flag
        self.history.push_output(mean)
        x = None if reference or self._held > HOLD_SAMPLES else self.history.state()
        if reference or self._held > HOLD_SAMPLES:   # no reference, or no measurement for too long
            u = self.mpc._ramp_down(flag)
        elif x is None:
            u = self.mpc.warm_up(mean, r)
        else:
            if self._held:   # a held sample is no measurement: neither learnt from nor estimated on
                d = self.disturbance.d
            else:
                self.mpc.set_settled(self.schedule.update(mean - r))
                d = self.disturbance.update(mean, self.mpc.y_next)
            u = self.mpc.step(x, r, d, self.mpc.model.phase_at(t) if self.mpc.phased else None)
        self.history.push_command(u)
        self.command = u
        return u


def best_constant_reference(m1_unsupported: np.ndarray, gain: float, F_cap: float) -> float:
    """The constant shoulder torque the support can hold best, from the unsupported
    task's torque over whole cycles. The support lowers M1 by gain * F, F in [0, F_cap]:
    every level in [max M1 - gain F_cap, min M1] can be held exactly; we take the
    middle of that interval (the most margin to both force limits). If the interval
    is empty, the level that minimises the standard deviation of what remains."""
    m = np.asarray(m1_unsupported, float)
    lo, hi = m.max() - gain * F_cap, m.min()
    if lo <= hi:
        return 0.5 * (lo + hi)
    grid = np.linspace(hi - 1.0, lo + 1.0, 2001)
    resid = [np.std(m - gain * np.clip((m - c) / gain, 0.0, F_cap)) for c in grid]
    return float(grid[int(np.argmin(resid))])
