"""piezolab services: thin processes that move data between the domain library, the Zenoh bus and the user."""
