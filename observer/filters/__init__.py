"""State observers on a matrix-R model: the EKF in both formulations (paper Sections 4-6),
the UKF, the Riccati step and the online interface they share."""
