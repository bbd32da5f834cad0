"""Benchmarks: each prints one JSON line per figure (ratios measured side by side where it compares)."""
