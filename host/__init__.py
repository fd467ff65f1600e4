"""omburo.host: what runs on the engineer's computer around the firmware.

Gain design, the firmware's C wrapped with cffi, the software- and firmware-in-the-loop
runners, the experiments, the ``omburo`` command line and the plots. It may import
``omburo.sim_hw`` and ``omburo.protocol``; they never import it.
"""
