"""Peers for the identification benchmark: the tools a user would otherwise pick.

Each peer runs in its own virtualenv under ``.venv-peers/`` (created on demand from its
pinned requirements file beside this one), so its dependencies never touch piezolab's.
``sysidentpy_narx``: SysIdentPy's polynomial NARX identified with FROLS.
"""
