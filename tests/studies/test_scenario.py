"""Scenario files: keys listed with docs, defaults, rules naming key, range and value, the
output section, recording keys, offsets, and the keys of the switching laws."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import hycosim.studies.scenario as S
import pytest
from hycosim.automaton import ParameterError
from hycosim.studies.cli import main
from hycosim.studies.scenario import (
    DEFAULTS,
    Output,
    Scenario,
    dump_scenario,
    load_scenario,
    plain,
    run_identity,
    scenario_keys,
)


def test_scenario_errors_name_the_key(tmp_path):
    from hycosim.studies.scenario import load_scenario

    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\nNpp = 3\n")
    with pytest.raises(ParameterError, match=r"unknown scenario key `controller.Npp`.*did you "
                                             r"mean 'mpc.Np'"):
        load_scenario(bad)
    bad.write_text("[controller.mpc]\nNc = 30\n")
    with pytest.raises(ParameterError, match=r"`controller.mpc.Nc` must be <= `controller.mpc.Np` "
                                             r"= 20"):
        load_scenario(bad)
    bad.write_text("duration = 'long'\n")
    with pytest.raises(ParameterError, match=r"`duration` must be of type float; got 'long'"):
        load_scenario(bad)
    bad.write_text("duration = -1\n")
    with pytest.raises(ParameterError, match=r"`duration` must be > 0; got -1"):
        load_scenario(bad)
    bad.write_text("[formation]\ntopology = 'line'\nleaders = [3]\nagents = 4\n"
                   "[[fault]]\nagent = 0\n")
    load_scenario(bad)  # a line with the leader at the end is fine
    split = tmp_path / "split.csv"
    split.write_text("0,1,0,0\n1,0,0,0\n0,0,0,1\n0,0,1,0\n")
    bad.write_text(f"[formation]\ntopology = '{split}'\n")
    with pytest.raises(ParameterError, match=r"`formation.topology`: .*no leader reaches "
                                             r"agent\(s\) \[2, 3\]"):
        load_scenario(bad)
    with pytest.raises(ParameterError, match=r"neither a built-in scenario .*nor an existing "
                                             r"file"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(ParameterError, match=r"neither a built-in scenario .*did you mean "
                                             r"'paper-noise'"):
        load_scenario("paper-nose")


def _flat_keys(d: dict, prefix: str = "") -> set[str]:
    out = set()
    for k, v in d.items():
        if isinstance(v, dict) and f"{prefix}{k}" not in S.TABLE_KEYS:
            out |= _flat_keys(v, f"{prefix}{k}.")
        elif k != "fault":
            out.add(prefix + k)
    return out


def test_every_key_is_listed_with_a_doc_and_the_module_docs_are_generated():
    listed = {k for k, *_ in scenario_keys()}
    assert listed - {f"fault[i].{k}" for k in ("agent", "rotor", "eta", "t_start")} == \
        _flat_keys(DEFAULTS)
    assert len(listed) > 70
    for key, _, default, _, doc in scenario_keys():
        assert doc.strip(), key
        assert f"``{key}`` = ``{default!r}``" in S.__doc__, key
    rows = {k: (u, r) for k, u, _, r, _ in scenario_keys()}
    assert rows["controller.hybrid.eps"] == ("rad", "> 0")
    assert rows["reference.kind"] == ("", "one of ('circle', 'hover')")
    assert rows["disturbance.noise_sigma"] == ("rad/s^2", ">= 0, have 3 numbers")


def test_the_defaults_are_the_schema_and_a_loaded_scenario_is_frozen():
    assert DEFAULTS == plain(Scenario())
    assert DEFAULTS["controller"]["hybrid"]["eps"] == Scenario().controller.hybrid.eps \
        == Scenario().controller["hybrid"].eps == 0.0007
    assert Scenario().controller.pid_attitude is Scenario().controller.tables["pid-attitude"] \
        or Scenario().controller.pid_attitude == Scenario().controller["pid-attitude"]
    assert S.TABLE_KEYS == ("plant.fmu_parameters",)
    sc = load_scenario("paper-noise")
    assert isinstance(sc.disturbance.noise_sigma, tuple)
    assert isinstance(sc.formation.offsets[1], tuple)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.controller.hybrid.eps = 1.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.seed = 2  # type: ignore[misc]
    assert dataclasses.replace(sc, seed=2).seed == 2 and sc.seed == 1


@pytest.mark.parametrize("over,match", [
    ({"reference.kind": "circel"},
     r"`reference.kind` must be one of \('circle', 'hover'\); got 'circel' \(did you mean "
     r"'circle'\?\)"),
    ({"controller.estimator_gain": 1.5}, r"`controller.estimator_gain` must be in \(0, 1\]; "
                                         r"got 1.5\."),
    ({"controller.du_max": [0.3, 0.0, 0.1]}, r"`controller.du_max` must be 3 numbers > 0; got "
                                             r"\[0.3, 0.0, 0.1\]\."),
    ({"disturbance.constant": [1.0, 2.0]}, r"`disturbance.constant` must have 3 numbers; got "
                                           r"\[1.0, 2.0\]\."),
    ({"output.record_every": 0}, r"`output.record_every` must be >= 1; got 0\."),
    ({"output.dtype": "float16"}, r"`output.dtype` must be one of \('float64', 'float32'\); "
                                  r"got 'float16'"),
    ({"output.every": 2}, r"unknown scenario key `output.every`; allowed here: dtype, "
                          r"record_every\."),
    ({"outpt.dtype": "float32"}, r"unknown scenario key `outpt` \(did you mean 'output'\?\)"),
])
def test_rules_name_the_key_the_range_and_the_value(over, match):
    with pytest.raises(ParameterError, match=match):
        load_scenario("paper-noise", over)


def test_the_output_section_dumps_loads_and_counts_in_a_run_key_only_when_set(tmp_path):
    sc = load_scenario("paper-noise", {"output.record_every": 3, "output.dtype": "float32"})
    assert sc.output == Output(record_every=3, dtype="float32")
    (tmp_path / "s.toml").write_text(dump_scenario(sc))
    back = load_scenario(tmp_path / "s.toml")
    assert dataclasses.replace(back, source="") == dataclasses.replace(sc, source="")
    default = load_scenario("paper-noise")
    assert "output" not in run_identity(default)  # the run keys from before [output] hold
    assert "[output]" not in dump_scenario(default)  # older versions read the run folder
    assert "[output]" in dump_scenario(sc)
    assert run_identity(sc)["output"] == {"record_every": 3, "dtype": "float32"}
    ident = run_identity(default)
    assert not {"name", "seed", "source"} & set(ident)
    assert ident == {k: v for k, v in plain(default).items()
                     if k not in ("name", "seed", "output")}


def _run(tmp_path: Path, name: str, *flags: str) -> tuple[dict, str]:
    out = tmp_path / name
    assert main(["run", str(tmp_path / "rec.toml"), "--no-figures", "--out", str(out),
                 *flags]) == 0
    return json.loads((out / "summary.json").read_text()), (out / "scenario.toml").read_text()


def test_the_recording_keys_reach_the_run_and_the_flags_override_them(tmp_path, capsys):
    (tmp_path / "rec.toml").write_text('duration = 0.2\n[output]\nrecord_every = 3\n'
                                       'dtype = "float32"\n')
    summary, toml = _run(tmp_path, "file")
    assert (summary["recording"]["every"], summary["recording"]["dtype"]) == (3, "float32")
    assert "record_every = 3" in toml
    summary, toml = _run(tmp_path, "flag", "--record-every", "2")
    assert (summary["recording"]["every"], summary["recording"]["dtype"]) == (2, "float32")
    assert "record_every = 2" in toml  # the run folder's scenario.toml says what ran
    (tmp_path / "rec.toml").write_text("duration = 0.2\n")
    summary, _ = _run(tmp_path, "plain", "--float32")
    assert (summary["recording"]["every"], summary["recording"]["dtype"]) == (1, "float32")
    capsys.readouterr()


def _ring(tmp_path: Path, n: int, offsets: list) -> Path:
    path = tmp_path / "ring.toml"
    path.write_text(f'duration = 1.0\n[formation]\nagents = {n}\ntopology = "ring"\n'
                    f'leaders = [0]\noffsets = {json.dumps(offsets)}\n')
    return path


def test_large_offsets_take_the_vectorised_path_with_the_same_result_and_messages(tmp_path):
    n = 64
    offsets = [[-1.5 * (i // 8), 1.5 * (i % 8), 0] for i in range(n)]  # ints among floats
    sc = load_scenario(_ring(tmp_path, n, offsets))
    assert sc.formation.offsets == tuple(tuple(float(x) for x in row) for row in offsets)
    assert all(type(x) is float for row in sc.formation.offsets for x in row)
    assert S._numbers(offsets) == S._typed("o", [[0.0]], offsets)  # both paths agree
    bad = [row[:] for row in offsets]
    bad[17][1] = True
    with pytest.raises(ParameterError, match=r"`formation.offsets\[17\]\[1\]` must be of type "
                                             r"float; got True"):
        load_scenario(_ring(tmp_path, n, bad))
    bad[17][1] = "x"
    with pytest.raises(ParameterError, match=r"`formation.offsets\[17\]\[1\]` must be of type "
                                             r"float; got 'x'"):
        load_scenario(_ring(tmp_path, n, bad))
    ragged = [row[:] for row in offsets]
    ragged[5] = [1.0, 2.0]
    with pytest.raises(ParameterError, match=r"`formation.offsets` must be 64 rows of 3 numbers"):
        load_scenario(_ring(tmp_path, n, ragged))
    path = _ring(tmp_path, n, offsets)
    path.write_text(path.read_text().replace("[-1.5, 1.5, 0]", "[-1.5, 1.5, nan]", 1))
    with pytest.raises(ParameterError, match=r"`formation.offsets\[9\]\[2\]` must be a finite "
                                             r"number; got nan"):
        load_scenario(path)


def test_one_toml_reader_keeps_each_callers_words(tmp_path):
    path = tmp_path / "x.toml"
    path.write_bytes(b'a = "\xe9"\n')
    with pytest.raises(ParameterError, match=r"^`spec` file .* byte 5 is 0xe9\.$"):
        S.read_toml(path, "`spec` file", hex_byte=True)
    with pytest.raises(ParameterError, match=r"^`scenario` file .* byte 5 is b'\\xe9'\.$"):
        S.read_toml(path, "`scenario` file")
    path.write_text("a = \n")
    with pytest.raises(ParameterError, match=r"^`spec` file .* is not valid TOML: "):
        S.read_toml(path, "`spec` file")


def test_scenario_keys_of_the_laws_and_the_bursts():
    from hycosim.studies.scenario import load_scenario

    sc = load_scenario("paper-bursts")
    assert sc.disturbance.burst_period == 5.0
    with pytest.raises(ParameterError, match=r"`controller.hybrid.switch_level` is the tube's time "
                                             r"share .* must be in \(0, 1\]; got 2.0"):
        load_scenario("paper-noise", {"controller.hybrid.switching": "random",
                                      "controller.hybrid.switch_level": 2.0})
    with pytest.raises(ParameterError, match=r"`disturbance.burst_on` must be in \(0, "
                                             r"burst_period = 5.0\]; got 6.0"):
        load_scenario("paper-noise", {"disturbance.burst_period": 5.0,
                                      "disturbance.burst_on": 6.0})
    with pytest.raises(ParameterError, match=r"`controller.hybrid.switching` must be one of"):
        load_scenario("paper-noise", {"controller.hybrid.switching": "coin"})
