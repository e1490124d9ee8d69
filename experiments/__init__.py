"""The papers' experiments as batch specs, and the tools that run them and report on them.

    experiments/*.toml   batch specs (the TOML form of ``POST /api/batches``, docs/rest.md)
    specs.py             load a spec and check its structure (refs, model references)
    batch.py             submit a spec over REST, follow its runs, fetch what the report needs
    paper.py             the papers' numbers (PAPER-NOTES.md) with their figure numbers
    report.py            the report: metrics beside the paper's numbers, figures, report.json
    svg.py               line charts as inline SVG (no plotting library)

``piezolab batch FILE`` (cli/main.py) is the command line of :mod:`experiments.batch`.
"""

from pathlib import Path

SPEC_DIR = Path(__file__).resolve().parent
PAPER_BATCHES = ("xt2013-identification", "xt2013-tracking", "cc2020-compound")


def spec_path(name: str) -> Path:
    """The TOML file of one of the papers' batches, by name."""
    return SPEC_DIR / f"{name}.toml"
