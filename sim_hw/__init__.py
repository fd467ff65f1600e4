"""omburo.sim_hw: the simulated OmBURo, its plant model and its simulated devices."""
