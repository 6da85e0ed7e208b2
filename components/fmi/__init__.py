"""FMI co-simulation FMUs as blocks (generic: nothing quadrotor-specific)."""
