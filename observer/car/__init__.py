"""The car: its natural-coordinate model from the parameter file, its tire force element,
its sensors and the runners of the paper's "model" and "observer"."""
