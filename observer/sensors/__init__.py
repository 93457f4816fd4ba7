"""Measurement models on a natural-coordinate system: one object per sensor (a group of
channels) with its output h, exact Jacobians C1 = dh/dz and C2 = dh/dw (Eqs. 11 and 20 in
general form), noise, sample period, channel names and units."""
