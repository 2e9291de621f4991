"""Evaluation: geodesic error and other metrics, geodesic distances, baselines, the benchmark runner."""
