"""FMUs as blocks (generic: nothing quadrotor-specific): co-simulation FMUs
(:class:`~components.fmi.block.FMUBlock`) and model-exchange FMUs integrated
inside the block (:class:`~components.fmi.me.FMUModelExchangeBlock`), FMI 2.0
and 3.0; how each variable type appears is described in
:mod:`components.fmi.variables`."""
