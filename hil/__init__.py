"""fourphase hardware-in-the-loop: virtual device, kinematic stub, terrains, simavr harness."""
