"""The README's parameter tables are the code's tables (regenerate with
`python -m evrr_drivers.param_docs --write README.md`)."""

from pathlib import Path

from evrr_drivers.param_docs import BEGIN, END, tables

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_parameter_tables_match_the_declared_tables() -> None:
    text = README.read_text()
    start, end = text.index(BEGIN), text.index(END) + len(END)
    assert text[start:end] == tables(), (
        "README parameter tables are stale: run python -m evrr_drivers.param_docs --write README.md"
    )


def test_every_declared_parameter_appears_in_the_readme() -> None:
    text = README.read_text()
    from evrr_drivers.param_docs import SECTIONS

    missing = [s.name for _, specs in SECTIONS for s in specs if f"`{s.name}`" not in text]
    assert not missing
