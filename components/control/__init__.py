"""Generic controllers and estimators for any plant (n states, m inputs), one or N at once:
linear MPC with hard bounds on the input and its rate, tube-MPC with the mRPI set, a
switching controller, a PID block, a Luenberger observer and a Kalman filter (docs/blocks.md
lists them and the port-naming rule they follow)."""

# The blocks' module registers the controllers' compiled kernels and the self-test a
# fresh build of them runs; imported first, so a design's own fast path
# (LinearMPC.solve) never builds that library without it.
from . import blocks as _blocks  # noqa: E402, F401
