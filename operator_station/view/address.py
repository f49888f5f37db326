"""The operator view's ``HOST:PORT`` (``hmi-station --view``), apart from the server so that the
command line parses it without importing aiohttp."""

from __future__ import annotations

import argparse

DEFAULT_ADDRESS = "127.0.0.1:8080"


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8080`` for IPv6) → (host, port); an argparse ``type``."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT (e.g. {DEFAULT_ADDRESS}), got {text!r}")
    return host, int(port)
