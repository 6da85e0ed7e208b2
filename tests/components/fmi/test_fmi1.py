"""FMI 1.0 co-simulation FMUs (our crane, stopper and types models built for FMI 1.0
from C, fmus/common/fmi1.c) through fmpy's FMI 1.0 classes, with the block interface
of FMI 2.0 and 3.0."""

from __future__ import annotations

import numpy as np
import pytest
from hycosim.automaton import Diagram, Master, ParameterError
from hycosim.components.fmi import FMUBlock


@pytest.fixture(scope="module")
def fmi1(fmu_model):
    return {n: fmu_model(n, 1) for n in ("crane", "stopper", "types")}


def test_fmi1_cs_matches_fmpy_simulate_fmu_at_the_same_step(fmi1):
    from fmpy import simulate_fmu

    b = FMUBlock("crane", fmi1["crane"], parameters={"spring.k": 3.0})
    assert b.fmi == 1 and b.outputs == {"body.x": 1, "body.v": 1, "sensor.y[1]": 1,
                                        "sensor.y[2]": 1}
    tr = Master(Diagram([b]), 1e-3).run(1.0)
    want = simulate_fmu(str(fmi1["crane"]), stop_time=1.0, step_size=1e-3,
                        output_interval=1e-3, start_values={"spring.k": 3.0},
                        output=["body.x", "sensor.y[1]"])
    assert len(want) == len(tr.t)
    for name in ("body.x", "sensor.y[1]"):
        assert np.max(np.abs(tr[f"crane.{name}"][:, 0] - want[name])) == 0.0
    # the start value matters: the test can fail
    other = simulate_fmu(str(fmi1["crane"]), stop_time=1.0, step_size=1e-3,
                         output_interval=1e-3, output=["body.x"])
    assert np.max(np.abs(tr["crane.body.x"][:, 0] - other["body.x"])) > 1e-3


def test_fmi1_termination_ends_the_trace_at_its_time(fmi1):
    b = FMUBlock("clock", fmi1["stopper"], parameters={"stop_time": 0.45})
    tr = Master(Diagram([b]), 0.1).run(2.0)
    assert tr.meta["end"]["t"] == 0.45 and "stop_time 0.45 reached" in tr.meta["end"]["reason"]
    assert np.allclose(tr.t, [0.0, 0.1, 0.2, 0.3, 0.4, 0.45])
    assert tr["clock.x"][:, 0].tolist() == tr.t.tolist()


def test_fmi1_types_strings_and_what_fmi1_cannot_do(fmi1):
    b = FMUBlock("t", fmi1["types"], parameters={"p_String": "set before init",
                                                 "p_Boolean": False})
    assert set(b.inputs) == {"u_Float64", "u_Int32", "u_Boolean", "u_String"}
    d = Diagram([b])
    d.set_input("t.u_Int32", [-7])
    d.set_input("t.u_Boolean", [1])
    d.set_input("t.u_String", ["a string port"])
    tr = Master(d, 0.1).run(0.2)
    assert tr["t.y_Int32"][:, 0].tolist() == [-7.0] * 3
    assert tr["t.y_String"].dtype == object
    assert tr["t.y_String"][:, 0].tolist() == ["a string port"] * 3
    assert tr["t.q_String"][:, 0].tolist() == ["set before init"] * 3
    assert tr["t.y_Boolean"][:, 0].tolist() == [1.0] * 3 and tr["t.q_Boolean"][0, 0] == 0.0
    b.initialize(0.0)
    assert b.get_value("q_String") == "set before init"
    b.set_value("u_String", "héllo")
    assert b.get_value("y_String") == "héllo"
    with pytest.raises(NotImplementedError, match="FMI 1.0 has no FMU state"):
        b.get_state()
    b.close()
    assert not b.supports_rollback
    with pytest.raises(ParameterError, match="can neither roll back"):
        Master(Diagram([FMUBlock("c", fmi1["crane"])]), 0.1, event_location=True)
