"""Command-line options shared by the test suites.

pytest only honours ``pytest_addoption`` in conftests it loads at start-up (the rootdir's
and those on the initial test paths), so the options live here: both
``pytest tests/conformance --stage ID`` and a plain ``pytest tests`` see them.
"""


def pytest_addoption(parser):
    group = parser.getgroup("piezolab stage conformance (tests/conformance)")
    group.addoption("--stage", default=None, metavar="ID",
                    help="id of the stage under test; without it the suite starts a simulated stage itself")
    group.addoption("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                    help="Zenoh endpoint to connect to, e.g. tcp/192.0.2.7:7447 (repeatable)")
    group.addoption("--zenoh-port", type=int, default=None, metavar="PORT",
                    help="well-known Zenoh port of the stack (default: the settings' zenoh_port, 7447)")
    group.addoption("--zenoh-mode", choices=("peer", "client"), default=None,
                    help="Zenoh mode of the test session (default peer; client to reach a router)")
