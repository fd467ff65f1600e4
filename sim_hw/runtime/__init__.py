"""The device process: ptys and serial devices, the engine on its lines, the real-time
loop and the lockstep control socket, its client and the sim-hw command line."""
