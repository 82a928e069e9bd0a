"""The foamlab engine: Durian's bubble model with coarsening (imports nothing from the
service)."""
