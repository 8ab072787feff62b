"""`ufmd soak`: the daemon's own composition run for hours on the simulated rig under a seeded
scenario, its invariants checked on every cycle (command, the scenario, the invariants, the
report, and the virtual-time and real-time runs)."""
