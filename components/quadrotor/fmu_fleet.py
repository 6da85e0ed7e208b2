"""The formation's plant as N quadrotor FMUs behind the fleet's ports."""

from __future__ import annotations

from typing import Mapping

import numpy as np

from automaton.block import Block
from automaton.exceptions import ParameterError
from automaton.validate import as_array, positive_int

from ..fmi.block import FMUBlock
from .plant import STATE_NAMES, _unmix_matrix

__all__ = ["FMUFleet"]


class FMUFleet(Block):
    """N quadrotor FMUs behind the fleet's ports, so an FMU plant swaps in for
    :class:`~components.quadrotor.plant.QuadrotorFleet`.

    Ports per agent ``i``: inputs ``f_t{i}`` (1), ``torque{i}`` (3), ``noise{i}`` (3),
    ``disturbance{i}`` (3); output ``state{i}`` (12). The commanded wrench is turned
    back into rotor thrusts by the inverse of eqs. (6)-(9) (the mixer upstream has
    already saturated it and applied faults).

    Parameters
    ----------
    path : the FMU.
    n_agents : int
    params : QuadrotorParams (for the inverse mixer and the FMU's parameters, when mapped).
    x0 : (N, 12) initial states.
    thrusts, states : variable names of the 4 rotor thrust inputs and the 12 state outputs.
    noise, disturbance : names of the 3 noise / 3 disturbance inputs, or empty when the FMU
        has none (then those inputs must stay zero).
    initial_states : names of 12 parameters that set the initial state, or empty.
    parameters : extra start values.
    """

    def __init__(self, name: str, path, n_agents: int, params, x0, *,
                 thrusts=("T1", "T2", "T3", "T4"),
                 states=STATE_NAMES,
                 noise=("n1", "n2", "n3"), disturbance=("d1", "d2", "d3"),
                 initial_states=("x0", "y0", "z0", "vx0", "vy0", "vz0", "phi0", "theta0",
                                 "psi0", "dphi0", "dtheta0", "dpsi0"),
                 parameters: Mapping[str, float] | None = None, array_ports: bool = False):
        n = positive_int("n_agents", n_agents)
        self.array_ports = bool(array_ports)
        if self.array_ports:
            ins: dict = {"f_t": (n, 1), "torque": (n, 3), "noise": (n, 3), "disturbance": (n, 3)}
            outs: dict = {"state": (n, 12)}
        else:
            ins = {}
            for i in range(n):
                ins.update({f"f_t{i}": 1, f"torque{i}": 3, f"noise{i}": 3,
                            f"disturbance{i}": 3})
            outs = {f"state{i}": 12 for i in range(n)}
        super().__init__(name, ins, outs)
        x0 = as_array("x0", x0, (n, 12))
        if len(thrusts) != 4 or len(states) != 12:
            raise ParameterError(f"`thrusts` needs 4 names and `states` 12; got {len(thrusts)} "
                                 f"and {len(states)}.")
        mapping = {"thrusts": list(thrusts)}
        if noise:
            mapping["noise"] = list(noise)
        if disturbance:
            mapping["disturbance"] = list(disturbance)
        self.units = []
        for i in range(n):
            start = dict(parameters or {})
            if initial_states:
                start.update(zip(initial_states, x0[i].tolist()))
            elif np.any(x0[i]):
                raise ParameterError("`initial_states` is empty but the agents start away from "
                                     "the origin; map the FMU's initial-state parameters.")
            self.units.append(FMUBlock(f"{name}_{i}", path, inputs=mapping,
                                       outputs={"state": list(states)}, parameters=start))
        self._U = _unmix_matrix(params)
        self._has_noise, self._has_dist = bool(noise), bool(disturbance)
        self.n = n

    def initialize(self, t0: float) -> None:
        for u in self.units:
            u.initialize(t0)

    def _port(self, name: str, i: int) -> np.ndarray:
        return self.u[name][i] if self.array_ports else self.u[f"{name}{i}"]

    def output(self, t: float) -> None:
        for u in self.units:
            u.output(t)
        if self.array_ports:
            self.y["state"] = np.array([u.y["state"] for u in self.units])
        else:
            for i, u in enumerate(self.units):
                self.y[f"state{i}"] = u.y["state"]

    def do_step(self, t: float, h: float) -> None:
        w = np.empty(4)
        for i, unit in enumerate(self.units):
            w[0] = self._port("f_t", i)[0]
            w[1:] = self._port("torque", i)
            unit.u["thrusts"] = self._U @ w
            if self._has_noise:
                unit.u["noise"] = self._port("noise", i)
            if self._has_dist:
                unit.u["disturbance"] = self._port("disturbance", i)
            unit.do_step(t, h)

    @property
    def supports_rollback(self) -> bool:
        return all(u.supports_rollback for u in self.units)

    def get_state(self):
        return [u.get_state() for u in self.units]

    def set_state(self, state) -> None:
        for u, s in zip(self.units, state):
            u.set_state(s)

    def close(self) -> None:
        for u in self.units:
            u.close()
