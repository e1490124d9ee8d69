"""The stage service: one stage (simulated plant or real driver) on the bus."""
