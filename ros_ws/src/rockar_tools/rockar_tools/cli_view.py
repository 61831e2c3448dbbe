"""``rockar view``: open the running field view full screen (Chromium app / kiosk mode), or print its URL.

The ``field_view`` node writes where it serves to ``<state_dir>/view.json`` (default
``$XDG_RUNTIME_DIR/rockar`` or ``~/.local/state/rockar``) and, in remote mode, its access token to
``<state_dir>/view_token`` (0600).  This command reads both: it prints the URL (and, remote, the token, so
the geologist can type it on a laptop), then starts Chromium in app mode (full screen with ``--kiosk``)
when it is installed and a display is there.  The token reaches Chromium through a 0600 local file that
redirects to the view, never on Chromium's command line (which other users of the machine can read).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from rock_tracking.nodes.field_view import state_dir_default, write_private

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
#: nothing of the browser reaches the network on its own (updates, sync, first-run pages)
CHROMIUM_FLAGS = [
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-default-apps",
    "--noerrdialogs",
    "--disable-translate",
    "--overscroll-history-navigation=0",
]
#: the view is the one thing on the tablet's screen: chromium never lowers its renderer's priority or throttles its
#: timers when the window counts as hidden or covered (a system dialog, the screen's power saving, another window
#: on top), which it does by default; `rockar bench view` runs its headless chromium with the same flags
CHROMIUM_PRIORITY_FLAGS = [
    "--disable-renderer-backgrounding",
    "--disable-background-timer-throttling",
    "--disable-backgrounding-occluded-windows",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--state-dir", default=None, help="the field_view node's state_dir (default: its default)")
    parser.add_argument("--print", dest="print_only", action="store_true", help="print the URL, open no browser")
    parser.add_argument("--kiosk", action="store_true", help="full screen without window controls (field tablet)")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def find_chromium() -> str | None:
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def run(args: argparse.Namespace) -> int:
    state = Path(args.state_dir).expanduser() if args.state_dir else state_dir_default()
    info_file = state / "view.json"
    try:
        info = json.loads(info_file.read_text())
    except (OSError, ValueError):
        print(
            f"rockar view: the field view is not running ({info_file} not found). Start the graph with it, e.g.\n"
            "  rockar launch ros_ws/src/rock_tracking/config/graph_tablet.yaml   or   rockar demo --view",
            file=sys.stderr,
        )
        return 2
    if not _alive(int(info.get("pid", -1))):
        print(f"rockar view: the field view that wrote {info_file} (pid {info.get('pid')}) has ended", file=sys.stderr)
        return 2
    url = str(info["url"])
    target = url
    if info.get("remote"):
        token_file = Path(info.get("token_file") or state / "view_token")
        try:
            token = token_file.read_text().strip()
        except OSError as exc:
            print(f"rockar view: remote mode, but the token cannot be read: {exc}", file=sys.stderr)
            return 2
        print(f"field view (remote): {url}\naccess token: {token}\n(open {url}?token=<token> on the other device)")
        opener = state / "open_view.html"  # 0600: the token stays off the browser's command line
        write_private(opener, f'<!doctype html><meta http-equiv="refresh" content="0; url={url}?token={token}">\n')
        target = opener.as_uri()
    else:
        print(f"field view: {url}")
    browser = find_chromium()
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if args.print_only or browser is None or not has_display:
        if not args.print_only:
            why = "no chromium installed (sudo apt-get install chromium)" if browser is None else "no display"
            print(f"({why}: open the URL in a browser)")
        return 0
    profile = state / "chromium"
    cmd = [browser, f"--user-data-dir={profile}", *CHROMIUM_FLAGS, *CHROMIUM_PRIORITY_FLAGS, f"--app={target}"]
    if args.kiosk:
        cmd.append("--kiosk")
    subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    print(f"opened in {Path(browser).name} ({'kiosk' if args.kiosk else 'app'} mode)")
    return 0
