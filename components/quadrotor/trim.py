"""Trim under a rotor efficiency loss: which faults a bounded controller can hold.

Rotor ``k`` delivering ``eta`` times its command (the mixer's fault model) and
hover with zero delivered torque: the delivered thrusts solve ``M T_d = [m g,
0, 0, 0]`` with the invertible mixer matrix M of eqs. (6)-(9), so each is
``m g / 4``, uniquely. The commands are then ``T_c = T_d / eta`` on rotor k
and ``T_d`` elsewhere, and the wrench the controller has to command is
``M T_c = [m g / 4 (3 + 1/eta), (m g / 4)(1/eta - 1) M[1:, k]]``. A trim
inside the hard bounds exists when every commanded torque is within its
bound, the commanded total thrust within the position layer's range and the
faulty rotor's command at most ``t_max``. Each condition is monotone in
``1/eta``, so the most severe survivable loss is a closed form per condition.
"""

from __future__ import annotations

import numpy as np
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.validate import as_array

from .plant import QuadrotorParams, hover_thrust, mixer_matrix

__all__ = ["fault_limits", "fault_trim_limit", "trim_commands"]


def trim_commands(params: QuadrotorParams, rotor: int, eta: float) -> tuple[float, np.ndarray,
                                                                            np.ndarray]:
    """The commanded ``(f_t, torque (3,), thrusts (4,))`` that hover with rotor
    ``rotor`` at efficiency ``eta`` in (0, 1]."""
    if rotor not in (0, 1, 2, 3):
        raise ParameterError(f"`rotor` must be 0, 1, 2 or 3; got {rotor!r}.")
    if not 0.0 < float(eta) <= 1.0:
        raise ParameterError(f"`eta` must be in (0, 1]; got {eta!r}.")
    T = np.full(4, hover_thrust(params) / 4.0)
    T[rotor] /= eta
    w = mixer_matrix(params) @ T
    return float(w[0]), w[1:], T


def fault_trim_limit(params: QuadrotorParams, torque_bounds, thrust_range=(0.5, 1.2)
                     ) -> list[dict]:
    """The smallest efficiency ``eta`` per rotor for which a hover trim exists
    inside the hard bounds, and the condition that sets it.

    Parameters
    ----------
    params : QuadrotorParams
    torque_bounds : array (3,)
        The controller's symmetric torque bounds.
    thrust_range : (lo, hi)
        The total thrust range of the position layer, in multiples of hover thrust.

    Returns
    -------
    list of dict, one per rotor
        ``rotor``, ``eta_min``, ``binding`` (which bound sets it: ``tau1``,
        ``tau2``, ``tau3``, ``thrust`` or ``t_max``) and the limit of each
        condition in ``limits``.
    """
    tb = as_array("torque_bounds", torque_bounds, (3,))
    if np.any(tb <= 0):
        raise ParameterError(f"`torque_bounds` must be > 0; got {tb.tolist()}.")
    q = hover_thrust(params) / 4.0
    M = mixer_matrix(params)
    out = []
    for k in range(4):
        limits = {}
        # (m g / 4)(1/eta - 1) |M[j, k]| <= tau_j  <=>  eta >= 1 / (1 + tau_j / (q |M[j, k]|))
        for j in range(3):
            a = abs(M[j + 1, k])
            limits[f"tau{j + 1}"] = 0.0 if a == 0 else 1.0 / (1.0 + tb[j] / (q * a))
        # q (3 + 1/eta) <= hi * m g = 4 q hi  <=>  eta >= 1 / (4 hi - 3)
        hi = float(thrust_range[1])
        limits["thrust"] = 1.0 / (4.0 * hi - 3.0) if 4.0 * hi > 3.0 else 1.0
        limits["t_max"] = q / params.t_max  # the faulty rotor's command q / eta <= t_max
        binding = max(limits, key=lambda name: limits[name])
        out.append({"rotor": k, "eta_min": float(limits[binding]), "binding": binding,
                    "limits": {n: float(v) for n, v in limits.items()}})
    return out


def fault_limits(params: QuadrotorParams, torque_bounds, tube_margin=None,
                 thrust_range=(0.5, 1.2)) -> list[dict]:
    """The three efficiency limits per rotor (DESIGN D22): below each, no hover trim
    exists within the corresponding constraint set.

    ``physical``
        The rotors' own limits with a fault-aware allocation: the delivered thrusts
        of hover are unique (``m g / 4`` each), so the faulty rotor must be commanded
        ``m g / (4 eta) <= t_max``: ``eta >= m g / (4 t_max)``.
    ``box``
        The controllers' torque box ``torque_bounds`` (D16) with the plain mixer, which
        leaves the fault to the controller: :func:`fault_trim_limit`.
    ``tightened``
        The tube's nominal bounds ``torque_bounds - tube_margin`` (U minus K Z) with the
        plain mixer: the trim of the old offset-free tube, whose nominal input had to
        cancel the fault inside them (None without ``tube_margin``).

    Returns
    -------
    list of dict, one per rotor: ``rotor``, ``physical``, ``box``, ``tightened``.
    """
    box = fault_trim_limit(params, torque_bounds, thrust_range)
    tight = None if tube_margin is None else fault_trim_limit(
        params, np.asarray(torque_bounds, dtype=float) - as_array("tube_margin", tube_margin,
                                                                  (3,)), thrust_range)
    phys = hover_thrust(params) / (4.0 * params.t_max)
    return [{"rotor": k, "physical": float(phys), "box": box[k]["eta_min"],
             "tightened": None if tight is None else tight[k]["eta_min"]} for k in range(4)]
