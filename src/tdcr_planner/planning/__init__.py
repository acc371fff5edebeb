"""Offline planning: key frames, continuisation, cost, DE/CoDE, the RRT* baseline, plan files."""
