"""arm: one process per arm; the TPO admittance (Eq. 7, 10) or the Cartesian mode (Eq. 12) to q_ref."""
