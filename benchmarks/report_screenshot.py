"""Load a report in headless Chromium: `python benchmarks/report_screenshot.py REPORT.html OUT.png`.

Copies the page to a temporary folder (so that a file it needed beside it would go missing),
opens the copy with Chromium's network cut off (every host name resolves to nothing, every
proxy is a closed port), lets it run for a few seconds of virtual time, and reads back from the
DOM Chromium dumps: the section headings, every <img> and <video> with its source and whether the
browser decoded it (an image's natural size, a video's frame size from its metadata), each one's
place on the page, the page's height and every resource the page fetched. Then it takes a
full-page screenshot (1200 CSS pixels wide, as tall as the page), checks that the screenshot is not
one colour and that no image's or video's region in it is, and writes it to OUT.png, downscaled when the PNG
is larger than `--max-mb` (default 1.5). Prints what it found; exits 1 when a check fails.

tests/test_report_browser.py loads this file for `check_report`, so the test and this script
check the same things. Chromium: `apt-get install chromium` (Debian) or any of `CHROMIUM_NAMES`
on PATH.
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
WIDTH = 1200
"""Window width (CSS pixels, device scale factor 1) of the dump and the screenshot."""
DUMP_HEIGHT = 900
"""Window height of the DOM dump: below the page's, so that the page's scroll height is its own."""
FALLBACK_HEIGHT = 6000
"""Screenshot height when the page's own height could not be measured."""
MAX_HEIGHT = 16000
PROBE_ID = "rtrf-browser-probe"

# Runs in the page once it has loaded and every video has its metadata (or failed); writes what the
# browser made of the page into a <pre> that --dump-dom returns.
PROBE = """<script>
(function () {
  function rect(el) {
    var r = el.getBoundingClientRect();
    return [r.left + scrollX, r.top + scrollY, r.width, r.height];
  }
  function ready(v) {
    return new Promise(function (done) {
      if (v.readyState >= 1) return done();
      v.addEventListener('loadedmetadata', done, {once: true});
      v.addEventListener('error', done, {once: true});
    });
  }
  addEventListener('load', function () {
    var videos = Array.prototype.slice.call(document.querySelectorAll('video'));
    Promise.all(videos.map(ready)).then(function () {
      var out = {
        height: Math.max(document.documentElement.scrollHeight, document.body.scrollHeight),
        images: Array.prototype.map.call(document.querySelectorAll('img'), function (im) {
          return {alt: im.alt, complete: im.complete, natural: [im.naturalWidth, im.naturalHeight], rect: rect(im)};
        }),
        videos: videos.map(function (v) {
          return {ready_state: v.readyState, size: [v.videoWidth, v.videoHeight], duration: v.duration,
                  error: v.error ? v.error.code : null, rect: rect(v)};
        }),
        resources: performance.getEntriesByType('resource').map(function (e) { return e.name; })
      };
      var pre = document.createElement('pre');
      pre.id = '__PROBE_ID__';
      pre.textContent = JSON.stringify(out);
      document.body.appendChild(pre);
    });
  });
})();
</script>""".replace("__PROBE_ID__", PROBE_ID)


def find_chromium() -> str | None:
    """The first of `CHROMIUM_NAMES` on PATH, or None."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def _flags(profile: Path) -> list[str]:
    return [
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--hide-scrollbars",
        "--mute-audio",
        "--force-device-scale-factor=1",
        f"--user-data-dir={profile}",
        "--no-first-run",
        "--no-default-browser-check",
        "--disable-extensions",
        "--disable-sync",
        "--disable-background-networking",
        "--disable-component-update",
        "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE localhost",
        "--proxy-server=127.0.0.1:9",
    ]


def _chromium(binary: str, profile: Path, args: list[str], timeout: float) -> subprocess.CompletedProcess:
    try:
        return subprocess.run([binary, *_flags(profile), *args], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        raise RuntimeError(f"chromium did not finish within {timeout:.0f} s: {' '.join(args[:-1])}") from e


class _Dom(HTMLParser):
    """Section ids, h1/h2 texts, <img>/<video> sources and the probe's text, from a dumped DOM."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.sections: list[str] = []
        self.headings: list[str] = []
        self.sources: list[tuple[str, str]] = []  # (tag, src or "")
        self.refs: list[tuple[str, str, str]] = []  # (tag, attribute, value) for href/src/poster/srcset
        self.probe = ""
        self._text: list[str] | None = None
        self._in_probe = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "section":
            self.sections.append(a.get("id") or "")
        if tag in ("h1", "h2"):
            self._text = []
        if tag in ("img", "video"):
            self.sources.append((tag, a.get("src") or ""))
        for k in ("src", "href", "poster", "srcset", "data"):
            if a.get(k):
                self.refs.append((tag, k, a[k]))
        if tag == "pre" and a.get("id") == PROBE_ID:
            self._in_probe = True

    def handle_endtag(self, tag):
        if tag in ("h1", "h2") and self._text is not None:
            self.headings.append("".join(self._text).strip())
            self._text = None
        if tag == "pre":
            self._in_probe = False

    def handle_data(self, data):
        if self._text is not None:
            self._text.append(data)
        if self._in_probe:
            self.probe += data


@dataclass
class ReportCheck:
    """What Chromium made of a report page; `problems` lists every failed check (empty: all passed)."""

    sections: list[str] = field(default_factory=list)  # <section id>s in page order
    headings: list[str] = field(default_factory=list)  # h1 and h2 texts in page order
    sources: list[tuple[str, str]] = field(default_factory=list)  # (tag, src) of each <img>/<video>
    images: list[dict] = field(default_factory=list)  # the probe's view of each <img>
    videos: list[dict] = field(default_factory=list)  # ... and of each <video>
    resources: list[str] = field(default_factory=list)  # what the page fetched
    height: int = 0  # page height, CSS pixels
    screenshot: Path | None = None
    screenshot_size: tuple[int, int] = (0, 0)
    screenshot_colours: int = 0
    blank_regions: list[str] = field(default_factory=list)  # images/videos whose screenshot region is one colour
    problems: list[str] = field(default_factory=list)

    def summary(self) -> str:
        lines = [
            f"sections ({len(self.sections)}): {', '.join(self.sections)}",
            f"headings: {' | '.join(self.headings)}",
            f"images: {len(self.images)}, decoded: {sum(1 for i in self.images if i['natural'][0] > 0)}",
        ]
        for (_, src), im in zip([s for s in self.sources if s[0] == "img"], self.images):
            lines.append(
                f"  img '{im['alt']}': {src[:22]}... {len(src) / 1e3:.0f} kB, "
                f"natural {im['natural'][0]}x{im['natural'][1]}, at y={im['rect'][1]:.0f}"
            )
        for (_, src), v in zip([s for s in self.sources if s[0] == "video"], self.videos):
            lines.append(
                f"  video: {src[:22]}... {len(src) / 1e3:.0f} kB, {v['size'][0]}x{v['size'][1]}, "
                f"{v['duration']} s, ready state {v['ready_state']}, error {v['error']}"
            )
        lines.append(f"resources fetched: {self.resources or 'none'}")
        lines.append(
            f"page height {self.height} px; screenshot {self.screenshot_size[0]}x{self.screenshot_size[1]}, "
            f"{self.screenshot_colours} colours"
        )
        lines.append("problems: " + ("none" if not self.problems else "\n  " + "\n  ".join(self.problems)))
        return "\n".join(lines)


def _image_stats(png: Path, rects: dict[str, list[float]]) -> tuple[tuple[int, int], int, list[str]]:
    from PIL import Image

    with Image.open(png) as im:
        rgb = im.convert("RGB")
    colours = len(rgb.getcolors(maxcolors=1 << 24) or [])
    blank = []
    for name, (x, y, w, h) in rects.items():
        box = (max(0, int(x) + 1), max(0, int(y) + 1), min(rgb.width, int(x + w) - 1), min(rgb.height, int(y + h) - 1))
        if box[2] <= box[0] or box[3] <= box[1]:
            blank.append(f"{name} (outside the screenshot)")
            continue
        lo, hi = zip(*rgb.crop(box).getextrema())
        if lo == hi:
            blank.append(name)
    return rgb.size, colours, blank


def check_report(
    report: Path,
    screenshot: Path | None = None,
    chromium: str | None = None,
    budget_ms: int = 10000,
    timeout: float = 180,
) -> ReportCheck:
    """Open `report` in headless Chromium; see the module docstring. `screenshot`: where to write
    the full-page PNG (None: a temporary file, checked and removed)."""
    binary = chromium or find_chromium()
    if binary is None:
        raise FileNotFoundError(f"no Chromium on PATH (looked for {', '.join(CHROMIUM_NAMES)})")
    report = Path(report)
    page = report.read_text(encoding="utf-8")
    res = ReportCheck()
    with tempfile.TemporaryDirectory(prefix="rtrf-chromium-") as tmp:
        tmp = Path(tmp)
        probed = tmp / "page" / "probed.html"
        probed.parent.mkdir()
        probed.write_text(
            page.replace("</body>", PROBE + "</body>") if "</body>" in page else page + PROBE, encoding="utf-8"
        )
        plain = tmp / "page" / report.name
        plain.write_text(page, encoding="utf-8")

        dump = _chromium(
            binary,
            tmp / "profile",
            [
                f"--window-size={WIDTH},{DUMP_HEIGHT}",
                f"--virtual-time-budget={budget_ms}",
                "--dump-dom",
                probed.as_uri(),
            ],
            timeout,
        )
        dom = _Dom()
        dom.feed(dump.stdout)
        res.sections, res.headings, res.sources = dom.sections, dom.headings, dom.sources
        if not dump.stdout.strip():
            res.problems.append(f"chromium dumped no DOM (exit {dump.returncode}): {dump.stderr.strip()[-500:]}")
        if dom.probe:
            probe = json.loads(dom.probe)
            res.images, res.videos, res.resources = probe["images"], probe["videos"], probe["resources"]
            res.height = int(probe["height"])
        elif dump.stdout.strip():
            res.problems.append("the page did not finish loading within the virtual time budget (no probe result)")

        for tag, src in res.sources:
            if not src:
                res.problems.append(f"<{tag}> without a src")
            elif not src.startswith("data:"):
                res.problems.append(f"<{tag}> src is not a data: URI: {src[:80]}")
        for tag, attr, value in dom.refs:
            if tag not in ("img", "video") and not value.startswith(("data:", "#")):
                res.problems.append(f"<{tag} {attr}> points outside the page: {value[:80]}")
        for k, im in enumerate(res.images):
            if not (im["complete"] and im["natural"][0] > 0 and im["natural"][1] > 0):
                res.problems.append(f"image {k} ('{im['alt']}') was not decoded: natural size {im['natural']}")
        for k, v in enumerate(res.videos):
            if v["error"] is not None or not (v["size"][0] > 0 and v["size"][1] > 0):
                res.problems.append(f"video {k} did not load: size {v['size']}, media error {v['error']}")
        if res.resources:
            res.problems.append(f"the page fetched resources: {res.resources[:5]}")

        out = Path(screenshot) if screenshot else tmp / "screenshot.png"
        out.parent.mkdir(parents=True, exist_ok=True)
        height = min(MAX_HEIGHT, res.height + 16) if res.height else FALLBACK_HEIGHT
        shot = _chromium(
            binary,
            tmp / "profile",
            [
                f"--window-size={WIDTH},{height}",
                f"--virtual-time-budget={budget_ms}",
                f"--screenshot={out}",
                plain.as_uri(),
            ],
            timeout,
        )
        if not out.is_file():
            res.problems.append(f"no screenshot written (exit {shot.returncode}): {shot.stderr.strip()[-500:]}")
            return res
        rects = {f"image {k} ('{im['alt']}')": im["rect"] for k, im in enumerate(res.images)}
        rects.update({f"video {k}": v["rect"] for k, v in enumerate(res.videos)})
        res.screenshot_size, res.screenshot_colours, res.blank_regions = _image_stats(out, rects)
        res.screenshot = out if screenshot else None
        if res.screenshot_colours <= 1:
            res.problems.append("the screenshot is a single colour")
        for name in res.blank_regions:
            res.problems.append(f"{name} shows as a single colour in the screenshot")
    return res


def shrink_png(path: Path, max_bytes: int) -> float:
    """Downscale the PNG at `path` (halving its scale step by step, Lanczos) until it is at most
    `max_bytes`; returns the scale kept (1.0 when it already fitted)."""
    from PIL import Image

    data = path.read_bytes()
    if len(data) <= max_bytes:
        return 1.0
    with Image.open(io.BytesIO(data)) as im:
        src = im.convert("RGB")
    scale = 1.0
    while len(data) > max_bytes and scale > 0.05:
        scale *= 0.7
        small = src.resize((max(1, round(src.width * scale)), max(1, round(src.height * scale))), Image.LANCZOS)
        buf = io.BytesIO()
        small.save(buf, format="PNG", optimize=True)
        data = buf.getvalue()
    path.write_bytes(data)
    return scale


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path)
    ap.add_argument("png", type=Path)
    ap.add_argument("--max-mb", type=float, default=1.5, help="downscale the PNG above this size (MB)")
    ap.add_argument("--budget-ms", type=int, default=10000, help="Chromium's virtual time budget")
    args = ap.parse_args(argv)
    res = check_report(args.report, args.png, budget_ms=args.budget_ms)
    print(res.summary())
    if res.screenshot is not None:
        scale = shrink_png(res.screenshot, int(args.max_mb * 1e6))
        note = "" if scale == 1.0 else f", downscaled to {scale:.2f} of full size"
        print(f"screenshot: {res.screenshot} ({res.screenshot.stat().st_size / 1e6:.2f} MB{note})")
    return 1 if res.problems else 0


if __name__ == "__main__":
    sys.exit(main())
