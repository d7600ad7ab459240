"""The application on top of the services: CLI, launcher, campaigns, benches, report, dashboard.

Layers, each importing only from the ones before it (``tests/test_layers.py`` checks this):
``schemas`` (contracts) -> ``services`` (runtime and shared models) -> the five service
packages (none imports another) -> ``ballcatch`` (this package).
"""
