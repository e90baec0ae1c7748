"""Documentation generated from the code stays in step with it."""

from __future__ import annotations

import pathlib

from hexapod_mjx.params import HexapodParams, parameter_document, parameter_table

ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_parameter_doc_matches_code():
    text = (ROOT / "docs" / "PARAMETERS.md").read_text()
    assert text == parameter_document(), "regenerate: hexapod info --params > docs/PARAMETERS.md"


def test_every_parameter_is_documented_with_source_and_reason():
    table = parameter_table(HexapodParams())
    rows = [r for r in table.splitlines()[2:]]
    assert len(rows) >= 50
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        sources = {"chosen", "thesis ch. 3", "thesis ch. 3 (derived)", "thesis 7.1.1", "thesis 7.1.3"}
        assert cells[4] in sources, row
        assert len(cells[5]) > 8, row  # a reason, not an empty cell
