"""``hycosim fmu build [MODEL ...]``: compile any FMU the repository ships (the quadrotor by
default; ``--list`` names them all with what each is) and print their paths;
``hycosim fmu export-controller SCENARIO``: a scenario's attitude controller as an
FMI 2.0 co-simulation FMU (:mod:`studies.controller_fmu`). Both write into the
working folder, or ``--out``; never into the installed package."""

from __future__ import annotations

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser("fmu", help="FMU tools",
                       description=__doc__.splitlines()[0].replace("``", ""))
    fsub = p.add_subparsers(dest="fmu_command", required=True, metavar="ACTION")
    b = fsub.add_parser("build", help="build FMUs the repository ships (default the quadrotor; "
                        "--list names them)")
    b.add_argument("models", nargs="*", metavar="MODEL",
                   help="models to build: names from --list, or 'all' (default quadrotor)")
    b.add_argument("--list", action="store_true", help="list the models and exit")
    b.add_argument("--fmi", choices=("1", "2", "3"),
                   help="only this FMI version (default 2 and 3; 1 is FMI 1.0 co-simulation)")
    b.add_argument("--out", default=None, help="output folder (default: the working folder)")
    b.add_argument("--python", action="store_true",
                   help="also export the Python plant with pythonfmu (optional extra)")
    b.set_defaults(func=_build)
    e = fsub.add_parser("export-controller", help="a scenario's attitude controller as an FMI 2.0 "
                        "co-simulation FMU (pythonfmu; hycosim must be installed where it runs)")
    e.add_argument("scenario", metavar="SCENARIO", help="a built-in scenario or a TOML file")
    from .controller_fmu import modes

    e.add_argument("--mode", choices=modes(), default="hybrid",
                   help="the controller: a registered kind that can run as the attitude loop "
                        "(default hybrid: the MPC / tube-MPC switch); the FMU's integer "
                        "output `mode` is its registered mode_code (the hybrid's: its active "
                        "controller's)")
    e.add_argument("--out", default=None, help="output folder (default: the working folder)")
    e.set_defaults(func=_export)


def _kinds(spec) -> str:
    return "+".join(k for k, on in (("co-simulation", spec.cs), ("model exchange", spec.me),
                                     ("scheduled execution", spec.se)) if on)


def _build(args) -> int:
    from hycosim.automaton.exceptions import ParameterError, did_you_mean
    from hycosim.fmus.build import build_model
    from hycosim.fmus.models import MODELS

    if args.list:
        width = max(map(len, MODELS))
        for name, spec in sorted(MODELS.items()):
            print(f"{name:<{width}}  {spec.description} ({_kinds(spec)})")
        return 0
    names = args.models or ["quadrotor"]
    if "all" in names:
        names = sorted(MODELS)
    for n in names:
        if n not in MODELS:
            raise ParameterError(f"MODEL: unknown model {n!r}{did_you_mean(n, MODELS)}; "
                                 f"models: {', '.join(sorted(MODELS))} (or 'all').")
    versions = [int(args.fmi)] if args.fmi else [2, 3]
    for n in names:
        for v in versions:
            if v == 1 and not MODELS[n].cs:
                if args.models and "all" not in args.models:
                    raise ParameterError(f"--fmi 1 builds co-simulation FMUs; {n!r} is model "
                                         f"exchange only.")
                continue  # 'all' with --fmi 1: the co-simulation models only
            if v not in MODELS[n].fmi_versions:
                if args.models and "all" not in args.models:
                    raise ParameterError(f"--fmi {v}: {n!r} is built for FMI "
                                         f"{', '.join(map(str, MODELS[n].fmi_versions))} only.")
                continue  # 'all': the models that FMI version can hold
            print(build_model(n, v, args.out or "."))
    if args.python:
        from hycosim.fmus.pythonfmu_build import build_python_fmu
        print(build_python_fmu(args.out or "."))
    return 0


def _export(args) -> int:
    from .controller_fmu import export_controller_fmu

    print(export_controller_fmu(args.scenario, args.mode, args.out or "."))
    return 0
