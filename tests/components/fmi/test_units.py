"""Unit conversions of FMU variables (components.fmi.units): exact factors and offsets
from SI base-unit definitions, refusals between different dimensions."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hycosim.automaton import ParameterError
from hycosim.components.fmi.units import (
    KNOWN_UNITS,
    UnitDef,
    fmu_unit_definitions,
    normalize,
    unit_conversion,
)


@pytest.mark.parametrize("declared,expected,scale,offset", [
    ("deg", "rad", math.pi / 180, 0.0), ("rad", "deg", 180 / math.pi, 0.0),
    ("deg/s", "rad/s", math.pi / 180, 0.0), ("km/h", "m/s", 1 / 3.6, 0.0),
    ("m.s-2", "m/s^2", 1.0, 0.0), ("kN", "N", 1e3, 0.0), ("rpm", "rad/s", math.pi / 30, 0.0),
])
def test_known_units_convert_by_their_factors(declared, expected, scale, offset):
    s, o = unit_conversion(declared, expected)
    assert s == pytest.approx(scale, rel=1e-15) and o == offset


def test_an_fmus_base_units_with_offsets_convert_both_ways_to_round_off():
    """degC and degF defined as FMI BaseUnits (K = 1, factor, offset): 100 degC is
    373.15 K and 212 degF, and back."""
    md = SimpleNamespace(unitDefinitions=[
        SimpleNamespace(name="degC", baseUnit=SimpleNamespace(
            kg=0, m=0, s=0, A=0, K=1, mol=0, cd=0, rad=0, factor=1.0, offset=273.15)),
        SimpleNamespace(name="degF", baseUnit=SimpleNamespace(
            kg=0, m=0, s=0, A=0, K=1, mol=0, cd=0, rad=0, factor=5 / 9, offset=255.3722222222)),
        SimpleNamespace(name="bare", baseUnit=None)])
    defs = fmu_unit_definitions(md)
    assert set(defs) == {"degC", "degF"} and defs["degC"] == UnitDef((0, 0, 0, 0, 1, 0, 0, 0),
                                                                    1.0, 273.15)
    s, o = unit_conversion("degC", "K", defs)
    assert s * 100.0 + o == pytest.approx(373.15, abs=1e-12)
    s, o = unit_conversion("degC", "degF", defs)  # through K: both the FMU's
    assert s * 100.0 + o == pytest.approx(212.0, abs=1e-6)
    s, o = unit_conversion("K", "degC", defs)
    assert s * 373.15 + o == pytest.approx(100.0, abs=1e-12)


def test_different_dimensions_and_unknown_units_are_refused():
    with pytest.raises(ParameterError, match=r"^'m' is m and 'rad' is rad: no conversion"):
        unit_conversion("m", "rad")
    with pytest.raises(ParameterError, match=r"^'N' is kg m s-2 and 'N.m' is kg m2 s-2"):
        unit_conversion("N", "N.m")
    with pytest.raises(ParameterError, match=r"^'parsec' has no BaseUnit in the FMU's "
                                             r"UnitDefinitions"):
        unit_conversion("parsec", "m")
    with pytest.raises(ParameterError, match=r"^`expected` must be a unit of"):
        unit_conversion("m", "parsec")


def test_spellings_of_one_unit_need_no_conversion():
    for a, b in (("m/s2", "m/s^2"), ("kg*m^2", "kg.m2"), ("Nm", "N.m"), ("1/s", "rad/s"),
                 ("rad.s-2", "rad/s2"), ("degree", "deg")):
        assert normalize(a) == normalize(b) and unit_conversion(a, b) == (1.0, 0.0)
    # every known unit converts into itself exactly
    for name in KNOWN_UNITS:
        assert unit_conversion(name, name) == (1.0, 0.0)
    assert np.isfinite([u.factor for u in KNOWN_UNITS.values()]).all()
