"""The host loops: lockstep (simulated time) and real time, on shared pieces."""
