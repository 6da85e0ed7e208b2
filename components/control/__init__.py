"""Generic controllers and estimators for any plant (n states, m inputs), one or N at once:
linear MPC with hard bounds on the input and its rate, tube-MPC with the mRPI set, a
switching controller, a PID block, a Luenberger observer and a Kalman filter (docs/blocks.md
lists them and the port-naming rule they follow)."""
