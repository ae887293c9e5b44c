"""Headless Chromium for the report's browser test: find it, open a page, measure it from inside.

`measure` copies the page with a script added that, once the page has loaded, decodes every image,
measures the layout at the given window size (again with every <details> opened) and writes the
result into the page as JSON; Chromium's `--dump-dom` prints the page, and the JSON is read back from it. No driver
or extra Python package is needed, only Debian's `chromium`.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

NAMES = ("chromium", "chromium-browser", "google-chrome")
# Headless, as root, on a closed network: without the background-networking flags Chromium's own
# connections are refused and slow its start.
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
]
RESULT = re.compile(r'<pre id="evo-aor-measure">(.*?)</pre>', re.S)
MEASURE = """
<script>
function evoAorLayout() {
  const root = document.documentElement;
  const wider = (selector) => [...document.querySelectorAll(selector)]
    .filter((e) => e.checkVisibility() && e.getBoundingClientRect().right > root.clientWidth + 0.5)
    .map((e) => e.tagName.toLowerCase() + ": " + e.textContent.trim().slice(0, 60));
  const rows = [...document.querySelectorAll("tr")].map((row) => row.getBoundingClientRect().height);
  return {
    scroll_width: root.scrollWidth,
    wider_than_page: wider("body *"),
    sideways_scrollers: [...document.querySelectorAll("body *")]
      .filter((e) => e.scrollWidth > e.clientWidth + 1 && /auto|scroll/.test(getComputedStyle(e).overflowX)).length,
    tallest_row_px: Math.max(0, ...rows),
  };
}
function evoAorDecodes(image) {  // drawing forces a full decode; a broken image throws or has no size
  if (!image.complete || image.naturalWidth === 0) return false;
  const canvas = document.createElement("canvas");
  canvas.width = canvas.height = 1;
  try { canvas.getContext("2d").drawImage(image, 0, 0, 1, 1); return true; } catch (e) { return false; }
}
window.addEventListener("load", () => {
  let result;
  try {
    const images = [...document.images];
    const figures = [...document.querySelectorAll("figure")];
    result = {
      inner_width: window.innerWidth,
      images: images.length,
      decoded: images.filter(evoAorDecodes).length,
      images_outside_figures: images.filter((image) => !image.closest("figure")).length,
      figures: figures.length,
      titles: figures.map((f) => [f.querySelector("figcaption")?.textContent ?? "", f.querySelector("img")?.alt ?? ""]),
      details: document.querySelectorAll("details").length,
      page_height: document.documentElement.scrollHeight,
      closed: evoAorLayout(),
    };
    document.querySelectorAll("details").forEach((d) => { d.open = true; });
    result.opened = evoAorLayout();
  } catch (error) {
    result = {error: String(error)};
  }
  const out = document.createElement("pre");
  out.id = "evo-aor-measure";
  out.textContent = JSON.stringify(result);
  document.body.appendChild(out);
});
</script>
"""


def find_chromium() -> str | None:
    """Chromium's executable: $EVO_AOR_CHROMIUM, else the first of NAMES on PATH."""
    return os.environ.get("EVO_AOR_CHROMIUM") or next(filter(None, map(shutil.which, NAMES)), None)


def _run(chromium: str, args: list[str], timeout: float = 120) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory(prefix="evo-aor-chromium-") as profile:
        command = [chromium, *FLAGS, f"--user-data-dir={profile}", *args]
        return subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=False)


def measure(chromium: str, page: Path, width: int = 1400, height: int = 900) -> dict:
    """Open `page` at `width` x `height` and return what the page measured of itself."""
    with tempfile.TemporaryDirectory(prefix="evo-aor-page-") as folder:
        measured = Path(folder) / page.name
        measured.write_text(page.read_text().replace("</body>", MEASURE + "</body>"))
        args = [f"--window-size={width},{height}", "--virtual-time-budget=30000", "--dump-dom", measured.as_uri()]
        done = _run(chromium, args)
    found = RESULT.search(done.stdout)
    if found is None:
        tail = "\n".join(done.stderr.strip().splitlines()[-5:])
        raise RuntimeError(f"chromium (exit {done.returncode}) printed no measurement; stderr ends:\n{tail}")
    return json.loads(found.group(1))


def screenshot(chromium: str, page: Path, png: Path, width: int = 1400, height: int = 900) -> None:
    """Save the first `width` x `height` pixels of `page` as a PNG."""
    done = _run(chromium, [f"--window-size={width},{height}", f"--screenshot={png}", page.resolve().as_uri()])
    if not png.is_file():
        raise RuntimeError(f"chromium (exit {done.returncode}) wrote no screenshot: {done.stderr[-500:]}")
