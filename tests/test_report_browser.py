"""The report as a person reads it: rendered in headless Chromium at 1400 px and measured from inside
the page (layout, images, figure titles), for the committed inbox example and for real small runs.

Needs Debian's `chromium` (`.ci/run` installs it); without it the test is skipped and says so.
"""

from __future__ import annotations

import pytest
from chromium import find_chromium, measure

from evo_aor import report
from evo_aor.cli import run_cli
from evo_aor.paths import CHECKOUT

WIDTH = 1400  # a laptop screen's browser window
PLOTS = 8  # the report's figures before any key frames
EXAMPLE = CHECKOUT / "results" / "examples" / "inbox-stack"  # long LLM reasoning in every row
RUNS = {
    "inbox-stack example": lambda request: EXAMPLE,
    "tune run, two islands": lambda request: request.getfixturevalue("small_run").path,
    "run with failures and key frames": lambda request: request.getfixturevalue("failing_run"),
}


@pytest.fixture(scope="module")
def chromium() -> str:
    found = find_chromium()
    if found is None:
        pytest.skip("no Chromium on PATH to open the report in (Debian: apt-get install chromium; .ci/run does)")
    return found


@pytest.mark.parametrize("which", list(RUNS))
def test_the_report_reads_in_a_browser_at_laptop_width(which, request, chromium, tmp_path):
    out = tmp_path / "report.html"
    assert run_cli(report.main, [str(RUNS[which](request)), "--failures", "2", "--out", str(out)]) == 0
    page = measure(chromium, out, WIDTH)
    print(
        f"{which}: {page['inner_width']} px window, page {page['closed']['scroll_width']} px wide "
        f"({page['opened']['scroll_width']} px with every <details> open), {page['decoded']}/{page['images']} "
        f"images decoded, {page['figures']} figures, {page['details']} collapsed texts, "
        f"tallest table row {page['closed']['tallest_row_px']:.0f} px"
    )
    assert "error" not in page, page
    assert page["inner_width"] == WIDTH
    for state in ("closed", "opened"):  # as it opens, and with every long text expanded
        layout = page[state]
        assert layout["scroll_width"] <= WIDTH, (state, layout)  # no sideways scrolling of the page
        assert layout["wider_than_page"] == [], (state, layout)  # no table, figure or text past its edge
        assert layout["sideways_scrollers"] == 0, (state, layout)  # nor a box that scrolls sideways inside it
    assert page["closed"]["tallest_row_px"] < 150  # long text collapsed: no row runs a screen tall
    assert page["images"] >= PLOTS and page["decoded"] == page["images"]
    assert page["images_outside_figures"] == 0
    assert len(page["titles"]) == page["figures"] == page["images"]
    for caption, alt in page["titles"]:  # the figure's own title, as its alt text and in its caption
        assert alt.strip() and caption.startswith(alt), (caption, alt)
    if which == "inbox-stack example":
        assert page["details"] >= 7  # each program's strategy and reasoning, one click away
    if which == "run with failures and key frames":
        assert page["figures"] >= PLOTS + 4  # the plots, then the key frames of two failed episodes
