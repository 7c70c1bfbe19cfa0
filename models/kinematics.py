"""Planar kinematics of the two-segment arm (scalar math: it runs in every FMU step).

Segment direction e(phi) = (sin phi, -cos phi) points from the proximal to the
distal joint; its normal n(phi) = de/dphi = (cos phi, sin phi) is the direction
a positive torque pushes the distal end.
"""
from __future__ import annotations

import math
from typing import NamedTuple


class ArmPoints(NamedTuple):
    x_elbow: float
    z_elbow: float
    x_hand: float
    z_hand: float


def direction(phi: float) -> tuple[float, float]:
    return math.sin(phi), -math.cos(phi)


def normal(phi: float) -> tuple[float, float]:
    return math.cos(phi), math.sin(phi)


def forward(phi1: float, phi2: float, l1: float, l2: float) -> ArmPoints:
    """Elbow and hand positions relative to the shoulder."""
    xe, ze = l1 * math.sin(phi1), -l1 * math.cos(phi1)
    return ArmPoints(xe, ze, xe + l2 * math.sin(phi2), ze - l2 * math.cos(phi2))


def point_on_upper_arm(phi1: float, dphi1: float, a: float) -> tuple[float, float, float, float]:
    """Position (x, z) and velocity (vx, vz) of the point at distance a from the shoulder."""
    s, c = math.sin(phi1), math.cos(phi1)
    return a * s, -a * c, a * dphi1 * c, a * dphi1 * s


def segment_angle(dx: float, dz: float) -> float:
    """Absolute angle, from the downward vertical, of the vector (dx, dz); in (-pi, pi]."""
    return math.atan2(dx, -dz)


def unwrap(angle: float, previous: float) -> float:
    """The representative of `angle` (mod 2 pi) closest to `previous`: keeps angles continuous."""
    return angle + 2.0 * math.pi * round((previous - angle) / (2.0 * math.pi))


def inverse(x: float, z: float, l1: float, l2: float, flexion_sign: float = 1.0) -> tuple[float, float]:
    """Segment angles (phi1, phi2) that put the hand at (x, z).

    flexion_sign = +1 picks the solution with positive elbow flexion
    theta = phi2 - phi1 (the human-like one). Raises ValueError out of reach.
    """
    r2 = x * x + z * z
    c = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not -1.0 <= c <= 1.0:
        raise ValueError(f"hand position ({x:.3f}, {z:.3f}) m is out of reach of l1+l2={l1 + l2:.3f} m")
    theta = flexion_sign * math.acos(c)
    phi_hand = segment_angle(x, z)
    # angle at the shoulder between the hand direction and the upper arm
    beta = math.atan2(l2 * math.sin(theta), l1 + l2 * math.cos(theta))
    phi1 = phi_hand - beta
    return phi1, phi1 + theta
