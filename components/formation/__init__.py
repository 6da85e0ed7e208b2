"""Formations: interaction graphs, the consensus law, reference trajectories
and the stability analysis of the closed outer loop."""
