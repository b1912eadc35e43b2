"""mapless.export (being built)."""
