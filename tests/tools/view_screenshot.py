"""Screenshot of the operator page during a simulated-operator run (README, docs/operator_view.png).

Starts a router, ``hmi-site`` with a trial's settings (``experiment.distributed.site_toml``) and
``hmi-station --source synthetic:operator`` with the view on, opens the page in headless
Chromium at 1280 × 800 and saves a PNG after ``--after-s`` seconds of the run: the first moment
after that when the site tracks and its EE camera sees its marker (d known), or at ``--until-s``.
Usage: python tests/tools/view_screenshot.py OUT.png [--after-s 30] [--seed 1] [--mapping amt]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

from selenium import webdriver
from selenium.webdriver.chrome.service import Service

from experiment.distributed import site_toml
from experiment.processes import Process, Router, free_port, wait_for_port


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--after-s", type=float, default=8.0)
    p.add_argument("--until-s", type=float, default=40.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--mapping", default="amt", choices=["amt", "direct"])
    args = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="hmi-screenshot-"))
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    with Router(listen=[endpoint], log_file=tmp / "router.log"):
        site = Process("hmi-site", ["--config", str(site_toml(args.mapping, args.seed, tmp / "site.toml")),
                                    "--connect", endpoint], log_file=tmp / "site.log").start()
        station = Process("hmi-station", ["--source", "synthetic:operator", "--seed", str(args.seed),
                                          "--view", f"127.0.0.1:{port}", "--connect", endpoint],
                          log_file=tmp / "station.log").start()
        options = webdriver.ChromeOptions()
        options.binary_location = shutil.which("chromium")
        for flag in ("--headless", "--no-sandbox", "--window-size=1280,1000", f"--user-data-dir={tmp / 'profile'}"):
            options.add_argument(flag)
        browser = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
        try:
            browser.execute_cdp_cmd("Emulation.setDeviceMetricsOverride",
                                    {"width": 1280, "height": 800, "deviceScaleFactor": 1, "mobile": False})
            wait_for_port(port, 20.0)
            browser.get(f"http://127.0.0.1:{port}/")
            start = time.monotonic()
            time.sleep(args.after_s)
            text = lambda element_id: browser.find_element("id", element_id).text  # noqa: E731
            while time.monotonic() - start < args.until_s:
                if text("mode") == "TRACK" and text("distance") != "—":
                    break
                time.sleep(0.3)
            browser.save_screenshot(str(args.out))
            print(f"at {time.monotonic() - start:.1f} s: mode {text('mode')}, d {text('distance')}")
        finally:
            browser.quit()
            station.stop()
            site.stop()
    print(f"{args.out} (logs in {tmp})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
