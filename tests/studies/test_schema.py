"""studies/schema.py: the one ``--set`` parser (scenario keys and an SSP's start values
read by the same rules) and automaton/jsonsafe.py, the one JSON sanitiser."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.automaton.jsonsafe import finite, json_default
from hycosim.studies.scenario import parse_set
from hycosim.studies.schema import parse_assignments
from hycosim.studies.ssp_cli import parse_set as ssp_set


def test_both_set_options_read_values_by_the_same_rules():
    items = ["a.i=2", "a.f=0.5", "a.b=true", "a.l=[1, 2.5]", "a.s=x=y", 'a.q="3"', "a.t= text "]
    want = {"a.i": 2, "a.f": 0.5, "a.b": True, "a.l": [1, 2.5], "a.s": "x=y", "a.q": "3",
            "a.t": "text"}
    assert parse_set(items) == ssp_set(items) == parse_assignments(items) == want
    assert parse_set(["seed=1", "seed=2"]) == {"seed": 2}  # the last wins


@pytest.mark.parametrize("text", ["nan", "inf", "-inf", "+nan", "[1.0, inf]", "{a = nan}"])
def test_non_finite_numbers_are_refused_with_the_key_named(text):
    for parse in (parse_set, ssp_set):
        with pytest.raises(ParameterError, match=rf"`--set` a.k: a number must be finite; got "
                                                 rf"'{re.escape(text)}'"):
            parse([f"a.k={text}"])


def test_malformed_items_name_the_form():
    for bad in ("a.k", "=1", " =1"):
        with pytest.raises(ParameterError, match=r"`--set` must be KEY=VALUE \(e.g. "
                                                 r"controller.hybrid.eps=0.001\)"):
            parse_set([bad])
    for bad in ("k=1", ".k=1", "a.=1"):
        with pytest.raises(ParameterError, match=r"`--set` must be COMPONENT.VARIABLE=VALUE "
                                                 rf"\(e.g. plant.k=2\); got '{bad}'"):
            ssp_set([bad])
    with pytest.raises(ParameterError, match=r"`--opt` must be"):
        parse_set(["x"], option="--opt")


def test_the_sanitiser_makes_numpy_plain_and_non_finite_numbers_null():
    data = {"a": np.float64(1.5), "b": [np.nan, np.inf, 2], "c": np.array([1.0, np.nan]),
            "d": (np.int64(3), "s"), "e": None}
    out = finite(data)
    assert out == {"a": 1.5, "b": [None, None, 2], "c": [1.0, None], "d": [3, "s"],
                   "e": None}
    assert type(out["a"]) is float and type(out["d"][0]) is int
    assert json.dumps(np.arange(3), default=json_default) == "[0, 1, 2]"
    assert json.dumps({"x": np.float32(0.5)}, default=json_default) == '{"x": 0.5}'
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        json.dumps(object(), default=json_default)
