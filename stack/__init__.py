"""The composition root: the ``piezolab`` command, launching and supervising the stack's processes.

It sits above services/, backend/, benchmarks/ and experiments/ and wires them together
(docs/architecture.md, "Layout"); nothing below imports it.
"""
