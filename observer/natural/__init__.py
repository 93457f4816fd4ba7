"""The natural-coordinate multibody library (paper Sections 2-3).

Coordinates, bodies, constraints, force elements, the matrix-R method and statics, for any
mechanism; it imports nothing from :mod:`vehicle` (the car lives in :mod:`observer.car`).
"""
