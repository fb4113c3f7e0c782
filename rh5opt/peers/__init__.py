"""Peer libraries the same problems are built in, for parity tests and benchmarks."""
