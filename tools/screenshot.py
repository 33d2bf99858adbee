"""Render a run's default blueprint in the real Rerun viewer and check it is not blank.

    python tools/screenshot.py RUN_DIR_OR_RRD OUT.png [--size 1600x1000]

Runs ``rerun FILE.rrd --screenshot-to OUT.png``; without a display it starts one with
``xvfb-run`` (Debian: xvfb, plus mesa-vulkan-drivers so the viewer finds a Vulkan
device; without them the viewer fails). Exit status 0 only if the image shows content.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np


def rerun_binary() -> str:
    """The viewer that ships with the installed rerun-sdk."""
    here = Path(sys.executable).parent / "rerun"
    return str(here) if here.exists() else (shutil.which("rerun") or "rerun")


def screenshot(rrd: Path, out: Path, size: str = "1600x1000", timeout: float = 120.0) -> Path:
    command = [rerun_binary(), str(rrd), "--window-size", size, "--screenshot-to", str(out)]
    if not os.environ.get("DISPLAY"):
        if shutil.which("xvfb-run") is None:
            raise RuntimeError("no DISPLAY and no xvfb-run: install Debian's xvfb")
        width, height = (int(v) for v in size.split("x"))
        command = ["xvfb-run", "-a", "-s", f"-screen 0 {width + 200}x{height + 200}x24", *command]
    out.unlink(missing_ok=True)
    result = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    if not out.exists():
        raise RuntimeError(f"the viewer wrote no screenshot (exit {result.returncode}):\n"
                           f"{result.stderr[-2000:]}")
    return out


def colour_bins(png: Path, min_pixels: int = 300) -> int:
    """How many of 24 hue bins hold at least ``min_pixels`` saturated pixels.

    The viewer's own chrome is grey with one blue accent (1 bin on an empty
    recording); plotted data — one colour per vehicle, link colours, events —
    fills many bins (17 on a five-robots run).
    """
    import matplotlib.colors
    import matplotlib.image

    hsv = matplotlib.colors.rgb_to_hsv(matplotlib.image.imread(str(png))[..., :3])
    saturated = (hsv[..., 1] > 0.35) & (hsv[..., 2] > 0.35)
    bins = np.floor(hsv[..., 0][saturated] * 24).astype(np.int64) % 24
    return int((np.bincount(bins, minlength=24) >= min_pixels).sum())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--size", default="1600x1000")
    args = parser.parse_args()
    rrd = args.run if args.run.suffix == ".rrd" else next(args.run.glob("*.rrd"))
    screenshot(rrd, args.out, args.size)
    bins = colour_bins(args.out)
    print(f"{args.out}: {bins} of 24 hue bins show data (an empty viewer shows 1)")
    return 0 if bins >= 5 else 1


if __name__ == "__main__":
    raise SystemExit(main())
