"""The stack: its settings and its processes, launched, served, standing by and supervised.

It composes services/ and backend/ into the processes of a running stack: ``Settings``
(settings.py), each process's entry point (processes.py, serve.py, standby.py), starting
and stopping them (launch.py) and ``piezolab up``'s supervisor (supervise.py). The
benchmarks and experiments start stacks with it and the ``piezolab`` command (cli/) sits on
top (docs/architecture.md, "Layout"); nothing in services/ or backend/ imports it.
"""
