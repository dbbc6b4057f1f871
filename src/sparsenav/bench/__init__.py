"""Benchmarks behind ``sparsenav bench`` (speed and memory; figures go to BENCHMARKS.md)."""
