#!/usr/bin/env python3
"""Open an HTML report in headless Chromium and check that it really renders.

Usage::

    python scripts/check_html_in_browser.py REPORT.html [--expect-images N] [--screenshot OUT.png]

A *copy* of the page gets a small probe script that, on ``load``, writes into
the DOM (``<body data-loaded=... data-images=... data-height=...>``) how many
``<img>`` elements decoded (``complete && naturalWidth > 0``) out of how many;
Chromium dumps the DOM (``--dump-dom``) and the probe's numbers are read back.
A second run takes a ``--screenshot`` of the whole page height, which must
not be blank.  Each Chromium run is bounded by a timeout and its process
group is killed afterwards.  The report itself is never modified.

Chromium: Debian's ``chromium`` package (``apt-get update && apt-get install
-y chromium``), found as ``$ZPM_CHROMIUM``, ``/usr/bin/chromium`` or
``chromium``/``chromium-browser`` on ``PATH``.  Exit status 0 when every check
passes, 1 when one fails, 2 when Chromium is missing.

The tests (``tests/test_study_report.py``) import this file for the same checks.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

INSTALL_HINT = "apt-get update && apt-get install -y chromium"
DEFAULT_TIMEOUT_S = 60.0
_WIDTH = 1280
_MAX_HEIGHT = 16000

PROBE = """
<script>
window.addEventListener("load", function () {
  var images = Array.prototype.slice.call(document.images);
  var loaded = images.filter(function (im) { return im.complete && im.naturalWidth > 0; });
  document.body.dataset.loaded = String(loaded.length);
  document.body.dataset.images = String(images.length);
  document.body.dataset.height = String(document.documentElement.scrollHeight);
});
</script>
"""


class ChromiumMissing(RuntimeError):
    """Chromium is not installed (the message says how to install it)."""


def find_chromium() -> str:
    """Path of the Chromium binary, or :class:`ChromiumMissing` saying how to install it."""
    candidates = [os.environ.get("ZPM_CHROMIUM"), "/usr/bin/chromium"]
    candidates += [shutil.which(name) for name in ("chromium", "chromium-browser")]
    for path in candidates:
        if path and os.path.isfile(path) and os.access(path, os.X_OK):
            return path
    raise ChromiumMissing(
        "Chromium not found (looked at $ZPM_CHROMIUM, /usr/bin/chromium, chromium and "
        f"chromium-browser on PATH); install Debian's package as root: {INSTALL_HINT}"
    )


def chromium_args(chromium: str, user_data_dir: Path, *extra: str) -> list[str]:
    """Headless Chromium with no network side traffic, no sandbox (runs as root in CI)."""
    return [
        chromium,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        f"--user-data-dir={user_data_dir}",
        "--virtual-time-budget=5000",
        *extra,
    ]


@dataclass(frozen=True)
class Run:
    """One Chromium run: its standard output, standard error and wall time."""

    stdout: str
    stderr: str
    seconds: float


def run_chromium(args: list[str], timeout: float = DEFAULT_TIMEOUT_S) -> Run:
    """Run ``args`` in its own process group; kill the group on timeout and afterwards."""
    started = time.perf_counter()
    proc = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        start_new_session=True,  # its own process group: children die with it
    )
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _kill_group(proc.pid)
        out, err = proc.communicate()
        raise TimeoutError(
            f"chromium did not finish within {timeout:g} s; stderr tail: {err[-800:]}"
        ) from None
    finally:
        _kill_group(proc.pid)  # helpers (zygote, crashpad) that outlived the browser
    if proc.returncode != 0:
        raise RuntimeError(f"chromium exited with status {proc.returncode}: {err[-800:]}")
    return Run(out, err, time.perf_counter() - started)


def _kill_group(pgid: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signal.SIGKILL)


def with_probe(page: str) -> str:
    """``page`` with :data:`PROBE` inserted before ``</body>`` (or appended)."""
    at = page.lower().rfind("</body>")
    return page + PROBE if at < 0 else page[:at] + PROBE + page[at:]


@dataclass(frozen=True)
class ImageProbe:
    """What the probe saw: decoded images, all images, page height (CSS px), seconds."""

    loaded: int
    images: int
    height: int
    seconds: float


def probe_images(
    html_path: str | os.PathLike[str],
    workdir: str | os.PathLike[str],
    *,
    chromium: str | None = None,
    timeout: float = DEFAULT_TIMEOUT_S,
) -> ImageProbe:
    """Load a probed copy of ``html_path`` (written into ``workdir``) and read the probe back."""
    exe = chromium or find_chromium()
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    copy = work / "probed.html"
    copy.write_text(with_probe(Path(html_path).read_text(encoding="utf-8")), encoding="utf-8")
    run = run_chromium(
        chromium_args(exe, work / "profile-dom", "--dump-dom", copy.resolve().as_uri()),
        timeout,
    )
    body = re.search(r"<body\b[^>]*>", run.stdout)
    if body is None:
        raise RuntimeError(f"no <body> in the dumped DOM; stderr tail: {run.stderr[-800:]}")
    attrs = dict(re.findall(r'data-(\w+)="(\d+)"', body.group(0)))
    if "loaded" not in attrs:
        raise RuntimeError(f"the probe did not run (no data-loaded on <body>): {body.group(0)}")
    return ImageProbe(
        int(attrs["loaded"]), int(attrs.get("images", -1)), int(attrs.get("height", 0)), run.seconds
    )


def screenshot(
    html_path: str | os.PathLike[str],
    out_png: str | os.PathLike[str],
    workdir: str | os.PathLike[str],
    *,
    height: int = 2400,
    chromium: str | None = None,
    timeout: float = DEFAULT_TIMEOUT_S,
) -> float:
    """Screenshot ``html_path`` (``_WIDTH`` × ``height`` CSS px) into ``out_png``; seconds."""
    exe = chromium or find_chromium()
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    size = f"--window-size={_WIDTH},{max(200, min(height, _MAX_HEIGHT))}"
    run = run_chromium(
        chromium_args(
            exe,
            work / "profile-shot",
            size,
            f"--screenshot={Path(out_png).resolve()}",
            Path(html_path).resolve().as_uri(),
        ),
        timeout,
    )
    if not Path(out_png).exists():
        raise RuntimeError(f"chromium wrote no screenshot; stderr tail: {run.stderr[-800:]}")
    return run.seconds


@dataclass(frozen=True)
class PixelStats:
    """Share of non-white pixels and of saturated (coloured, e.g. plotted) pixels."""

    width: int
    height: int
    non_white: float
    coloured: float


def pixel_stats(png_path: str | os.PathLike[str]) -> PixelStats:
    """Decode a PNG (Matplotlib's reader) and measure how much of it is not blank."""
    import numpy as np
    from matplotlib import image

    rgb = np.asarray(image.imread(str(png_path)), dtype=float)[..., :3]
    if rgb.max() > 1.0:  # 8-bit integer images
        rgb = rgb / 255.0
    non_white = (rgb < 0.94).any(axis=-1)
    coloured = (rgb.max(axis=-1) - rgb.min(axis=-1)) > 0.25
    return PixelStats(rgb.shape[1], rgb.shape[0], float(non_white.mean()), float(coloured.mean()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("html", type=Path)
    parser.add_argument("--expect-images", type=int, default=None, help="default: <img> count")
    parser.add_argument("--screenshot", type=Path, default=None, help="keep the screenshot here")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S)
    args = parser.parse_args(argv)
    try:
        exe = find_chromium()
    except ChromiumMissing as err:
        print(f"check_html_in_browser: {err}", file=sys.stderr)
        return 2
    page = args.html.read_text(encoding="utf-8")
    expected = (
        args.expect_images
        if args.expect_images is not None
        else len(re.findall(r"<img\b", page, re.I))
    )
    with tempfile.TemporaryDirectory(prefix="zpm-browser-") as tmp:
        probe = probe_images(args.html, tmp, chromium=exe, timeout=args.timeout)
        shot = args.screenshot or Path(tmp) / "screenshot.png"
        seconds = screenshot(
            args.html, shot, tmp, height=probe.height, chromium=exe, timeout=args.timeout
        )
        stats = pixel_stats(shot)
    ok = probe.loaded == expected and stats.non_white > 0.005
    print(
        f"{args.html}: {probe.loaded}/{probe.images} images decoded (expected {expected}) "
        f"in {probe.seconds:.1f} s; screenshot {stats.width}x{stats.height} in {seconds:.1f} s, "
        f"{100 * stats.non_white:.1f} % non-white, {100 * stats.coloured:.1f} % coloured"
        f" -> {'ok' if ok else 'FAILED'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
