"""Bundled drop scenarios (YAML). Load them with `sim.scenario.load_scenario`."""
