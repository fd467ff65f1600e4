"""The plant: Table II, the derivation of eq. (3), its generated C and the numeric model,
kinematics, the omniwheel's rollers, inclines, the linearization."""
