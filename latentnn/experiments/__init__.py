"""Experiments: ablation sweeps, benchmarks and the PointMaze distance table."""
