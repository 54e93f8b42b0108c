#!/usr/bin/env python3
"""Open an fg-handeye report in headless Chromium and check that it renders offline.

    python scripts/check_report_browser.py REPORT_DIR/index.html [--screenshot out.png]

1. DOM check: a copy of the page (with ``<base href>`` pointing at the report folder, so the
   report's own relative links are what is tested) gets a small script that marks every ``<img>``
   with ``data-ok = img.complete && img.naturalWidth > 0``; ``chromium --dump-dom`` prints the
   DOM after the load event and we count the marks.  The report itself is not modified.
2. Screenshot: ``chromium --screenshot`` of the real page, checked not to be blank.

Exit code 0 when every image loaded and the screenshot has content, 1 otherwise, 2 when
Chromium is missing.  Prints one JSON line with what was found.  No network: the flags switch off
Chromium's background traffic, and the page links nothing outside its folder.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

#: the tallest screenshot taken with --size WIDTH,auto [px]
MAX_HEIGHT = 16000
CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "/usr/bin/chromium-browser", "/usr/bin/google-chrome")

CHECK_SCRIPT = """
<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = 0;
  imgs.forEach(function (im) {
    var good = im.complete && im.naturalWidth > 0;
    im.setAttribute('data-ok', good ? '1' : '0');
    if (good) { ok += 1; }
  });
  document.body.setAttribute('data-images-total', String(imgs.length));
  document.body.setAttribute('data-images-ok', String(ok));
  document.body.setAttribute('data-page-height', String(document.documentElement.scrollHeight));
});
</script>
"""


def find_chromium() -> str | None:
    for c in CHROMIUM_CANDIDATES:
        if os.access(c, os.X_OK):
            return c
    return shutil.which("chromium")


def _flags(user_data_dir: str) -> list[str]:
    return ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--disable-default-apps", "--disable-extensions", "--hide-scrollbars", "--mute-audio",
            f"--user-data-dir={user_data_dir}"]


def _run(cmd: list[str], timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def dom_check(chromium: str, page: Path, timeout: float, width: int = 1200) -> dict:
    html = page.read_text(encoding="utf-8")
    base = f'<base href="{page.parent.resolve().as_uri()}/">'
    html = re.sub(r"<head>", "<head>" + base, html, count=1) if "<head>" in html else base + html
    html = html.replace("</body>", CHECK_SCRIPT + "</body>") if "</body>" in html else html + CHECK_SCRIPT
    with tempfile.TemporaryDirectory(prefix="fg_report_check_") as tmp:
        probe = Path(tmp) / "probe.html"
        probe.write_text(html, encoding="utf-8")
        udd = Path(tmp) / "profile"
        udd.mkdir()
        cp = _run([chromium, *_flags(str(udd)), "--allow-file-access-from-files", f"--window-size={width},1000",
                   "--virtual-time-budget=5000", "--dump-dom", probe.as_uri()], timeout)
    dom = cp.stdout
    m_total = re.search(r'data-images-total="(\d+)"', dom)
    m_ok = re.search(r'data-images-ok="(\d+)"', dom)
    srcs = re.findall(r'<img[^>]*src="([^"]+)"', dom)
    broken = [s for s in re.findall(r'<img[^>]*src="([^"]+)"[^>]*data-ok="0"', dom)]
    m_height = re.search(r'data-page-height="(\d+)"', dom)
    return {"images_total": int(m_total.group(1)) if m_total else None,
            "page_height": int(m_height.group(1)) if m_height else None,
            "images_ok": int(m_ok.group(1)) if m_ok else None,
            "img_src": srcs, "broken": broken, "dom_chars": len(dom),
            "chromium_rc": cp.returncode, "stderr_tail": cp.stderr.strip().splitlines()[-3:]}


def screenshot(chromium: str, page: Path, out: Path, size: str, timeout: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="fg_report_shot_") as tmp:
        cp = _run([chromium, *_flags(tmp), f"--window-size={size}", "--virtual-time-budget=5000",
                   f"--screenshot={out}", page.resolve().as_uri()], timeout)
    info: dict = {"screenshot": str(out), "exists": out.is_file(), "chromium_rc": cp.returncode}
    if out.is_file():
        try:
            import numpy as np
            from PIL import Image

            a = np.asarray(Image.open(out).convert("L"), dtype=np.float64)
            info.update(width=a.shape[1], height=a.shape[0], std=float(a.std()),
                        dark_fraction=float((a < 128).mean()))
            info["blank"] = bool(a.std() < 5.0)
        except ImportError:  # no Pillow: fall back to the file size
            info["blank"] = out.stat().st_size < 10_000
    return info


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("page", help="the report's index.html")
    ap.add_argument("--screenshot", help="where to write the screenshot PNG (default: a temporary file)")
    ap.add_argument("--size", default="1200,auto",
                    help="window size WIDTH,HEIGHT for the screenshot; HEIGHT auto = the whole page "
                         f"(its scrollHeight at WIDTH from the DOM check, at most {MAX_HEIGHT})")
    ap.add_argument("--timeout", type=float, default=90.0)
    ap.add_argument("--chromium", default=None, help="the browser binary (default: /usr/bin/chromium)")
    args = ap.parse_args(argv)
    page = Path(args.page)
    if not page.is_file():
        print(json.dumps({"ok": False, "error": f"{page}: no such file"}))
        return 1
    chromium = args.chromium or find_chromium()
    if chromium is None:
        print(json.dumps({"ok": False, "error": "chromium not found (apt-get install -y chromium)"}))
        return 2
    dom = dom_check(chromium, page, args.timeout, width=int(args.size.split(",")[0]))
    tmp_shot = None
    if args.screenshot:
        shot_path = Path(args.screenshot)
    else:
        fd, tmp_shot = tempfile.mkstemp(suffix=".png")
        os.close(fd)
        shot_path = Path(tmp_shot)
    size = args.size
    if size.endswith(",auto"):
        size = f"{size.split(',')[0]},{min(dom.get('page_height') or 4200, MAX_HEIGHT)}"
    shot = screenshot(chromium, page, shot_path, size, args.timeout)
    if tmp_shot:
        os.unlink(tmp_shot)
    ok = (dom["images_total"] is not None and dom["images_total"] > 0
          and dom["images_ok"] == dom["images_total"] and not shot.get("blank", True))
    print(json.dumps({"ok": ok, "dom": dom, "screenshot": shot}))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
