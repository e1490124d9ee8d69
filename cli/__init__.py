"""The composition root: the ``piezolab`` command (main.py), above everything else.

It wires the stack (stack/), the benchmarks and the experiments into one command line
(docs/architecture.md, "Layout"). Nothing below imports it: the stack starts its processes
as ``piezolab <role>`` by this package's module name (stack/launch.py).
"""
