"""mapless.sim (being built)."""
