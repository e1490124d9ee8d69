"""The identification service: datasets in, models out, as queued jobs on the bus."""
