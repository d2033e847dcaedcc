"""The holopose command line (a thin shell over the library)."""
