"""``ballcatch bench ...``: the benchmarks, each a command that prints figures and JSON."""
