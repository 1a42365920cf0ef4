"""base: the mobile base command from the arms' weights (Eq. 11 / 12), limited, in the pelvis frame."""
