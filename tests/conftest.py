"""Shared test set-up: markers by file, and the FMUs the tests build once per session.

Markers (``pytest -m "not slow"`` is the fast subset, see CONTRIBUTING.md):

``slow``
    files whose tests take seconds each: end-to-end studies, real processes, sweeps, FMU
    builds, the browser;
``needs_cc``
    files that build C (our FMUs, the compiled kernels);
``e2e``
    files that run the ``hycosim`` command line or the study end to end.

They are set here by folder (``e2e/``: slow and e2e; ``hostile/``: slow) and otherwise by
the file's path under ``tests/`` without ``.py`` (and for a few single tests by name), so a test
file needs no decorators; a new file that is slow is added to ``SLOW``. A file whose own
markers leave none of its tests selected by ``-m`` is not imported at all (the fast subset
skips reading the slow files, which was a third of its time).
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

#: Folders whose every file carries these markers.
FOLDERS = {"e2e": {"slow", "e2e"}, "hostile": {"slow"}}
SLOW = {"automaton/test_master_safety", "automaton/test_native_step", "automaton/test_subsystem",
        "automaton/test_trace_fleet", "components/control/test_mpc_constraints",
        "components/control/test_mpc_fast_path", "components/control/test_switching_stability",
        "components/control/test_tube_offset_free", "components/fmi/test_block",
        "components/fmi/test_clocks", "components/fmi/test_coverage",
        "components/fmi/test_event_mode", "components/fmi/test_fmu_fast_path",
        "components/fmi/test_intermediate", "components/fmi/test_loading",
        "components/fmi/test_scheduled", "components/fmi/test_ssp", "components/fmi/test_systems",
        "components/formation/test_stability_analysis",
        "components/formation/test_topology_sparse", "components/quadrotor/test_allocation",
        "components/test_kernels", "fmus/test_models", "project/test_docs",
        "project/test_namespace", "project/test_readme", "studies/paper/test_fault",
        "studies/paper/test_study_rerun", "studies/paper/test_tune",
        "studies/paper/test_evaluator",
        "studies/paper/test_tune_regimes", "studies/sweep/test_batched_tunings",
        "studies/test_controller_fmu", "studies/test_fmu_plant", "studies/test_safety",
        "studies/test_simulation_fleet", "studies/test_ssp_cli", "studies/test_stability_report"}
NEEDS_CC = {"automaton/test_native_step", "components/control/test_compiled_bounds",
            "components/fmi/test_block", "components/fmi/test_clocks",
            "components/fmi/test_coverage", "components/fmi/test_event_mode",
            "components/fmi/test_fmi1", "components/fmi/test_fmu_fast_path",
            "components/fmi/test_instance", "components/fmi/test_intermediate",
            "components/fmi/test_loading", "components/fmi/test_ports",
            "components/fmi/test_scheduled", "components/fmi/test_ssp",
            "components/fmi/test_systems", "components/test_kernels", "e2e/test_own_model",
            "e2e/test_runfolder", "fmus/test_models", "hostile/test_fmu_build",
            "hostile/test_isolate_tmp", "hostile/test_kernel_builds", "hostile/test_kernel_cache",
            "hostile/test_model_descriptions", "hostile/test_run", "hostile/test_run_ssp_exit",
            "hostile/test_sweep", "studies/sweep/test_batched_tunings",
            "studies/test_controller_fmu", "studies/test_fmu_plant", "studies/test_ssp_cli"}
#: Single tests in otherwise fast files that take seconds each.
SLOW_TESTS = {"test_mpc_matches_an_independent_qp_on_random_instances",
              "test_multirate_times_are_exact_over_a_million_steps",
              "test_tube_closed_loop_never_leaves_the_hard_bounds",
              "test_k2_zero_is_not_hurwitz", "test_master_locates_guards_on_another_blocks_signal",
              "test_stability_cli_writes_report_and_figures",
              "test_consensus_law_double_integrators_converge_at_a_hs_rate",
              "test_draw_on_the_formation_diagram"}
E2E = {"project/test_docs", "hostile/test_study_signals", "hostile/test_model_hang",
       "hostile/test_run_ssp_exit", "hostile/test_work_limits", "hostile/test_stability_signals",
       "hostile/test_isolate_tmp", "studies/paper/test_study_rerun"}
TESTS = Path(__file__).resolve().parent


def pytest_configure(config):
    # A suite started in the background by a shell without job control (`cmd &`, `nohup`)
    # inherits SIGINT ignored, and so would every process it starts: the tests of Ctrl-C
    # would fail. Python's own handler back, as an interactive start has it.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    for name, text in (("slow", "takes seconds per test (deselect with -m 'not slow')"),
                       ("needs_cc", "builds C: our FMUs or the compiled kernels"),
                       ("e2e", "runs the hycosim command line or the study end to end")):
        config.addinivalue_line("markers", f"{name}: {text}")


def _file_markers(rel: str) -> set[str]:
    """The markers of every test in the file ``rel`` (its path under ``tests/``, no ``.py``)."""
    names = set(FOLDERS.get(rel.split("/", 1)[0], ()))
    return names | {m for m, files in (("slow", SLOW), ("needs_cc", NEEDS_CC), ("e2e", E2E))
                    if rel in files}


def pytest_collection_modifyitems(config, items):
    for item in items:
        rel = item.path.resolve().relative_to(TESTS).with_suffix("").as_posix()
        names = _file_markers(rel)
        if item.originalname in SLOW_TESTS:
            names.add("slow")
        for marker in sorted(names):
            item.add_marker(getattr(pytest.mark, marker))


def _may_select(markexpr: str, fixed: set[str]) -> bool:
    """Whether ``-m markexpr`` can select a test that carries the markers ``fixed`` and maybe
    others (its own decorators, ``SLOW_TESTS``): every assignment of the other names the
    expression asks about is tried."""
    try:
        from _pytest.mark.expression import Expression

        expr = Expression.compile(markexpr)
    except Exception:  # noqa: BLE001 (pytest's own check reports a bad expression)
        return True

    def search(assigned: dict) -> bool:
        asked: list = []

        def match(name, /, **kwargs):
            key = (name, tuple(sorted(kwargs.items())))
            if not kwargs and name in fixed:
                return True
            if key not in assigned:
                asked.append(key)
            return assigned.get(key, False)

        if expr.evaluate(match):
            return True
        return bool(asked) and any(search({**assigned, asked[0]: v}) for v in (False, True))

    return search({})


def pytest_ignore_collect(collection_path, config):
    """Skip importing a test file none of whose tests ``-m`` can select by its markers."""
    markexpr = config.option.markexpr
    if not markexpr or not collection_path.name.startswith("test_") or \
            collection_path.suffix != ".py":
        return None
    try:
        rel = collection_path.resolve().relative_to(TESTS).with_suffix("").as_posix()
    except ValueError:
        return None
    fixed = _file_markers(rel)
    return True if fixed and not _may_select(markexpr, fixed) else None


@pytest.fixture(scope="session")
def fmu_model(tmp_path_factory):
    """``fmu_model(name, fmi)``: the model ``name`` of :data:`fmus.models.MODELS` built for
    FMI ``fmi`` (1, 2 or 3), compiled once per session by whichever test asks first. The
    files are shared: a test that changes one works on a copy."""
    from hycosim.fmus.build import build_model

    out = tmp_path_factory.mktemp("fmus")
    built: dict[tuple[str, int], Path] = {}

    def get(name: str, fmi: int = 2) -> Path:
        if (name, fmi) not in built:
            built[name, fmi] = build_model(name, fmi, out)
        return built[name, fmi]
    return get


@pytest.fixture(scope="session")
def quadrotor_fmus(fmu_model):
    """hycosim's quadrotor FMU for FMI 2.0 and 3.0: ``{2: path, 3: path}``."""
    return {v: fmu_model("quadrotor", v) for v in (2, 3)}
