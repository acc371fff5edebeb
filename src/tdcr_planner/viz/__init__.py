"""Figures (matplotlib) and interactive views. Solvers never import this package."""
