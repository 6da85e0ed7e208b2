"""``hycosim fmu build``: compile the quadrotor FMU(s) and print their paths;
``hycosim fmu export-controller SCENARIO``: a scenario's attitude controller as an
FMI 2.0 co-simulation FMU (:mod:`studies.controller_fmu`). Both write into the
working folder, or ``--out``; never into the installed package."""

from __future__ import annotations

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser("fmu", help="FMU tools",
                       description=__doc__.splitlines()[0].replace("``", ""))
    fsub = p.add_subparsers(dest="fmu_command", required=True, metavar="ACTION")
    b = fsub.add_parser("build", help="build the quadrotor FMU (FMI 2.0 and/or 3.0 co-simulation)")
    b.add_argument("--fmi", choices=("2", "3"), help="only this FMI version (default both)")
    b.add_argument("--out", default=None, help="output folder (default: the working folder)")
    b.add_argument("--python", action="store_true",
                   help="also export the Python plant with pythonfmu (optional extra)")
    b.set_defaults(func=_build)
    e = fsub.add_parser("export-controller", help="a scenario's attitude controller as an FMI 2.0 "
                        "co-simulation FMU (pythonfmu; hycosim must be installed where it runs)")
    e.add_argument("scenario", metavar="SCENARIO", help="a built-in scenario or a TOML file")
    e.add_argument("--mode", choices=("hybrid", "mpc", "tube"), default="hybrid",
                   help="the controller (default hybrid: MPC / tube-MPC switch, mode output)")
    e.add_argument("--out", default=None, help="output folder (default: the working folder)")
    e.set_defaults(func=_export)


def _build(args) -> int:
    from hycosim.fmus.build import build_fmu

    for v in ([int(args.fmi)] if args.fmi else [2, 3]):
        print(build_fmu(v, args.out or "."))
    if args.python:
        from hycosim.fmus.pythonfmu_build import build_python_fmu
        print(build_python_fmu(args.out or "."))
    return 0


def _export(args) -> int:
    from .controller_fmu import export_controller_fmu

    print(export_controller_fmu(args.scenario, args.mode, args.out or "."))
    return 0
