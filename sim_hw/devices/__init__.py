"""Simulated hardware that speaks the real protocols byte for byte.

- ``wire``: a serial link with baud timing, arrival stamps and seeded byte faults;
- ``motor``: the MX-64 motor model and the one place for the servo sign convention;
- ``mx64_bus``: MX-64 servos (Protocol 1.0) sharing one half-duplex bus;
- ``sensors``: what the IMU measures from the plant's state, and its data sheet's errors;
- ``gx4``: the 3DM-GX4-25 IMU (MIP): commands, settings, streaming;
- ``engine``: the clocked simulation that ties the plant, the servos and the IMU together
  (``Engine.advance_to(t)``), usable in-process without any pty.
"""
