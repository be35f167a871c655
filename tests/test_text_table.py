"""apps.text_table: Markdown result tables, columns padded and aligned."""

from apps.text_table import markdown_table


def test_markdown_table_pads_aligns_and_titles() -> None:
    out = markdown_table(("set", "time s"), [("tum", 1.5), ("scannet15", None)], "speed", left=("set",)).splitlines()
    assert out[:2] == ["**speed**", ""]
    assert out[2] == "| set       | time s |"
    assert out[3] == "|:----------|-------:|"
    assert out[4] == "| tum       |    1.5 |" and out[5] == "| scannet15 |        |"
    assert markdown_table(("a",), []).splitlines() == ["| a |", "|--:|"]
