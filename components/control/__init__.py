"""Generic controllers for any plant (n states, m inputs): linear MPC with hard
bounds on the input and its rate, tube-MPC with the mRPI set, and a PID."""
