"""Shared test set-up: markers by file, and the FMUs the tests build once per session.

Markers (``pytest -m "not slow"`` is the fast subset, see CONTRIBUTING.md):

``slow``
    files whose tests take seconds each: end-to-end studies, real processes, sweeps, FMU
    builds, the browser;
``needs_cc``
    files that build C (our FMUs, the compiled kernels);
``e2e``
    files that run the ``hycosim`` command line or the study end to end.

They are set here by file name (and for a few single tests by name), so a test file needs no
decorators; a new file that is slow is added to ``SLOW``.
"""

from __future__ import annotations

import pytest

SLOW = {"test_animate", "test_cli", "test_controller_fmu", "test_docs", "test_fmi_coverage",
        "test_fmu", "test_fmu_swap", "test_kernels", "test_report_html", "test_safety",
        "test_ssp", "test_study", "test_sweep", "test_fleet", "test_stability",
        "test_hostile", "test_hostile_sweep", "test_hostile_run", "test_hostile_kernels",
        "test_subsystem", "test_study_claims", "test_portable", "test_runfolder",
        "test_scale", "test_fault", "test_fault_loss", "test_study_fault", "test_study_tune",
        "test_own_model", "test_study_figures_written", "test_fmu_systems",
        "test_fmu_loading", "test_regimes", "test_constraints", "test_namespace",
        "test_fmu_cli", "test_readme", "test_ssp_figure", "test_study_rerun", "test_tune"}
NEEDS_CC = {"test_controller_fmu", "test_fmi_coverage", "test_fmu", "test_fmu_swap",
            "test_kernels", "test_ssp", "test_interop", "test_hostile_sweep", "test_hostile_run",
            "test_hostile_kernels", "test_fmi_names", "test_fmi1", "test_fmi_archive",
            "test_own_model", "test_fmu_systems", "test_fmu_loading", "test_fmu_cli",
            "test_ssp_figure", "test_compiled_bounds"}
#: Single tests in otherwise fast files that take seconds each.
SLOW_TESTS = {"test_mpc_matches_an_independent_qp_on_random_instances",
              "test_multirate_times_are_exact_over_a_million_steps",
              "test_tube_closed_loop_never_leaves_the_hard_bounds",
              "test_k2_zero_is_not_hurwitz", "test_master_locates_guards_on_another_blocks_signal",
              "test_stability_cli_writes_report_and_figures",
              "test_consensus_law_double_integrators_converge_at_a_hs_rate",
              "test_draw_on_the_formation_diagram"}
E2E = {"test_cli", "test_study", "test_report_html", "test_animate", "test_sweep", "test_docs",
       "test_study_claims", "test_portable", "test_runfolder", "test_fault_loss",
       "test_own_model", "test_study_figures_written", "test_regimes", "test_study_rerun"}


def pytest_configure(config):
    for name, text in (("slow", "takes seconds per test (deselect with -m 'not slow')"),
                       ("needs_cc", "builds C: our FMUs or the compiled kernels"),
                       ("e2e", "runs the hycosim command line or the study end to end")):
        config.addinivalue_line("markers", f"{name}: {text}")


def pytest_collection_modifyitems(config, items):
    for item in items:
        stem = item.path.stem
        if item.originalname in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
        for marker, files in (("slow", SLOW), ("needs_cc", NEEDS_CC), ("e2e", E2E)):
            if stem in files:
                item.add_marker(getattr(pytest.mark, marker))


@pytest.fixture(scope="session")
def quadrotor_fmus(tmp_path_factory):
    """hycosim's quadrotor FMU for FMI 2.0 and 3.0, built once per session: ``{2: path, 3:
    path}``."""
    from hycosim.fmus.build import build_fmu

    out = tmp_path_factory.mktemp("quadrotor_fmus")
    return {v: build_fmu(v, out) for v in (2, 3)}
