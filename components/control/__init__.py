"""Generic controllers for any plant (n states, m inputs): linear MPC with hard
bounds on the input and its rate, tube-MPC with the mRPI set, and a PID."""

# The blocks' module registers the controllers' compiled kernels and the self-test a
# fresh build of them runs; imported first, so a design's own fast path
# (LinearMPC.solve) never builds that library without it.
from . import blocks as _blocks  # noqa: E402, F401
