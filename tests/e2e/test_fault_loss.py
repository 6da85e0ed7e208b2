"""Two kinds of loss (issue 24): a vehicle that loses control and an agent that leaves
its slot while flying well are reported apart, with their own exit codes."""

from __future__ import annotations

import json

import numpy as np
from hycosim.studies.cli import main
from hycosim.studies.run import EXIT_CODES


def test_a_slow_1024_ring_is_a_formation_loss_not_a_vehicle_loss(tmp_path, capsys):
    """1024 agents on a ring graph with one leader: information reaches the far agents
    slowly, so they drift from their slots while the leader turns (a 10 s circle), yet
    every vehicle flies level. With ``formation.slot_error_limit = 1`` m the run is a
    formation loss (exit 5), not a lost vehicle (exit 3). 2 s of flight (~5 s here)."""
    n = 1024
    a = 2 * np.pi * np.arange(n) / n
    offsets = [[float(60 * np.cos(v) - 60), float(60 * np.sin(v)), 0.0] for v in a]
    sc = tmp_path / "ring.toml"
    sc.write_text(f'name = "ring1024"\nduration = 2.0\n[formation]\nagents = {n}\n'
                  f'topology = "ring"\nleaders = [0]\nslot_error_limit = 1.0\n'
                  f'offsets = {offsets}\n[reference]\nperiod = 10.0\n'
                  f'[controller]\nkind = "mpc"\n')
    out = tmp_path / "out"
    rc = main(["run", str(sc), "--out", str(out), "--no-figures"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == EXIT_CODES["lost-formation"] == 5
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "lost-formation" and s["loss"]["vehicle"] == []
    lost = s["loss"]["formation"]
    assert len(lost) > n // 2 and {c["threshold"] for c in lost} == {1.0}
    assert all(0.0 < c["t"] <= 2.0 and c["reason"].startswith("distance from slot")
               for c in lost)
    # the leader and its neighbours keep their slots; every vehicle stays level
    assert {0, 1, n - 1}.isdisjoint(c["agent"] for c in lost)
    assert max(s["metrics"]["rms_attitude_error_rad"]) < 0.05
    assert err[-1].startswith("hycosim run: left the formation: agent ")
    assert err[-1].endswith(f"and {len(lost) - 5} more (summary.json: loss.formation)")


def test_a_vehicle_loss_exits_3_and_names_its_kind(tmp_path, capsys):
    """paper-fault (eta = 0.7 on a rotor, below the box limit 0.714) loses the yaw of agent
    1: a vehicle loss, exit 3, with its threshold."""
    out = tmp_path / "out"
    rc = main(["run", "paper-fault", "--duration", "15", "--out", str(out), "--no-figures"])
    capsys.readouterr()
    s = json.loads((out / "summary.json").read_text())
    assert rc == EXIT_CODES["lost-control"] == 3 and s["status"] == "lost-control"
    (v,) = s["loss"]["vehicle"]
    assert v["agent"] == 1 and v["unit"] == "rad" and v["threshold"] == np.radians(20.0)
    assert v["reason"].startswith("attitude error (yaw)")
