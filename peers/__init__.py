"""Peers from other frameworks (PyTorch), timed beside this project's benchmarks on the
same card. Not an installed package, never imported by one: run from the repository root
(`python -m peers.act_lerobot`) where torch is installed."""
