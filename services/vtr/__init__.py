"""vtr: per arm, the linear Jacobian in torso_2, the VTR (Eq. 4), the weights W (Eq. 5-6), the ellipsoid."""
