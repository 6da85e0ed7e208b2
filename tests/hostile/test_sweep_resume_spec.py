"""``hycosim sweep --resume`` with another spec than the one whose runs its folder holds is
refused (before: the two sweeps' rows stood side by side and the tables mixed them); the
same spec with more seeds resumes (issue 35)."""

from __future__ import annotations

from pathlib import Path

import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies import sweep

from tests.helpers import serial_pool as _serial


def _spec(tmp_path: Path, body: str, seeds: str = "[1, 2]") -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(f'base = "paper-noise"\nseeds = {seeds}\n[set]\nduration = 0.2\n{body}')
    return p


def test_resume_with_another_spec_is_refused_and_more_seeds_resume(tmp_path):
    out = tmp_path / "o"
    first = sweep.run_sweep(_spec(tmp_path, '"formation.k2" = 2.0\n'), out, executor=_serial,
                            figures=False, progress=False)
    assert first.complete
    with pytest.raises(ParameterError, match=r"^`--resume`: `--out` '.*' holds a sweep of "
                                             r"another spec \(its set differ\); resume it "
                                             r"with its own spec, start anew with --force, or "
                                             r"choose another --out\.$"):
        sweep.run_sweep(_spec(tmp_path, '"formation.k2" = 3.0\n'), out, executor=_serial,
                        resume=True, figures=False, progress=False)
    more = sweep.run_sweep(_spec(tmp_path, '"formation.k2" = 2.0\n', "[1, 2, 3]"), out,
                           executor=_serial, resume=True, figures=False, progress=False)
    assert more.complete and more.total == 3
    assert [r["seed"] for r in more.rows] == [1, 2, 3]
